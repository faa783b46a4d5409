"""The documentation's examples, run: every ``$ aoi-trace ...`` line of README.md and docs/*.md, checked.

What is an example
    A fenced block (```` ``` ````) of README.md or docs/*.md holding lines that start with
    ``$ aoi-trace `` (or ``$ .venv/bin/aoi-trace ``). Each such line is a command; the lines after
    it, up to the next ``$`` line or the end of the block, are its output. A command line ending in
    ``\\`` continues on the next line. Two helper lines may appear in the same blocks and run too:
    ``$ .venv/bin/python scripts/NAME.py ...`` (the repository's script, with this interpreter) and
    ``$ head -c N FILE > OUT`` (the first N bytes of FILE, done in Python). Any other ``$`` line in
    such a block is an error of the page, not skipped. A fence whose info string holds ``file=NAME``
    (e.g. ```` ```toml file=sweep.toml ````) is a file the later examples read: its lines are
    written to NAME in the page's directory, at that point of the page.

How a page runs
    The examples of one page run in order, in one fresh temporary directory holding symbolic links
    ``sample_logs`` and ``scripts`` to the repository's folders, so that earlier examples may
    create files that later ones use. stdout and stderr are read together, unbuffered, as a terminal
    shows them (no progress bars: the output is a pipe). An ``aoi-trace`` command runs in this process
    as the console script runs it (:func:`conftest.console`: its entry function, with the page's
    directory, environment, warning filters and standard streams as the console script has them, file
    descriptors 1 and 2 read too); the console script installed next to ``sys.executable`` runs as a
    process of its own for what needs one (:func:`needs_a_process`: sweeps that run, following, viewers).
    A fence whose info string holds ``slow:`` and a reason (e.g. ```` ```console slow: a local Dask
    cluster, about a minute ````) makes its page a slow one: the whole page, in order (its later
    examples may need the slow one's files), is run by ``test_slow_page_examples``, marked ``slow``,
    instead of ``test_page_examples``; at most five fences may be slow. ``make test`` runs the slow
    tests too, as it runs every test; ``-m 'not slow'`` leaves them out.

How output is compared
    - A line ``...`` (any indentation) stands for any number of lines, none included.
    - Every other shown line matches one printed line, in order, after trailing blanks are cut.
      Runs of blanks match runs of blanks (one or more). Text matches exactly.
    - A number (``-12``, ``1,000,000``, ``0.1234``, ``1.5e-05``; not a part of a word such as
      ``d1_meas`` or ``0x3f``) matches a printed number that rounds to it at the digits shown: the
      printed value must lie within half a unit of the shown number's last digit (``0.1234`` accepts
      0.12335 .. 0.12345, so a printed ``0.12344`` matches; ``180,084`` accepts only 180,084). So
      a page may shorten a long number, and an edited digit fails.
    - A placeholder ``<word>`` (lower-case letters, blanks or hyphens inside angle brackets, e.g.
      ``<ms>``, ``<url>``, ``<size>``) matches any non-empty text: for what depends on the machine
      (timings, rates, sizes in MB, addresses, temporary paths).
    - A line ending in ``# machine-dependent`` has its text compared and its numbers not.
    - The exit status must be 0, or 2 when the output shown holds a line starting
      ``aoi-trace: error:``, or N when the command line ends in the shell comment ``# exit N``.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from dataclasses import dataclass
from decimal import Decimal
from pathlib import Path

import pytest
from conftest import console

ROOT = Path(__file__).resolve().parents[2]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
AOI_TRACE = Path(sys.executable).parent / "aoi-trace"
MAX_SLOW_FENCES = 5
MACHINE = "# machine-dependent"
SUBPROCESS_FLAGS = {"--follow", "--view", "--serve", "--spawn", "--connect"}

FENCE = re.compile(r"^\s*```(.*)$")
PROGRAMS = ("aoi-trace ", ".venv/bin/aoi-trace ")
NUMBER = r"[0-9][0-9,]*(?:\.[0-9]+)?(?:[eE][-+]?[0-9]+)?"
# a number not inside a word: not after a letter, digit, underscore or dot, nor before a letter, digit or underscore
TOKEN = re.compile(rf"(?P<ph><[a-z][a-z -]*>)|(?P<num>(?<![\w.])-?{NUMBER}(?![\w]))|(?P<ws>\s+)")


@dataclass(frozen=True)
class Example:
    """One command of a page and the output lines it shows."""

    page: str
    line: int  # 1-based line of the command in the page
    command: str
    expected: tuple[str, ...]
    slow: str | None  # the reason, when the fence is marked slow


def examples(page: Path) -> list[Example]:
    """The commands of ``page``'s fenced blocks that run aoi-trace, in page order, with their shown output."""
    found: list[Example] = []
    lines = page.read_text(encoding="utf-8").splitlines()
    i = 0
    while i < len(lines):
        opening = FENCE.match(lines[i])
        if not opening:
            i += 1
            continue
        info = opening.group(1)
        slow = info.split("slow:", 1)[1].strip() if "slow:" in info else None
        body_start = i + 1
        j = body_start
        while j < len(lines) and not FENCE.match(lines[j]):
            j += 1
        body = lines[body_start:j]
        written = re.search(r"\bfile=(\S+)", info)
        if written:
            found.append(Example(page.name, body_start + 1, f"write {written.group(1)}", tuple(body), slow))
        elif any(b.startswith("$ " + p) for b in body for p in PROGRAMS):
            found.extend(_commands(page.name, body_start, body, slow))
        i = j + 1
    return found


