"""View/compare/replay/sweep and every other command: ``python -m aoi_trace`` (hands on to the cli)."""

from aoi_trace.commands.cli import main

raise SystemExit(main())
