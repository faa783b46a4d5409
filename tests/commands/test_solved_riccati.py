"""The command line's store of solved Riccati equations (aoi_trace/commands/solved_riccati.py): a later run
with the same default controller reads P back bit for bit, imports no scipy.linalg, and writes the same log;
a damaged, foreign or unwritable store costs only the time of solving."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
from logs import CELL

from aoi_trace.commands import solved_riccati
from aoi_trace.commands.cli import main
from aoi_trace.model import remember_riccati, solves_riccati


def record(tmp_path: Path, name: str, *extra: str) -> bytes:
    """``aoi-trace record`` in this process (500 slots of the default loop unless ``extra`` says otherwise)."""
    out = tmp_path / name
    assert main(["record", "--slots", "500", "--seed", "3", "--quiet", "-o", str(out), *extra]) == 0
    return out.read_bytes()


def entries(cache: Path) -> list[Path]:
    return sorted((cache / "riccati").glob("*.json"))


@pytest.fixture(autouse=True)
def forget_the_store() -> object:
    """Each test's runs install a store in its own directory; later tests in this process solve anew."""
    yield
    remember_riccati(None)


@pytest.fixture
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv(solved_riccati.ENV, str(tmp_path / "cache"))
    return tmp_path / "cache"


def test_the_first_run_keeps_scipys_p_and_later_runs_write_the_same_log(
    tmp_path: Path, cache: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    args = ("--A", "1.3", "--Q", "2", "--R", "0.5")
    first = record(tmp_path, "first.mcap", *args)
    [entry] = entries(cache)
    kept = json.loads(entry.read_text())["P"]
    want = scipy.linalg.solve_discrete_are(np.array([[1.3]]), np.eye(1), np.array([[2.0]]), np.array([[0.5]]))
    assert float.fromhex(kept[0][0]) == want[0, 0]  # the very bits scipy returns
    assert record(tmp_path, "second.mcap", *args) == first
    monkeypatch.setenv(solved_riccati.ENV, "off")
    assert record(tmp_path, "solved.mcap", *args) == first  # the log of a run that keeps nothing
    assert entries(cache) == [entry]


def test_a_kept_solution_spares_the_import_of_scipy_linalg(tmp_path: Path) -> None:
    """In a fresh process (what a user runs): the first record of a loop imports scipy.linalg, the next does not."""
    probe = (
        "import sys; from aoi_trace.commands.cli import main; "
        f"code = main(['record', '--slots', '200', '--quiet', '--force', '-o', {str(tmp_path / 'r.mcap')!r}]); "
        "print(code, 'scipy.linalg' in sys.modules)"
    )
    env = {**os.environ, solved_riccati.ENV: str(tmp_path / "cache")}
    runs = [subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True, check=True)
            for _ in range(2)]  # fmt: skip
    assert [r.stdout.split() for r in runs] == [["0", "True"], ["0", "False"]]


def test_a_network_keeps_one_entry_per_distinct_loop(tmp_path: Path, cache: Path) -> None:
    cell = tmp_path / "cell.toml"
    cell.write_text(CELL + '[[loop]]\nname = "twin"\nA = 0.95\nchannel = "poisson:mean=3"\n')  # the conveyor's plant
    first = record(tmp_path, "net.mcap", "--loops", str(cell))
    assert len(entries(cache)) == 3
    assert record(tmp_path, "net2.mcap", "--loops", str(cell)) == first


def flip_last_bit(text: str) -> str:
    entry = json.loads(text)
    value = np.float64(float.fromhex(entry["P"][0][0])).view(np.uint64) ^ np.uint64(1)
    entry["P"][0][0] = float(value.view(np.float64)).hex()
    return json.dumps(entry)


def consistent_but_wrong(text: str) -> str:
    """P doubled, with its digest made to match: only the check that P solves the equation catches it."""
    entry = json.loads(text)
    P = np.array([[2.0 * float.fromhex(entry["P"][0][0])]])
    entry["P"] = [[float(P[0, 0]).hex()]]
    entry["sha256"] = solved_riccati._digest(entry["key"], P)
    return json.dumps(entry)