def _commands(page: str, first: int, body: list[str], slow: str | None) -> list[Example]:
    out: list[Example] = []
    k = 0
    while k < len(body):
        if not body[k].startswith("$ "):
            raise AssertionError(f"{page}:{first + k + 1}: output before any command in a block of examples")
        start, command = k, body[k][2:]
        while command.endswith("\\"):
            k += 1
            command = command[:-1] + " " + body[k].strip()
        k += 1
        expected_start = k
        while k < len(body) and not body[k].startswith("$ "):
            k += 1
        out.append(Example(page, first + start + 1, command, tuple(body[expected_start:k]), slow))
    return out


def argv_of(command: str) -> tuple[list[str], int | None, str | None]:
    """The argv to run for a page's command line, the exit status it asks for (``# exit N``), and the file
    a ``head -c N FILE > OUT`` line writes (that line is done in Python: argv is then ``[N, FILE]``)."""
    status = None
    comment = re.search(r"\s#\s*exit\s+(\d+)\s*$", command)
    if comment:
        status = int(comment.group(1))
    words = shlex.split(command, comments=True)
    if words[0] in ("aoi-trace", ".venv/bin/aoi-trace"):
        return [str(AOI_TRACE), *words[1:]], status, None
    if words[0] == ".venv/bin/python" and len(words) > 1 and words[1].startswith("scripts/"):
        return [sys.executable, *words[1:]], status, None
    if words[0] == "head" and len(words) == 6 and words[1] == "-c" and words[4] == ">":
        return [words[2], words[3]], status, words[5]
    raise AssertionError(f"not a command the documentation test runs: {command}")


def expected_status(example: Example, asked: int | None) -> int:
    if asked is not None:
        return asked
    return 2 if any(line.startswith("aoi-trace: error:") for line in example.expected) else 0


def line_matches(shown: str, printed: str) -> bool:
    """Whether a printed line matches a shown one under the rules of this module's docstring."""
    compare_numbers = True
    shown = shown.rstrip()
    if shown.endswith(MACHINE):
        shown, compare_numbers = shown[: -len(MACHINE)].rstrip(), False
    pattern, numbers, pos = [], [], 0
    for m in TOKEN.finditer(shown):
        pattern.append(re.escape(shown[pos : m.start()]))
        if m.group("ph"):
            pattern.append(".+?")
        elif m.group("num"):
            pattern.append(rf"(-?{NUMBER})")
            numbers.append(m.group("num"))
        else:
            pattern.append(r"\s+")
        pos = m.end()
    pattern.append(re.escape(shown[pos:]))
    match = re.fullmatch("".join(pattern), printed.rstrip())
    if match is None:
        return False
    if not compare_numbers:
        return True
    return all(number_matches(s, p) for s, p in zip(numbers, match.groups(), strict=True))


