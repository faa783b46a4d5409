"""Bags → read, live: a recording still being written, read again as it grows, each time only what was appended.

:func:`follow_stamps` opens one recording — an MCAP file, a rosbag2 directory of ``.mcap`` or
``.db3`` files, one ``.db3`` file — and each :meth:`McapLive.refresh` (:meth:`Db3Live.refresh`)
reads what was appended since the last one and gives the :class:`~.recording.Recording` read so
far (``closed`` once the recording is finished):

- MCAP: the walk of the records (:func:`..mcaplog.walk.resume_scan`) goes on from the end of the
  last complete record it found, and the stamps are read from the chunks and the messages outside
  chunks found after it, by the reader a whole file is read with (:mod:`.stamps`), so that the
  topics' arrays grow exactly as one read of the finished file makes them. The recording is closed
  when the file has its footer (a directory: each file, and its ``metadata.yaml`` written).
- rosbag2 SQLite3: each refresh reads the rows whose id is above the last one read
  (:meth:`.sqlite._Db3Reader.read`, every query bounded by the last id at its start, so that rows
  committed meanwhile wait for the next refresh). The recording is closed when its
  ``metadata.yaml`` is written (a lone ``.db3``: or its ``metadata`` table filled, as the writer
  does when it closes); the refresh that sees it closed reads the last rows.

Each refresh notes what it read (``spans``: the byte span walked, or the row ids taken),
and an MCAP one every positioned read it made (:attr:`McapLive.reads`), which is how the tests
check that no byte is read twice. A ROS 1 bag is not followed (``rosbag record`` writes it as a
``.bag.active`` file and indexes it at the end).
"""

from __future__ import annotations

import os
import sqlite3
from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Self

from aoi_trace.errors import LogError
from aoi_trace.recorders.mcaplog.walk import LogFile, resume_scan, scan_file

from .catalog import DEFAULT_ROS_DISTRO, BagTypes, check_distro, finish
from .fields import PUBLISH_TIME, split_path
from .recording import Recording
from .sqlite import (
    _NO_ID,
    METADATA,
    Db3Bag,
    _connect,
    _Db3Reader,
    closed_in_file,
    db3_bag,
    unfinished_why,
)
from .sqlite import unfinished_note as db3_note
from .stamps import _WORKERS, _File, _natural, _Reader, recording_format, unfinished_note


@dataclass(frozen=True)
class Span:
    """What one refresh read of one file: bytes ``start`` .. ``end`` (MCAP), or the rows ``start < id <= end``."""

    file: Path
    start: int
    end: int


class _CountedLog(LogFile):
    """A :class:`LogFile` that notes each positioned read (offset, length) in ``reads``."""

    def __init__(self, path: Path, reads: list[tuple[int, int]]) -> None:
        super().__init__(path)
        self._reads = reads

    def read(self, offset: int, length: int) -> bytes:
        self._reads.append((offset, length))  # list.append is atomic: the chunk loaders' threads call it too
        return super().read(offset, length)


class _Closing:
    def __enter__(self) -> Self:
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()  # type: ignore[attr-defined]


class McapLive(_Closing):
    """An MCAP recording being written: one file, or a rosbag2 directory of ``.mcap`` files."""

    def __init__(self, path: Path, topics: list[str] | None, stamp: str | None, validate_crc: bool) -> None:
        self.path = path
        self.directory = path.is_dir()
        self.closed = False
        self.spans: list[list[Span]] = []
        self.reads: list[tuple[int, int]] = []  # every positioned read, in order (the loaders' threads too)
        self._pool = ThreadPoolExecutor(max_workers=_WORKERS, thread_name_prefix="aoi-live")
        self.reader = _Reader(topics, stamp, validate_crc, self._pool)
        self._current: _File | None = None  # the file being written
        self._ended: list[Path] = []  # the files read to their footer

    def _files(self) -> list[Path]:
        if not self.directory:
            return [self.path]
        return sorted((f for f in self.path.iterdir() if f.suffix == ".mcap" and f.is_file()), key=_natural)

    def refresh(self) -> Recording:
        """Read what was appended since the last refresh; the recording so far."""
        spans: list[Span] = []
        files = self._files()
        while True:
            state = self._current
            if state is None:
                if len(self._ended) >= len(files):
                    break
                log = _CountedLog(files[len(self._ended)], self.reads)
                if log.size < 8:  # not even the magic yet
                    log.close()
                    break
                state = self._current = _File(log, scan_file(log))
                start, first_chunk, first_loose = 0, 0, 0
            else:
                log = _CountedLog(state.path, self.reads)
                if log.size == state.log.size:
                    log.close()
                    break
                state.log.close()
                state.log = log
                first_chunk, first_loose = len(state.scan.chunks), len(state.scan.loose_messages)
                start = resume_scan(log, state.scan)
            self.reader.read_records(state, first_chunk, first_loose)
            scan = state.scan
            spans.append(Span(state.path, start, scan.stop_offset if scan.truncated else log.size))
            if scan.truncated:
                break
            self.reader.end_file(state)
            log.close()
            self._current = None
            self._ended.append(state.path)
        self.spans.append(spans)
        finished = self._current is None and len(self._ended) == len(files) and bool(files)
        self.closed = finished and (not self.directory or (self.path / METADATA).is_file())
        return self.recording()

    def recording(self) -> Recording:
        """What was read so far (once closed: what a read of the finished recording gives)."""
        paths = tuple(self._ended) + (() if self._current is None else (self._current.path,))
        if self.closed:
            return self.reader.result(paths)
        state = self._current
        if state is None:
            return self.reader.result(paths or (self.path,), partial=True)
        note = unfinished_note(state.path, state.scan, state.log.size)
        return self.reader.result(
            paths, partial=True, extra=self.reader.silent_channels(state), warnings=(note,),
            chunks=len(state.scan.chunks),
        )  # fmt: skip

    def close(self) -> None:
        if self._current is not None:
            self._current.log.close()
        self._pool.shutdown(wait=True, cancel_futures=True)


