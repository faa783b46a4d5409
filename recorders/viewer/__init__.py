"""Rerun: ``sink`` (blocks of slots into a recording), ``network`` (a network's blocks: every loop under
``/loop/<i>`` and the channel), ``age`` (a topic's AoI saw-tooth), ``processes`` (the native viewer and the
web viewer it serves).

Nothing here imports rerun at package level, so that the CLI can name the defaults cheaply.
"""

# rows per series above which the Rerun sink decimates a window (10⁵ keeps the viewer, native or web,
# responsive)
DEFAULT_MAX_POINTS = 100_000