def number_matches(shown: str, printed: str) -> bool:
    """``printed`` rounds to ``shown`` at the digits shown: within half a unit of its last digit."""
    s, p = Decimal(shown.replace(",", "")), Decimal(printed.replace(",", ""))
    half_unit = Decimal(5).scaleb(s.as_tuple().exponent - 1)  # type: ignore[operator]
    return abs(p - s) <= half_unit


def output_matches(shown: tuple[str, ...], printed: list[str]) -> bool:
    """Whether the printed lines match the shown ones, ``...`` eliding any number of lines."""
    memo: dict[tuple[int, int], bool] = {}

    def match(i: int, j: int) -> bool:
        if (i, j) in memo:
            return memo[i, j]
        if i == len(shown):
            result = j == len(printed)
        elif shown[i].strip() == "...":
            result = any(match(i + 1, k) for k in range(j, len(printed) + 1))
        else:
            result = j < len(printed) and line_matches(shown[i], printed[j]) and match(i + 1, j + 1)
        memo[i, j] = result
        return result

    return match(0, 0)


def workdir(tmp_path: Path) -> Path:
    """A page's working directory: sample_logs/ and scripts/ linked from the repository."""
    for name in ("sample_logs", "scripts"):
        (tmp_path / name).symlink_to(ROOT / name, target_is_directory=True)
    return tmp_path


def needs_a_process(argv: list[str]) -> bool:
    """Whether an example runs as a process of its own rather than in this one (:func:`conftest.console`):
    a script, a sweep that runs (its Dask cluster starts worker processes and a scheduler, and sets up
    logging and SIGINT masks; ``--dry-run`` only reads its files), and what follows a recording, serves
    or spawns a viewer (servers, child processes, signals); the rest only read and write files and print."""
    sweep = argv[1] == "sweep" and "--dry-run" not in argv
    return argv[0] != str(AOI_TRACE) or sweep or not SUBPROCESS_FLAGS.isdisjoint(argv)


def run(example: Example, cwd: Path) -> None:
    """Run one example in ``cwd`` and fail, naming its page and line, unless it prints what the page shows."""
    where = f"{example.page}:{example.line}: $ {example.command}"
    if example.command.startswith("write "):  # a fence ```toml file=NAME: the page's file, as shown
        (cwd / example.command.removeprefix("write ")).write_text("\n".join(example.expected) + "\n")
        return
    argv, asked, head_out = argv_of(example.command)
    if head_out is not None:
        count, source = int(argv[0]), cwd / argv[1]
        (cwd / head_out).write_bytes(source.read_bytes()[:count])
        assert example.expected == (), f"{where}: head shows no output"
        return
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "COLUMNS": "100", "NO_COLOR": "1"}
    env.pop("DASK_SCHEDULER_ADDRESS", None)
    if needs_a_process(argv):
        proc = subprocess.run(argv, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, check=False)
        returncode, text = proc.returncode, proc.stdout.decode("utf-8", "replace")
    else:
        returncode, text = console(argv[1:], cwd, env)
    printed = text.splitlines()
    status = expected_status(example, asked)
    shown = "\n".join(example.expected)
    got = "\n".join(printed)
    assert returncode == status, f"{where}\nexit status {returncode}, the page expects {status}:\n{got}"
    lone = (s for s in example.expected if s.strip() != "..." and not any(line_matches(s, p) for p in printed))
    unmatched = next(lone, None)
    hint = f"\nno printed line matches the shown line:\n{unmatched}" if unmatched is not None else ""
    assert output_matches(example.expected, printed), f"{where}{hint}\nthe page shows:\n{shown}\nit printed:\n{got}"


def _ids(pages: list[Path]) -> list[str]:
    return [p.relative_to(ROOT).as_posix() for p in pages]


FAST_PAGES = [p for p in PAGES if examples(p) and not any(e.slow for e in examples(p))]
SLOW_PAGES = [p for p in PAGES if any(e.slow for e in examples(p))]


@pytest.mark.parametrize("page", FAST_PAGES, ids=_ids(FAST_PAGES))
def test_page_examples(page: Path, tmp_path: Path) -> None:
    """Every example of a page prints what the page shows (the pages without a slow fence)."""
    cwd = workdir(tmp_path)
    for example in examples(page):
        run(example, cwd)