class Db3Live(_Closing):
    """A rosbag2 SQLite3 recording being written: a bag directory, or one ``.db3`` file."""

    def __init__(
        self, path: Path, topics: list[str] | None, stamp: str | None, ros_distro: str, msg_dir: Path | None
    ) -> None:
        self.path = path
        self.closed = False
        self.spans: list[list[Span]] = []
        self.reader = _Db3Reader(topics, stamp, BagTypes(ros_distro, msg_dir))
        self._since: dict[Path, int] = {}  # each file's last row id read
        self._rows: dict[Path, int] = {}  # each file's message rows read
        self._notes: dict[Path, list[str]] = {}  # why each file looks unfinished, at its last read
        self._bag: Db3Bag | None = None

    def _bag_now(self) -> Db3Bag:
        path = self.path
        if path.is_dir() and not (path / METADATA).is_file():
            files = sorted(
                (f for f in path.iterdir() if f.suffix == ".db3" and f.is_file() and f.stat().st_size > 0), key=_natural
            )  # a file SQLite has created but not written to yet waits for the next refresh
            return Db3Bag(tuple(files), None, False, path)
        return db3_bag([path])

    def refresh(self) -> Recording:
        """Read the rows committed since the last refresh; the recording so far."""
        bag = self._bag_now()
        if bag.compression == "file":
            raise LogError(
                f"{self.path} is a file-compressed bag, whose files are compressed as each one closes: it cannot be "
                "followed; read it without --follow"
            )
        closed = bag.metadata  # the metadata.yaml written: this read takes the last rows
        spans: list[Span] = []
        for path in bag.files:
            with ExitStack() as stack:
                db = stack.enter_context(_connect(path, bag.compression, stack))
                try:
                    if not closed and bag.directory is None and closed_in_file(db):
                        closed = True  # a lone .db3 whose writer closed it (before the rows are read: none is missed)
                    before = self.reader.rows
                    self._since[path] = self.reader.read(path, db, bag.compression, self._since.get(path, _NO_ID))
                    spans.append(Span(path, *self.reader.span))
                    self._rows[path] = self._rows.get(path, 0) + self.reader.rows - before
                    self._notes[path] = unfinished_why(path, db, bag)
                except sqlite3.DatabaseError as exc:
                    raise LogError(f"{path} is not a readable rosbag2 .db3 bag (SQLite: {exc})") from None
        self.spans.append(spans)
        self._bag = bag
        self.closed = closed and bool(bag.files)
        return self.recording()

    def recording(self) -> Recording:
        """What was read so far (once closed: what a read of the finished recording gives)."""
        bag = self._bag
        files = bag.files if bag is not None and bag.files else (self.path,)
        topics = list(self.reader.topics.values())
        if self.closed:
            return finish(files, topics, self.reader.wanted, self.reader.stamp, self.reader.warnings)
        notes = [db3_note(p, why, self._rows.get(p, 0)) for p, why in self._notes.items() if why]
        if bag is not None and not bag.files:
            notes.append(f"{self.path} holds no .db3 file yet (a recording about to start)")
        return Recording(
            paths=files, topics=tuple(t.result() for t in topics), warnings=(*self.reader.warnings, *notes), chunks=0
        )

    def close(self) -> None:
        pass  # each refresh closes its connections


def follow_stamps(
    path: str | os.PathLike[str],
    *,
    topics: list[str] | None = None,
    stamp: str | None = None,
    validate_crc: bool = True,
    ros_distro: str = DEFAULT_ROS_DISTRO,
    msg_dir: str | os.PathLike[str] | None = None,
) -> McapLive | Db3Live:
    """A recording to follow as it is written (a context manager; see the module docstring).

    Parameters as :func:`.stamps.read_stamps`, for one recording: an MCAP file, a rosbag2 bag
    directory (``.mcap`` or ``.db3`` files), or one ``.db3`` file.
    """
    given = Path(path)
    check_distro(ros_distro)
    if stamp is not None and stamp != PUBLISH_TIME:
        split_path(stamp)
    if not given.exists():
        raise LogError(f"{given} does not exist (--follow reads a recording that has started)")
    kind = recording_format([given])
    wanted = None if topics is None else list(dict.fromkeys(topics))
    if kind == "ros1":
        raise LogError(
            f"{given} is a ROS 1 bag, which --follow does not read (rosbag record indexes it when it closes); "
            "read it without --follow"
        )
    if kind == "db3":
        return Db3Live(given, wanted, stamp, ros_distro, None if msg_dir is None else Path(msg_dir))
    if given.is_dir() and not any(f.suffix == ".mcap" for f in given.iterdir()):
        raise LogError(f"{given} is a directory without .mcap or .db3 files")
    return McapLive(given, wanted, stamp, validate_crc)


__all__ = ["Db3Live", "McapLive", "Span", "follow_stamps"]
