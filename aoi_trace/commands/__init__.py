"""View/compare/replay/sweep and every other command: the parser, one module per command, and the
jobs that own files, processes and clusters. The only layer that imports all the others (core, recorders, analysis)."""