@pytest.mark.slow
@pytest.mark.parametrize("page", SLOW_PAGES, ids=_ids(SLOW_PAGES))
def test_slow_page_examples(page: Path, tmp_path: Path) -> None:
    """The pages with a fence marked slow: all their examples in order (a slow one may make a later one's file)."""
    cwd = workdir(tmp_path)
    for example in examples(page):
        run(example, cwd)


def test_the_pages_have_examples_and_few_slow_fences() -> None:
    """The test sees the examples: the README and the guides hold some, and at most five fences are slow."""
    assert examples(ROOT / "README.md")
    assert sum(1 for p in PAGES if examples(p)) >= 8
    slow_fences = {(e.page, e.slow) for p in PAGES for e in examples(p) if e.slow}
    assert len(slow_fences) <= MAX_SLOW_FENCES, slow_fences


# --------------------------------------------------------------------------- the comparison rule itself
@pytest.mark.parametrize(
    ("shown", "printed", "ok"),
    [
        ("E[f(Δ)]   3.852021486   (J)", "E[f(Δ)]   3.852021486   (J)", True),
        ("mean 0.1234", "mean 0.12344", True),  # shortened: rounds to the shown digits
        ("mean 0.1234", "mean 0.12346", False),
        ("mean 0.1235", "mean 0.1234", False),  # an edited digit
        ("slots 180,084", "slots 180,085", False),
        ("slots 180,084", "slots 180,084", True),
        ("a   b", "a b", True),  # runs of blanks
        ("recorded 10 slots (<size>, <time>)", "recorded 10 slots (1.2 MB, 0.3 s)", True),
        ("recorded 10 slots (<size>)", "recorded 11 slots (1.2 MB)", False),
        ("took 1.25 s, 0.80 M slots/s  # machine-dependent", "took 9.5 s, 0.1 M slots/s", True),
        ("took 1.25 s  # machine-dependent", "took 9.5 ms", False),
        ("p 1.5e-05", "p 1.54e-05", True),
        ("p 1.5e-05", "p 1.56e-05", False),
        ("d1_meas.mcap 3", "d1_meas.mcap 3", True),
        ("x -0.5", "x 0.5", False),
    ],
)
def test_line_rule(shown: str, printed: str, ok: bool) -> None:
    assert line_matches(shown, printed) is ok


def test_ellipsis_elides_any_number_of_lines() -> None:
    assert output_matches(("a", "...", "d"), ["a", "b", "c", "d"])
    assert output_matches(("a", "...", "d"), ["a", "d"])
    assert not output_matches(("a", "d"), ["a", "b", "d"])
    assert not output_matches(("a",), ["a", "b"])  # without "...", every printed line is shown
    assert output_matches(("a", "  ..."), ["a", "b"])


def test_examples_are_read_from_the_fences(tmp_path: Path) -> None:
    """Commands, continuation lines, shown output, files, slow fences and ``# exit N``, as a page holds them."""
    page = tmp_path / "page.md"
    page.write_text(
        "text\n"
        "```toml file=a.toml\nx = 1\n```\n"
        "```console\n$ aoi-trace theory --A 0.9 \\\n    --policy optimal\nline one\n...\n"
        "$ aoi-trace info x.mcap --check  # exit 1\n```\n"
        "```\nno command here\n```\n"
        "```console slow: a long run\n$ aoi-trace table\nT\n```\n"
    )
    found = examples(page)
    assert [(e.line, e.command, e.expected, e.slow) for e in found] == [
        (3, "write a.toml", ("x = 1",), None),
        (6, "aoi-trace theory --A 0.9  --policy optimal", ("line one", "..."), None),
        (10, "aoi-trace info x.mcap --check  # exit 1", (), None),
        (16, "aoi-trace table", ("T",), "a long run"),
    ]
    argv, status, _ = argv_of(found[2].command)
    assert argv[1:] == ["info", "x.mcap", "--check"] and status == 1
    assert expected_status(found[1], None) == 0
    assert expected_status(Example("p", 1, "x", ("aoi-trace: error: no",), None), None) == 2
    with pytest.raises(AssertionError, match="not a command"):
        argv_of("rm -rf x")
