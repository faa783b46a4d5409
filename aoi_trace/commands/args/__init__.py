"""Each command's arguments, one light module per command (none imports a numerical library).

A module here owns its command's flags and their defaults (``add(sub)``, the sub-parser) and the
mapping from the parsed arguments to the typed ``run(...)`` of its run module,
``aoi_trace.commands.<name>``, and the printing of the result (``invoke(args, load)``, where
``load`` is the registry's import of a run module by name). Shared flags come from
:mod:`aoi_trace.commands.args.common`. The registry is :mod:`aoi_trace.commands.parser`.
"""
