"""MCAP → read: a log's chunks read, decompressed and CRC-checked by a child process, ahead of the reader.

The reader's own work on a chunk (gathering its messages, the caller's metrics) is numpy on
arrays of a few thousand values: it holds the GIL most of the time, so a decompressing *thread*
beside it gained nothing here (every hand-over of the GIL between two threads waits for the other
virtual CPU; measured: an analyze as fast with threads as serially). A forked child has no GIL
to share: it decompresses chunk k+1 .. k+4 into a ring of shared memory while the reader decodes
chunk k (faster: docs/performance.md §The MCAP log). :func:`loaded_chunks` falls
back to reading in this process where a fork is not safe or not worth it.

Protocol: the child takes a free ring slot (one byte on the *free* pipe), loads the chunk into
it with the reader's checks (:func:`.chunks.load_chunk_into`: read, decompressed into the slot
bounded by its stated size, size and CRC checked) and reports ``(slot, ok, length)`` on the
*ready* pipe; the reader hands the slot back once it is done with it. A chunk the child cannot
load (damaged data, a read error) is reported not ok and the child stops: the reader loads that
chunk itself, which raises the error a reader without the child raises. If the child dies, the
reader loads the rest itself. The child ignores SIGINT (Ctrl-C is the reader's to handle) and is
killed and reaped when the reader stops, early or not.
"""

from __future__ import annotations

import mmap
import os
import signal
import struct
import sys
import threading
from collections.abc import Generator, Iterator, Sequence

from .chunks import load_chunk, load_chunk_into
from .walk import ChunkInfo, LogFile

#: Logs with fewer bytes of records than this are read in this process: below it, a fork and the copies
#: on write after it cost more than the child saves (docs/performance.md §The MCAP log).
MIN_RECORDS_BYTES = 64 << 20
#: Ring slots: chunks decompressed ahead of the reader.
RING_SLOTS = 4
#: Larger stated chunk sizes are read in this process (the ring would be too big).
MAX_RING_CHUNK_BYTES = 64 << 20

_REPORT = struct.Struct("<BBQ")  # slot, ok, length


def _fork_is_safe() -> bool:
    # fork copies only the calling thread: with other threads alive, a lock one of them holds
    # stays held in the child; macOS's system libraries refuse to be used after a fork
    return sys.platform.startswith("linux") and hasattr(os, "fork") and threading.active_count() == 1


def in_this_process(f: LogFile, chunks: Sequence[ChunkInfo], validate_crc: bool) -> Iterator[tuple[ChunkInfo, bytes]]:
    """Each chunk's records, loaded here, in order."""
    for chunk in chunks:
        yield chunk, load_chunk(f, chunk, validate_crc)


def loaded_chunks(
    f: LogFile, chunks: Sequence[ChunkInfo], validate_crc: bool
) -> Generator[tuple[ChunkInfo, bytes | memoryview], None, None]:
    """Each chunk with its records (decompressed, size and CRC checked), in order.

    The records of a chunk are valid until the next one is asked for: copy what is kept.

    Raises
    ------
    LogError
        A chunk cannot be read, decompressed, or fails its CRC check (as :func:`.chunks.load_chunk`).
    """
    slot_bytes = max((c.uncompressed_size for c in chunks), default=0)
    records_bytes = sum(c.uncompressed_size for c in chunks)
    if records_bytes < MIN_RECORDS_BYTES or slot_bytes > MAX_RING_CHUNK_BYTES or not _fork_is_safe():
        yield from in_this_process(f, chunks, validate_crc)
        return
    ring = mmap.mmap(-1, max(slot_bytes, 1) * RING_SLOTS)  # anonymous and shared with the child
    ready_r, ready_w = os.pipe()
    free_r, free_w = os.pipe()
    try:
        pid = os.fork()
    except OSError:
        for fd in (ready_r, ready_w, free_r, free_w):
            os.close(fd)
        yield from in_this_process(f, chunks, validate_crc)
        return
    if pid == 0:  # the child: never returns
        code = 0
        try:
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            os.close(ready_r)
            os.close(free_w)
            _child(f, chunks, validate_crc, ring, slot_bytes, free_r, ready_w)
        except BaseException:  # noqa: BLE001 - the reader loads the chunk itself and reports it
            code = 1
        finally:
            os._exit(code)  # no atexit handlers, no flush of the reader's stdio buffers
    os.close(ready_w)
    os.close(free_r)
    resume = len(chunks)  # the first chunk the child did not load, read here
    try:
        for slot in range(min(RING_SLOTS, len(chunks))):
            _give_back(free_w, slot)
        view = memoryview(ring)
        for i, chunk in enumerate(chunks):
            report = _read_report(ready_r)
            if report is None:
                resume = i  # the child is gone
                break
            slot, ok, length = report
            if not ok:
                yield chunk, load_chunk(f, chunk, validate_crc)  # raises what the child met, in its words
                resume = i + 1
                break
            start = slot * slot_bytes
            yield chunk, view[start : start + length]
            if i + RING_SLOTS < len(chunks):
                _give_back(free_w, slot)
        yield from in_this_process(f, chunks[resume:], validate_crc)
    finally:
        os.close(free_w)
        os.close(ready_r)
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        os.waitpid(pid, 0)


def _give_back(fd: int, slot: int) -> None:
    """Hand a ring slot to the child; if it has stopped, its reports still wait in the pipe."""
    try:
        os.write(fd, bytes((slot,)))
    except BrokenPipeError:
        pass


def _read_report(fd: int) -> tuple[int, bool, int] | None:
    data = b""
    while len(data) < _REPORT.size:
        part = os.read(fd, _REPORT.size - len(data))
        if not part:
            return None
        data += part
    slot, ok, length = _REPORT.unpack(data)
    return slot, bool(ok), length


def _child(
    f: LogFile,
    chunks: Sequence[ChunkInfo],
    validate_crc: bool,
    ring: mmap.mmap,
    slot_bytes: int,
    free_r: int,
    ready_w: int,
) -> None:
    view = memoryview(ring)
    for chunk in chunks:
        token = os.read(free_r, 1)
        if not token:
            return  # the reader stopped
        slot = token[0]
        start = slot * slot_bytes
        # not ok is reported; the reader loads the chunk itself and says what is wrong
        ok = load_chunk_into(f, chunk, validate_crc, view[start : start + slot_bytes])
        os.write(ready_w, _REPORT.pack(slot, ok, chunk.uncompressed_size if ok else 0))
        if not ok:
            return


__all__ = ["MAX_RING_CHUNK_BYTES", "MIN_RECORDS_BYTES", "RING_SLOTS", "in_this_process", "loaded_chunks"]
