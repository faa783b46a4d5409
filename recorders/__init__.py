"""Sinks and sources of blocks: the MCAP writer and reader, the Rerun sink."""

# rows per series above which the Rerun sink decimates a window (10⁵ keeps the viewer, native or web,
# responsive); here so that the CLI can name it without importing rerun
DEFAULT_MAX_POINTS = 100_000
