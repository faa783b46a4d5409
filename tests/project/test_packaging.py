"""The wheel that a non-editable install gets: every module of the source tree is in it, and imports from it.

pyproject lists the packages explicitly (``recorders/`` installs as ``aoi_trace.recorders``, its rooms as
``aoi_trace.recorders.mcaplog`` and so on), so a new sub-package that is not listed would be missing
from a real install while the editable install of the tests finds it. This builds the wheel from a copy
of the tree and imports every module from the unpacked wheel, with the editable install out of the way.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import sysconfig
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGE_DIRS = {"aoi_trace": "aoi_trace", "aoi_trace/recorders": "recorders", "aoi_trace/analysis": "analysis"}


def source_modules() -> set[str]:
    """The installed paths (aoi_trace/recorders/mcaplog/reader.py, ...) of every source module."""
    found = set()
    for installed, folder in PACKAGE_DIRS.items():
        for path in (ROOT / folder).rglob("*.py"):
            rel = path.relative_to(ROOT / folder)
            if installed == "aoi_trace" and rel.parts[0] in ("recorders", "analysis"):
                continue
            found.add(f"{installed}/{rel.as_posix()}")
    return found


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("wheel")
    tree = tmp / "src"
    shutil.copytree(
        ROOT,
        tree,
        ignore=shutil.ignore_patterns(".git", ".venv", ".mypy_tree", ".mypy_cache", "build", "*.egg-info", "runs",
                                      "__pycache__", "node_modules"),
    )  # fmt: skip
    out = tmp / "dist"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(out), str(tree)],
        check=True,
        capture_output=True,
        timeout=300,
    )
    (whl,) = out.glob("aoi_trace-*.whl")
    return whl


def test_the_wheel_holds_every_module(wheel: Path) -> None:
    names = set(zipfile.ZipFile(wheel).namelist())
    missing = sorted(source_modules() - names)
    assert not missing, f"modules left out of the wheel: {missing}"
    assert "aoi_trace/py.typed" in names


def test_the_wheels_version_is_the_one_the_package_reports(wheel: Path) -> None:
    # pyproject reads the version from aoi_trace/_version.py, which the package imports (no importlib.metadata)
    from aoi_trace._version import VERSION

    metadata = next(n for n in zipfile.ZipFile(wheel).namelist() if n.endswith(".dist-info/METADATA"))
    text = zipfile.ZipFile(wheel).read(metadata).decode()
    assert re.search(r"^Version: (.+)$", text, re.M).group(1) == VERSION  # type: ignore[union-attr]
    assert wheel.name.startswith(f"aoi_trace-{VERSION}-")
    check = "import sys, aoi_trace; print(aoi_trace.__version__, 'importlib.metadata' in sys.modules)"
    proc = subprocess.run(
        [sys.executable, "-c", check],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.stdout.split() == [VERSION, "False"], proc.stderr


def test_every_module_imports_from_the_unpacked_wheel(wheel: Path, tmp_path: Path) -> None:
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    modules = sorted(m.removesuffix(".py").removesuffix("/__init__").replace("/", ".") for m in source_modules())
    modules.remove("aoi_trace.__main__")  # runs the CLI
    script = (
        "import importlib, sys\n"
        f"sys.path[:0] = [{str(site)!r}]\n"
        f"mods = {modules!r}\n"
        "for m in mods:\n"
        "    mod = importlib.import_module(m)\n"
        f"    assert mod.__file__.startswith({str(site)!r}), (m, mod.__file__)\n"
        "print(len(mods))\n"
    )
    # -S: no site processing, so the editable install's import hook is not loaded; the dependencies come
    # from the venv's site-packages as a plain path
    deps = sysconfig.get_paths()["purelib"]
    proc = subprocess.run(
        [sys.executable, "-S", "-c", f"import sys; sys.path.append({deps!r})\n" + script],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    assert int(proc.stdout) == len(modules)


def test_pyproject_license_is_an_spdx_string_and_setuptools_can_read_it() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert project["project"]["license"] == "MIT"
    # PEP 639 license expressions need setuptools >= 77
    (requirement,) = [r for r in project["build-system"]["requires"] if r.startswith("setuptools")]
    assert int(requirement.split(">=")[1].split(".")[0]) >= 77


def test_make_demo_installs_the_runtime_only() -> None:
    """`make demo` builds .venv with the runtime dependencies (its own stamp); `make test` adds the extras."""
    make = (ROOT / "Makefile").read_text()
    demo_rule = re.search(r"^demo: (.*)$", make, re.M)
    test_rule = re.search(r"^test: (.*)$", make, re.M)
    assert demo_rule and test_rule
    runtime, full = demo_rule.group(1).split()[0], test_rule.group(1).split()[0]
    assert runtime != full
    recipe = make.split(f"{runtime}:", 1)[1].split("\n\n", 1)[0]
    assert "pip install" in recipe and "-e ." in recipe and "[test]" not in recipe
    assert "[test]" in make.split(f"{full}:", 1)[1].split("\n\n", 1)[0]