def the_other_root(text: str) -> str:
    """The Riccati equation's other solution (a = 1.3, b = q = 1, r = 0.5: b²P² + (r(1-a²) - qb²)P - qr = 0), which
    solves the equation but does not stabilise the loop; with its digest made to match."""
    entry = json.loads(text)
    c1 = 0.5 * (1.0 - 1.3**2) - 1.0
    P = np.array([[(-c1 - np.sqrt(c1 * c1 + 4.0 * 0.5)) / 2.0]])
    entry["P"] = [[float(P[0, 0]).hex()]]
    entry["sha256"] = solved_riccati._digest(entry["key"], P)
    return json.dumps(entry)


DAMAGE = {
    "truncated": lambda text: text[: len(text) // 2],
    "empty": lambda text: "",
    "not json": lambda text: "\x00\xff" * 40,
    "a list": lambda text: "[1, 2]",
    "nested deep": lambda text: "[" * 100_000,
    "last bit of P": flip_last_bit,
    "consistent but wrong": consistent_but_wrong,
    "the other root": the_other_root,
    "P of another shape": lambda text: text.replace('"P": [[', '"P": [["0x1p+0"], ['),
    "another format": lambda text: text.replace("riccati 1", "riccati 0"),
}


@pytest.mark.parametrize("damage", DAMAGE)
def test_a_damaged_entry_is_solved_again_and_rewritten(tmp_path: Path, cache: Path, damage: str) -> None:
    args = ("--A", "1.3", "--R", "0.5")
    first = record(tmp_path, "first.mcap", *args)
    [entry] = entries(cache)
    sound = entry.read_text()
    entry.write_text(DAMAGE[damage](sound), encoding="utf-8", errors="surrogateescape")
    assert record(tmp_path, "again.mcap", *args) == first
    assert entry.read_text() == sound


def test_the_other_root_solves_the_equation_but_is_refused() -> None:
    """The check :func:`aoi_trace.model.solves_riccati` applies to a stored P, against the scalar closed form."""
    A, B, Q, R = (np.array([[v]]) for v in (1.3, 1.0, 1.0, 0.5))
    c1 = 0.5 * (1.0 - 1.3**2) - 1.0
    roots = [(-c1 + s * np.sqrt(c1 * c1 + 4.0 * 0.5)) / 2.0 for s in (1.0, -1.0)]
    assert [solves_riccati(A, B, Q, R, np.array([[p]])) for p in roots] == [True, False]
    assert not solves_riccati(A, B, Q, R, np.array([[roots[0] * (1 + 1e-6)]]))


def no_space(*_args: object, **_kwargs: object) -> None:
    raise OSError(28, "No space left on device")


@pytest.mark.parametrize("where", ["a file", "a full disk", "a failing rename"])
def test_a_store_that_cannot_be_written_costs_only_the_solving(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], where: str
) -> None:
    monkeypatch.setenv(solved_riccati.ENV, "off")
    want = record(tmp_path, "want.mcap")
    store = tmp_path / "store"
    if where == "a file":
        store.write_text("not a directory")
    elif where == "a full disk":
        monkeypatch.setattr(solved_riccati.json, "dump", no_space)
    else:
        real_replace = os.replace

        def replace(src: str, dst: Path) -> None:
            (no_space if store in Path(dst).parents else real_replace)(src, dst)

        monkeypatch.setattr(os, "replace", replace)
    monkeypatch.setenv(solved_riccati.ENV, str(store))
    capsys.readouterr()
    assert record(tmp_path, "got.mcap") == want
    assert capsys.readouterr().err == ""
    if where != "a file":
        assert list((store / "riccati").iterdir()) == []  # no entry, no temporary file left


def test_another_installation_does_not_take_the_entry(
    tmp_path: Path, cache: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    first = record(tmp_path, "first.mcap")
    monkeypatch.setattr(solved_riccati, "_installation", lambda: b"scipy 0.0 on another processor")
    assert record(tmp_path, "other.mcap") == first
    assert len(entries(cache)) == 2  # one entry per installation


def test_where_the_store_is(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.delenv(solved_riccati.ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert solved_riccati.cache_directory() == tmp_path / "xdg" / "aoi-trace"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert solved_riccati.cache_directory() == tmp_path / "home" / ".cache" / "aoi-trace"
    monkeypatch.setenv(solved_riccati.ENV, "off")
    assert solved_riccati.cache_directory() is None
