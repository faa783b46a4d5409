"""Every output file of aoi-trace, one rule: refuse, write to ``OUT.partial``, rename, clean up.

:func:`check_output` refuses, in one sentence and before any work, an output that names no file,
is a directory, lies in a missing directory, is one of the command's inputs, or exists (unless
``force``). :class:`Output` is the file's lifecycle: the bytes go to ``OUT.partial`` beside the
target, which is renamed to ``OUT`` when the block ends normally; on an error, a full disk
(ENOSPC, EFBIG), a read-only directory or an interrupt (KeyboardInterrupt, which the commands'
SIGTERM handler raises too) the ``.partial`` is removed, and an :class:`OSError` becomes one
:class:`OutputError` sentence (exit status 2 in the CLI). A writer whose ``.partial`` is worth
keeping after an error (``record``: what was recorded is never lost) says so with
``keep_partial=True``. :func:`output_directory` is the same rule for a directory of outputs.
"""

from __future__ import annotations

import errno
import os
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import TracebackType
from typing import BinaryIO

from aoi_trace.errors import AoiTraceError, RecordError

PathLike = str | os.PathLike[str]


class OutputError(RecordError):
    """An output cannot be written: refused before any work, or a write, the rename or the clean-up failed."""


def partial_path(out: PathLike) -> Path:
    """``OUT.partial``, beside ``OUT``: where an output is written until it is complete."""
    out = Path(out)
    return out.with_name(out.name + ".partial")


def os_reason(exc: OSError) -> str:
    """The OS's words for a failed write (``No space left on device``, ``File too large``, ...)."""
    return exc.strerror or str(exc)


def same_file(a: PathLike, b: PathLike) -> bool:
    """Whether two paths name one existing file (a hard link or another spelling included)."""
    try:
        return Path(a).exists() and Path(b).exists() and Path(a).samefile(b)
    except OSError:
        return False


def _unwritable(directory: Path) -> str | None:
    """Why no file can be created in ``directory`` (the OS's words), or None: checked before any work."""
    if os.statvfs(directory).f_flag & os.ST_RDONLY:  # refuses root too, unlike a directory's mode
        return os.strerror(errno.EROFS)
    if not os.access(directory, os.W_OK | os.X_OK):
        return os.strerror(errno.EACCES)
    return None


def check_output(
    out: PathLike,
    *,
    force: bool,
    example: str,
    inputs: Iterable[PathLike] = (),
    same: str = "the output {out} is also an input; write to another file",
    partial_of: str | None = None,
) -> None:
    """Refuse, in one :class:`OutputError` sentence, an output that cannot or must not be written.

    Refused always: a path that names no file, a directory, a missing directory, one of ``inputs``
    (``same`` is the sentence, with ``{out}``), a directory where no file can be created (a
    read-only file system). Refused without ``force``: an existing file and,
    when ``partial_of`` names the command, an existing ``OUT.partial`` (left by an interrupted
    run of it, worth recovering). ``example`` is a file name the sentences can suggest.
    """
    out = Path(out)
    if out.name in ("", ".", ".."):
        raise OutputError(f"the output {str(out)!r} names no file; give a path such as {example}")
    try:
        for source in inputs:
            if same_file(source, out):
                raise OutputError(same.format(out=out))
        if out.is_dir():
            raise OutputError(f"the output {out} is a directory; give a file path such as {out / example}")
        if not out.parent.is_dir():
            raise OutputError(f"the output directory {str(out.parent)!r} does not exist")
        if out.exists() and not force:
            raise OutputError(f"{out} already exists; use --force to overwrite it")
        if reason := _unwritable(out.parent):
            raise OutputError(f"cannot create {out}: {reason}")
        part = partial_path(out)
        if partial_of is not None and part.exists() and not force:
            hint = "recover or remove it" if partial_of == "record" else "remove it"
            raise OutputError(f"{part} exists (left by an interrupted {partial_of}?); {hint}, or use --force")
    except OutputError:
        raise
    except OSError as exc:  # a name too long, a component that is a file
        raise OutputError(f"cannot write {out}: {os_reason(exc)}") from None


