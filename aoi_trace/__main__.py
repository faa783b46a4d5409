"""``python -m aoi_trace``: the command line (hands on to :mod:`aoi_trace.commands.cli`)."""

from aoi_trace.commands.cli import main

raise SystemExit(main())
