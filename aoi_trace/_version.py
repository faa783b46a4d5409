"""The version of aoi-trace: the one place it is written (pyproject.toml reads it from here)."""

VERSION = "0.1.0"
