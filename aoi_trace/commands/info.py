"""Read: ``aoi-trace info``, what a log holds, and with ``--check`` whether it is sound (like ``mcap doctor``).

The work is done by :mod:`aoi_trace.recorders.mcaplog.doctor`; this module puts it in words.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from aoi_trace.commands.progress import byte_progress
from aoi_trace.defaults import DEFAULT_ROS_DISTRO
from aoi_trace.recorders.bags.info import describe_bag, is_bag
from aoi_trace.recorders.bags.stamps import recording_files
from aoi_trace.recorders.mcaplog.doctor import check as check_log
from aoi_trace.recorders.mcaplog.doctor import describe

EXIT_OK, EXIT_PROBLEMS = 0, 1


def _size(n: float) -> str:
    for unit in ("bytes", "kB", "MB", "GB", "TB"):
        if n < 1000 or unit == "TB":
            return f"{n:,.0f} {unit}" if unit == "bytes" else f"{n:.3g} {unit}"
        n /= 1000
    return f"{n} TB"  # pragma: no cover


def _slot_length(ns: int) -> str:
    for unit, size in (("s", 10**9), ("ms", 10**6), ("µs", 10**3)):
        if ns % size == 0:
            return f"{ns // size:,} {unit}"
    return f"{ns:,} ns"


def _duration(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.6g} s"
    if seconds < 2 * 3600:
        return f"{seconds / 60:.4g} min"
    return f"{seconds / 3600:.4g} h"


def format_info(info: dict[str, Any]) -> str:
    """The text ``aoi-trace info`` prints for one log."""
    state = "finished (summary and footer)"
    if not info["finished"]:
        state = f"{'truncated' if info['truncated'] else 'damaged'}: {info['damage'] or 'no footer'}"
    lines = [f"{info['path']}   {info['bytes']:,} bytes, written by {info['library'] or '?'}, {state}"]

    def row(label: str, text: str) -> None:
        lines.append(f"  {label:<12} {text}")

    if info["slots"] is not None:
        first = info["first_slot"] or 0
        span = f"{first:,} .. {first + info['slots'] - 1:,}" if info["slots"] else "none"
        per = ""
        if info["slot_ns"] is not None:
            per = f", {_duration(info['duration_s'])} at {_slot_length(info['slot_ns'])} per slot"
        noise = "with noise" if info["noise"] else "no noise"
        if info.get("loops"):  # a network log: each loop's dimensions
            row("slots", f"{info['slots']:,} ({span}){per}; {len(info['loops'])} loops")
            for lp in info["loops"]:
                with_noise = "with noise" if lp["noise"] else "no noise"
                row(f"  loop {lp['loop']}", f"d = {lp['d']}, q = {lp['q']}, {with_noise}")
        else:
            row("slots", f"{info['slots']:,} ({span}){per}; d = {info['d']}, q = {info['q']}, {noise}")
        row("packets", f"{info['packets']:,} departures, {info['samples']:,} samples")
    if info["error"]:
        row("unreadable", info["error"])
    if not info["aoi_trace_log"]:  # a ROS 2 bag or another tool's recording: its records, as mcap info shows them
        span = info["log_time_ns"]
        over = f" over {_duration((span[1] - span[0]) / 1e9)} of log time" if span else ""
        profile = f", profile {info['profile']!r}" if info["profile"] else ""
        row("messages", f"{info['messages']:,}{over}{profile} (not an aoi-trace log: no slots, no topic contract)")
    width = max((len(t["topic"]) for t in info["topics"]), default=0)
    for i, t in enumerate(info["topics"]):
        count = "?" if t["messages"] is None else f"{t['messages']:,}"
        schema = t["schema"] or "(no schema)"
        row("topics" if i == 0 else "", f"{t['topic']:<{width}}  {count:>12}  {t['message_encoding']:<9} {schema}")
    ch = info["chunks"]
    if ch["count"]:
        kinds = ", ".join(f"{n} {name}" for name, n in ch["compression"].items())
        ratio = ch["uncompressed_bytes"] / ch["compressed_bytes"] if ch["compressed_bytes"] else 1.0
        row(
            "chunks",
            f"{ch['count']:,} ({kinds}): {_size(ch['uncompressed_bytes'])} of records in "
            f"{_size(ch['compressed_bytes'])} (ratio {ratio:.3g}), "
            f"{_size(ch['smallest_uncompressed'])} .. {_size(ch['largest_uncompressed'])} each; "
            f"message indexes {_size(ch['message_index_bytes'])}",
        )
    else:
        row("chunks", f"none ({info['unchunked_messages']:,} messages outside chunks)")
    row("metadata", ", ".join(info["metadata"]) or "none")
    if info["recovery"]:
        rec = info["recovery"]
        row(
            "recovered", f"from {rec.get('source')} ({rec.get('chunks_kept')} of {rec.get('chunks_found')} chunks kept)"
        )
    config = info["config"]
    if config:
        keys = list(config)
        w = max(len(k) for k in keys)
        for i, key in enumerate(keys):
            row("config" if i == 0 else "", f"{key:<{w}}  {json.dumps(config[key])}")
        asked = config.get("slots")
        if isinstance(asked, int) and info["slots"] is not None and asked != info["slots"]:
            row("", f"(the run asked for {asked:,} slots; the log holds {info['slots']:,})")
    elif info["aoi_trace_log"]:
        row("config", "none (no aoi_trace.config metadata: analyze has no theory columns)")
    for w in info["warnings"]:
        row("warning", w)
    return "\n".join(lines)


def format_bag_info(info: dict[str, Any]) -> str:
    """The text ``aoi-trace info`` prints for a rosbag2 .db3 bag or a ROS 1 bag."""
    files = info["files"]
    more = f" in {len(files)} files" if len(files) > 1 else ""
    lines = [f"{info['path']}   {info['format']}, {info['bytes']:,} bytes{more}, {info['messages']:,} messages"]
    width = max((len(t["topic"]) for t in info["topics"]), default=0)
    types = max((len(t["type"]) for t in info["topics"]), default=0)
    for i, t in enumerate(info["topics"]):
        stamp = f"stamp {t['stamp']}" if t["stamp"] else f"no stamp ({t['reason']})"
        label = "topics" if i == 0 else ""
        what = f"{t['messages']:>12,}  {t['message_encoding']:<5} {t['type']:<{types}}"
        lines.append(f"  {label:<12} {t['topic']:<{width}}  {what}   {stamp}")
    if not info["topics"]:
        lines.append(f"  {'topics':<12} none")
    if info["chunks"] is not None:
        lines.append(f"  {'chunks':<12} {info['chunks']:,}")
    for w in info["warnings"]:
        lines.append(f"  {'warning':<12} {w}")
    return "\n".join(lines)


@dataclass(frozen=True, kw_only=True)
class InfoResult:
    """``aoi-trace info``: one description per log (with ``--check``, its problems and notes)."""

    rows: list[dict[str, Any]]
    checked: bool

    @property
    def exit_code(self) -> int:
        """1 when ``--check`` found a problem in some log, else 0."""
        return EXIT_PROBLEMS if any(row.get("problems") for row in self.rows) else EXIT_OK

    def to_json(self) -> Any:
        """``info --json``: one object, a list for several logs."""
        return self.rows[0] if len(self.rows) == 1 else self.rows

    def text(self) -> str:
        out = []
        for info in self.rows:
            text = format_bag_info(info) if "bag_format" in info else format_info(info)
            if self.checked:
                problems = info["problems"]
                verdict = "sound: no problems found" if not problems else f"{len(problems)} problem(s):"
                text += f"\n  {'check':<12} {verdict}"
                text += "".join(f"\n    - {p}" for p in problems)
                text += "".join(f"\n  {'note':<12} {n}" for n in info["notes"])
            out.append(text)
        return "\n\n".join(out)


def run(
    files: Sequence[str | Path],
    *,
    check: bool = False,
    ros_distro: str = DEFAULT_ROS_DISTRO,
    msg_dir: str | Path | None = None,
) -> InfoResult:
    """Describe each log; with ``check``, validate it too (:func:`aoi_trace.recorders.mcaplog.doctor.check`).

    A rosbag2 ``.db3`` bag or a ROS 1 bag is described by :func:`aoi_trace.recorders.bags.info.describe_bag`
    (read whole: with ``check``, that every message reads is the check).
    """
    rows = []
    for path in files:
        if is_bag(path):
            info = describe_bag(path, ros_distro=ros_distro, msg_dir=msg_dir)
            if check:
                info["problems"] = []
                info["notes"] = ["a bag's check is that every message reads (the record checks are MCAP's)"]
            rows.append(info)
            continue
        for one in recording_files([path]):  # a rosbag2 directory: each of its .mcap files
            info = describe(one)
            if check:
                with byte_progress(f"check {one.name}") as progress:
                    result = check_log(one, progress=progress)
                info["problems"], info["notes"] = result.problems, result.notes
            rows.append(info)
    return InfoResult(rows=rows, checked=check)