@contextmanager
def output_directory(path: PathLike) -> Iterator[Path]:
    """A directory for a command's outputs: created (with its parents) or refused in one sentence
    before any work; if the block fails, the directories it created are removed again when they
    are still empty (the files in them follow the rule of :class:`Output`)."""
    path = Path(path)
    created = [p for p in (path, *path.parents) if not p.exists()]
    try:
        if path.exists() and not path.is_dir():
            raise OutputError(f"the output directory {path} is a file; give a directory")
        path.mkdir(parents=True, exist_ok=True)
        if reason := _unwritable(path):
            raise OutputError(f"cannot write in the directory {path}: {reason}")
    except OutputError:
        raise
    except OSError as exc:
        raise OutputError(f"cannot write in the directory {path}: {os_reason(exc)}") from None
    try:
        yield path
    except BaseException:
        for d in created:  # the deepest first; one that holds a file stays
            try:
                d.rmdir()
            except OSError:
                break
        raise


class Output:
    """One output file's lifecycle: written as ``OUT.partial``, renamed to ``OUT`` when complete.

    Use as a context manager around the writing. Write through :meth:`open` (the ``.partial``,
    opened once) or to :attr:`partial` by name (a library that takes a path). Leaving the block
    normally renames the ``.partial`` into place (replacing an existing ``OUT``: refuse one before,
    with :func:`check_output`). Leaving it through an exception removes the ``.partial`` (unless
    ``keep_partial``) and raises an :class:`OSError` as one :class:`OutputError` sentence;
    :class:`AoiTraceError`, KeyboardInterrupt and every other exception pass as they are.

    Parameters
    ----------
    out : path
        The file to write.
    partial : path, optional
        The name it is written under (default ``OUT.partial``).
    keep_partial : bool
        Keep the ``.partial`` after an error (it holds what must not be lost); :meth:`discard`
        still removes it. A failed rename keeps it too, and the sentence says where it is.
    what : str
        How the sentences name the file when it is kept (``the log``).
    """

    def __init__(
        self, out: PathLike, *, partial: PathLike | None = None, keep_partial: bool = False, what: str = "the file"
    ) -> None:
        self.path = Path(out)
        self.partial = partial_path(out) if partial is None else Path(partial)
        self.keep_partial = keep_partial
        self.what = what
        self._file: BinaryIO | None = None

    def __enter__(self) -> Output:
        return self

    def open(self) -> BinaryIO:
        """The ``.partial``, opened for writing (created or truncated) and closed when the block ends."""
        if self._file is None:
            try:
                self._file = open(self.partial, "wb")  # noqa: SIM115 - closed when the block ends
            except OSError as exc:
                raise OutputError(f"cannot create {self.path}: {os_reason(exc)}") from None
        return self._file

    def write(self, data: bytes | bytearray | memoryview) -> None:
        """Append ``data`` to the ``.partial``."""
        try:
            self.open().write(data)
        except OSError as exc:
            raise OutputError(f"cannot write {self.path}: {os_reason(exc)}") from None

    def discard(self) -> None:
        """Close and remove the ``.partial`` (nothing worth keeping was written)."""
        self._close_quietly()
        self.partial.unlink(missing_ok=True)

    def _close_quietly(self) -> None:
        if self._file is not None:
            try:
                self._file.close()
            except OSError:
                pass
            self._file = None

    def _commit(self) -> None:
        try:
            if self._file is not None:
                file, self._file = self._file, None
                file.close()  # buffered bytes reach the OS here: a full disk can fail now
        except OSError as exc:
            self.partial.unlink(missing_ok=True)
            raise OutputError(f"cannot write {self.path}: {os_reason(exc)}") from None
        try:
            self.partial.replace(self.path)
        except OSError as exc:
            kept = f"; {self.what} is kept as {self.partial}"
            if not self.keep_partial:
                self.partial.unlink(missing_ok=True)
                kept = ""
            raise OutputError(f"cannot rename {self.partial} to {self.path}: {os_reason(exc)}{kept}") from None

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc is None:
            self._commit()
            return
        self._close_quietly()
        if not self.keep_partial:
            try:
                self.partial.unlink(missing_ok=True)
            except OSError:
                pass  # a read-only directory: nothing could be created there either
        if isinstance(exc, OSError) and not isinstance(exc, AoiTraceError):
            raise OutputError(f"cannot write {self.path}: {os_reason(exc)}") from exc


__all__ = ["Output", "OutputError", "check_output", "os_reason", "output_directory", "partial_path", "same_file"]
