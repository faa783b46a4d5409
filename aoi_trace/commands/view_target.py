"""Where a view goes: the ``.rrd`` to save, a spawned viewer, a served one, or a running viewer to connect to.

The targets of ``view``, ``view --age``, ``age --view`` and ``record --view`` (:func:`target_of`, from
their flags) and the Rerun recording stream sent to one (:func:`open_recording`). Apart from
:mod:`aoi_trace.commands.view` so that ``age`` need not import the log's analysis.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal
from urllib.parse import urlsplit

from aoi_trace.errors import ConfigError, ViewerError
from aoi_trace.recorders.output import check_output
from aoi_trace.recorders.viewer.processes import (
    LOCALHOST,
    ServedViewer,
    has_display,
    parse_connect_url,
    reachable,
    rerun_binary,
)
from aoi_trace.recorders.viewer.sink import APPLICATION_ID, RrdFile

TargetKind = Literal["save", "spawn", "serve", "connect"]


# --------------------------------------------------------------------------- targets
@dataclass(frozen=True, kw_only=True)
class Target:
    """Where a recording goes.

    Attributes
    ----------
    kind : {"save", "spawn", "serve", "connect"}
    path : pathlib.Path or None
        The ``.rrd`` to write (``save``).
    url : str or None
        The gRPC URL of a running viewer (``connect``).
    bind : str
        The address the served viewer listens on (``serve``).
    grpc_port, web_port : int
        Ports of the served viewer; 0 picks free ones.
    force : bool
        Overwrite an existing ``.rrd`` (``save``).
    """

    kind: TargetKind
    path: Path | None = None
    url: str | None = None
    bind: str = LOCALHOST
    grpc_port: int = 0
    web_port: int = 0
    force: bool = False


def default_rrd_path(log_path: str | os.PathLike[str]) -> Path:
    """``run.mcap`` -> ``run.rrd``, next to the log."""
    return Path(log_path).with_suffix(".rrd")


def default_target(log_path: str | os.PathLike[str] | None, *, force: bool = False) -> Target:
    """Spawn where a display exists; otherwise save next to the log (or serve, for a live run)."""
    if has_display():
        return Target(kind="spawn")
    if log_path is None:
        return Target(kind="serve")
    return Target(kind="save", path=default_rrd_path(log_path), force=force)


def _check_rrd_output(path: Path, *, force: bool) -> None:
    if path.suffix != ".rrd":
        raise ConfigError(f"--save needs a file name ending in .rrd, got {str(path)!r}")
    check_output(path, force=force, example="run.rrd")


def open_recording(target: Target, blueprint: Any) -> tuple[Any, ServedViewer | None, str | None, RrdFile | None]:
    """A Rerun recording stream sent to ``target``: (stream, the served viewer or None, its URL or None,
    the ``.rrd`` to write when complete or None).

    ``save`` checks the output at once and keeps the recording in memory until ``RrdFile.write()``;
    ``blueprint`` is the default layout.
    """
    import rerun as rr  # imported here: rerun takes seconds to import, and only a view needs it

    rec = rr.RecordingStream(APPLICATION_ID)
    viewer: ServedViewer | None = None
    url: str | None = None
    rrd: RrdFile | None = None
    if target.kind == "save":
        assert target.path is not None
        _check_rrd_output(target.path, force=target.force)
        rrd = RrdFile(rec, target.path, blueprint)
    elif target.kind == "spawn":
        rr.spawn(recording=rec, executable_path=rerun_binary(), default_blueprint=blueprint)
    elif target.kind == "serve":
        viewer = ServedViewer(bind=target.bind, grpc_port=target.grpc_port, web_port=target.web_port)
        url = viewer.url
        rec.connect_grpc(viewer.grpc_url, default_blueprint=blueprint)
    else:
        url = parse_connect_url(target.url or "")
        parts = urlsplit(url)
        port = parts.port or (443 if parts.scheme in ("rerun", "rerun+https") else 80)
        if not reachable(parts.hostname or LOCALHOST, port):
            raise ViewerError(f"no Rerun viewer is listening at {url} (start one with `rerun`, or use --spawn)")
        rec.connect_grpc(url, default_blueprint=blueprint)
    return rec, viewer, url, rrd


def target_of(
    file: str | Path,
    *,
    save: str | None = None,
    spawn: bool = False,
    serve: bool = False,
    connect: str | None = None,
    bind: str = LOCALHOST,
    grpc_port: int = 0,
    web_port: int = 0,
    force: bool = False,
) -> Target:
    """The target the view flags name (none: see :func:`default_target`)."""
    if save is not None:
        target = Target(kind="save", path=Path(save), force=force)
    elif spawn:
        if not has_display():
            raise ViewerError("--spawn needs a display (DISPLAY or WAYLAND_DISPLAY); use --serve or --save here")
        target = Target(kind="spawn")
    elif serve:
        target = Target(kind="serve", bind=bind, grpc_port=grpc_port, web_port=web_port)
    elif connect is not None:
        target = Target(kind="connect", url=parse_connect_url(connect))
    else:
        target = default_target(file, force=force)
    if target.kind != "serve" and (bind != LOCALHOST or grpc_port or web_port):
        raise ConfigError("--bind, --grpc-port and --web-port only apply with --serve")
    return target
