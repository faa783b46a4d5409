"""View: the Rerun viewer's processes — the native viewer binary, and the web viewer it serves.

``ServedViewer`` runs ``rerun --serve-web`` in its own process group on 127.0.0.1 (another
address only when the caller names one), waits for its ports, and stops the whole group.
"""

from __future__ import annotations

import ctypes
import importlib.util
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from urllib.parse import quote, urlsplit

from aoi_trace.errors import ConfigError, ViewerError

LOCALHOST = "127.0.0.1"
_VIEWER_START_TIMEOUT = 30.0  # seconds for the Rerun binary to open its ports


def has_display() -> bool:
    """Whether a native viewer window can open here."""
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def parse_connect_url(url: str) -> str:
    """Check a ``--connect`` URL: ``rerun+http://HOST:PORT/proxy`` (or rerun://, rerun+https://)."""
    parts = urlsplit(url)
    if parts.scheme not in ("rerun", "rerun+http", "rerun+https") or not parts.hostname or parts.path != "/proxy":
        raise ConfigError(f"--connect needs a Rerun gRPC URL such as rerun+http://127.0.0.1:9876/proxy, got {url!r}")
    return url


def reachable(host: str, port: int, timeout: float = 1.0) -> bool:
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return True
    except OSError:
        return False


def _free_port(bind: str) -> int:
    family = socket.AF_INET6 if ":" in bind else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.bind((bind, 0))
        return int(s.getsockname()[1])


def _url_host(bind: str) -> str:
    if bind in ("0.0.0.0", "::", ""):
        return LOCALHOST
    return f"[{bind}]" if ":" in bind else bind


def rerun_binary() -> str:
    """The Rerun viewer binary itself (not the ``rerun`` console script, a Python wrapper around it)."""
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin:
        exe = Path(spec.origin).parent / ("rerun.exe" if sys.platform == "win32" else "rerun")
        if exe.is_file():
            return str(exe)
    found = shutil.which("rerun")
    if found is None:
        raise ViewerError("the Rerun viewer is not installed (pip install rerun-sdk)")
    return found


# --------------------------------------------------------------------------- the served viewer
def _die_with_parent() -> None:  # pragma: no cover - runs in the child
    """Linux: the viewer gets SIGTERM if aoi-trace dies, so a killed parent leaves no server behind."""
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
        except OSError:
            pass


class ServedViewer:
    """The Rerun binary hosting the web viewer and a gRPC server (``rerun --serve-web``).

    It runs in its own process group, so Ctrl-C in the terminal reaches aoi-trace only, which
    then stops the viewer; :meth:`stop` ends the whole group.
    """

    def __init__(self, *, bind: str = LOCALHOST, grpc_port: int = 0, web_port: int = 0) -> None:
        self.bind = bind
        self.grpc_port = grpc_port or _free_port(bind)
        self.web_port = web_port or _free_port(bind)
        host = _url_host(bind)
        self.grpc_url = f"rerun+http://{host}:{self.grpc_port}/proxy"
        self.url = f"http://{host}:{self.web_port}/?url={quote(self.grpc_url, safe=':/')}"
        self._log = tempfile.TemporaryFile()
        cmd = [
            rerun_binary(),
            "--serve-web",
            "--bind",
            bind,
            "--port",
            str(self.grpc_port),
            "--web-viewer-port",
            str(self.web_port),
        ]
        try:
            self.process = subprocess.Popen(
                cmd,
                stdin=subprocess.DEVNULL,
                stdout=self._log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None,  # noqa: PLW1509
            )
        except OSError as exc:
            raise ViewerError(f"cannot start the Rerun viewer {cmd[0]}: {exc.strerror or exc}") from exc
        try:
            self._wait_ready(host.strip("[]"))
        except BaseException:
            self.stop()
            raise

    def _wait_ready(self, host: str) -> None:
        deadline = time.monotonic() + _VIEWER_START_TIMEOUT
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise ViewerError(
                    f"the Rerun viewer exited with status {self.process.returncode} on start: {self._last_line()}"
                )
            if reachable(host, self.grpc_port, 0.2) and reachable(host, self.web_port, 0.2):
                return
            time.sleep(0.1)
        raise ViewerError(
            f"the Rerun viewer did not open ports {self.grpc_port} and {self.web_port} "
            f"within {_VIEWER_START_TIMEOUT:.0f} s"
        )

    def _last_line(self) -> str:
        self._log.seek(0)
        lines = [ln for ln in self._log.read().decode("utf-8", "replace").splitlines() if ln.strip()]
        return lines[-1].strip() if lines else "no output"

    def wait(self) -> None:
        """Serve until Ctrl-C (or until the viewer exits), then stop the viewer.

        The caller turns SIGTERM into Ctrl-C (``aoi_trace.commands.signals.sigterm_as_interrupt``).
        """
        try:
            self.process.wait()
        except KeyboardInterrupt:
            pass
        finally:
            self.stop()

    def stop(self) -> None:
        """End the viewer's process group (SIGTERM, then SIGKILL after 5 s)."""
        if self.process.poll() is None:
            try:
                os.killpg(self.process.pid, signal.SIGTERM)
                self.process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                os.killpg(self.process.pid, signal.SIGKILL)
                self.process.wait()
            except ProcessLookupError:
                pass
        self._log.close()
