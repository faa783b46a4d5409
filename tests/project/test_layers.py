"""The package's four layers import one way only: core <- recorders <- analysis <- commands.

Layers by path (as ``aoi_trace.recorders`` and ``aoi_trace.analysis`` are installed from
``recorders/`` and ``analysis/``, pyproject's package-dir):

- 0, core: the top-level modules of ``aoi_trace/`` (errors, block, model, channels, ...) and the
  core subpackage ``aoi_trace/network/``;
- 1, ``recorders/``;
- 2, ``analysis/``;
- 3, the commands: any other subpackage of ``aoi_trace/`` (``aoi_trace/commands/``) and ``aoi_trace/__main__.py``.

The package root ``aoi_trace/__init__.py`` is core, and the one place that reaches up: its ``API`` table
names objects of every layer as ``"module:attribute"`` strings, imported by ``importlib`` when a user
asks for one (PEP 562), not by an import statement; the last test here checks the table names only
attributes that exist.

Every import of the package is walked with ``ast`` (module level and inside functions, absolute
and relative, ``import a.b`` and ``from a import b``, where ``b`` may be a module). A module may
import its own layer and those below; a package module is never imported inside a function (no
cycle hides behind a lazy import). Lazy imports are left for heavy third-party packages only,
each with a comment saying why.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = {"aoi_trace": "aoi_trace", "aoi_trace.recorders": "recorders", "aoi_trace.analysis": "analysis"}
LAYER_NAMES = ("core", "recorders", "analysis", "commands")
# third-party packages heavy enough to import only where needed (each import says why, in a comment)
HEAVY = {
    "numba", "scipy", "dask", "distributed", "rerun", "matplotlib", "pandas", "pyarrow", "tqdm", "rosbags", "ruamel",
}  # fmt: skip


@dataclass(frozen=True)
class Import:
    path: Path  # relative to the root
    line: int
    module: str  # the importing module
    target: str  # the imported name, resolved to a module of the package where it is one
    in_function: bool
    comment: bool  # a comment on its line, or on the line above it (or above its run of imports)

    def __str__(self) -> str:
        return f"{self.path}:{self.line}  {self.module} -> {self.target}"


def module_of(path: Path, root: Path) -> str:
    """The installed module name of a source file."""
    rel = path.relative_to(root)
    for pkg, folder in sorted(PACKAGES.items(), key=lambda t: -len(t[0])):
        if rel.parts[0] == folder:
            parts = [*pkg.split("."), *rel.with_suffix("").parts[1:]]
            return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
    raise ValueError(path)


def layer(module: str, root: Path) -> int:
    parts = module.split(".")
    if parts[:2] == ["aoi_trace", "recorders"]:
        return 1
    if parts[:2] == ["aoi_trace", "analysis"]:
        return 2
    if parts[:2] == ["aoi_trace", "network"]:
        return 0
    if module == "aoi_trace":
        return 0
    if len(parts) == 2 and (root / "aoi_trace" / f"{parts[1]}.py").is_file():
        return 3 if parts[1] == "__main__" else 0
    return 3


def sources(root: Path) -> list[Path]:
    return sorted(p for folder in PACKAGES.values() if (root / folder).is_dir() for p in (root / folder).rglob("*.py"))


def _commented(lines: list[str], lineno: int) -> bool:
    if "#" in lines[lineno - 1]:
        return True
    i = lineno - 2  # up through the run of imports this one belongs to
    while i >= 0 and lines[i].strip().startswith(("import ", "from ")):
        if "#" in lines[i]:
            return True
        i -= 1
    return i >= 0 and lines[i].strip().startswith("#")


def imports(root: Path = ROOT) -> tuple[Import, ...]:
    """Every import statement of every module under ``root``, one entry per imported name (the repository's
    walked once per process: three tests read them)."""
    return _repository_imports() if root == ROOT else tuple(_walk_imports(root))


@cache
def _repository_imports() -> tuple[Import, ...]:
    return tuple(_walk_imports(ROOT))


def _walk_imports(root: Path) -> Iterator[Import]:
    files = sources(root)
    modules = {module_of(p, root) for p in files}
    for path in files:
        module = module_of(path, root)
        text = path.read_text()
        lines = text.splitlines()
        tree = ast.parse(text, filename=str(path))
        inner = {
            id(node)
            for fn in ast.walk(tree)
            if isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda)
            for node in ast.walk(fn)
            if isinstance(node, ast.Import | ast.ImportFrom)
        }
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:  # relative: from the importing module's package
                    base = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
                    base = base[: len(base) - (node.level - 1)]
                    stem = ".".join(base + ([node.module] if node.module else []))
                else:
                    stem = node.module or ""
                # `from pkg import name`: name may be a module of the package, or a name in pkg
                names = [f"{stem}.{alias.name}" if f"{stem}.{alias.name}" in modules else stem for alias in node.names]
            else:
                continue
            for name in dict.fromkeys(names):
                parts = name.split(".")
                while parts and ".".join(parts) not in modules:
                    parts = parts[:-1]
                target = ".".join(parts) if parts and name.startswith("aoi_trace") else name
                yield Import(
                    path=path.relative_to(root),
                    line=node.lineno,
                    module=module,
                    target=target,
                    in_function=id(node) in inner,
                    comment=_commented(lines, node.lineno),
                )


def upward(root: Path = ROOT) -> list[str]:
    found = []
    for imp in imports(root):
        if imp.target.split(".")[0] != "aoi_trace":
            continue
        have, want = layer(imp.module, root), layer(imp.target, root)
        if want > have:
            found.append(f"{imp}  ({LAYER_NAMES[have]} imports {LAYER_NAMES[want]})")
    return found


def package_imports_in_functions(root: Path = ROOT) -> list[str]:
    return [str(imp) for imp in imports(root) if imp.in_function and imp.target.split(".")[0] == "aoi_trace"]


def test_no_import_points_up_the_layers() -> None:
    assert upward() == []


def test_no_package_module_is_imported_inside_a_function() -> None:
    assert package_imports_in_functions() == []


def test_lazy_imports_are_heavy_third_party_packages_with_a_reason() -> None:
    bad = [
        f"{imp}"
        + ("" if imp.target.split(".")[0] in HEAVY else "  (not a heavy third-party package)")
        + ("" if imp.comment else "  (no comment says why)")
        for imp in imports()
        if imp.in_function and imp.target.split(".")[0] != "aoi_trace"
        if imp.target.split(".")[0] not in HEAVY or not imp.comment
    ]
    assert bad == []


def source_of(module: str, root: Path) -> Path | None:
    """The source file of an installed module name (the inverse of :func:`module_of`), if there is one."""
    for pkg, folder in sorted(PACKAGES.items(), key=lambda t: -len(t[0])):
        if module == pkg or module.startswith(pkg + "."):
            base = root.joinpath(folder, *module.split(".")[len(pkg.split(".")) :])
            return next((p for p in (base / "__init__.py", base.with_suffix(".py")) if p.is_file()), None)
    return None


def defined_names(path: Path) -> set[str]:
    """The names a module defines or imports at its top level."""
    names: set[str] = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.FunctionDef | ast.ClassDef):
            names.add(node.name)
        elif isinstance(node, ast.Assign):
            names |= {t.id for t in node.targets if isinstance(t, ast.Name)}
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names.add(node.target.id)
        elif isinstance(node, ast.ImportFrom | ast.Import):
            names |= {(alias.asname or alias.name).split(".")[0] for alias in node.names}
    return names


def api_entries_missing(root: Path = ROOT) -> list[str]:
    """The entries of the root's ``API`` table whose module or attribute does not exist (read with ``ast``)."""
    tree = ast.parse((root / "aoi_trace" / "__init__.py").read_text())
    (table,) = (
        node.value
        for node in tree.body
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and node.target.id == "API"
    )
    missing = []
    for name, where in ast.literal_eval(table).items():
        module, attribute = where.split(":")
        path = source_of(module, root)
        if path is None or attribute not in defined_names(path):
            missing.append(f"{name}: {where}")
    return missing


def test_the_roots_api_table_names_existing_attributes() -> None:
    assert api_entries_missing() == []


def test_the_walk_sees_every_package_module() -> None:
    mods = {module_of(p, ROOT) for p in sources(ROOT)}
    assert {"aoi_trace.errors", "aoi_trace.recorders.mcaplog.reader", "aoi_trace.analysis.report",
            "aoi_trace.commands.cli"} <= mods  # fmt: skip
    names = ("aoi_trace", "aoi_trace.model", "aoi_trace.recorders.mcaplog.schema", "aoi_trace.analysis.metrics",
             "aoi_trace.commands.sweep", "aoi_trace.__main__")  # fmt: skip
    assert [layer(m, ROOT) for m in names] == [0, 0, 1, 2, 3, 3]


def test_the_network_subpackage_is_core() -> None:
    names = ("aoi_trace.network", "aoi_trace.network.model", "aoi_trace.network.theory", "aoi_trace.network.simulator")
    assert {module_of(p, ROOT) for p in sources(ROOT)} >= set(names)
    assert [layer(m, ROOT) for m in names] == [0, 0, 0, 0]


# --------------------------------------------------------------------------- the checker on a made-up tree
def _tree(tmp: Path, files: dict[str, str]) -> Path:
    for name in ("aoi_trace/__init__.py", "aoi_trace/errors.py", "aoi_trace/commands/__init__.py",
                 "recorders/__init__.py", "analysis/__init__.py"):  # fmt: skip
        (tmp / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp / name).write_text("")
    for name, text in files.items():
        (tmp / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp / name).write_text(text)
    return tmp


@pytest.mark.parametrize(
    ("name", "text", "found"),
    [
        ("aoi_trace/model.py", "from aoi_trace.recorders.mcaplog import schema\n", "core imports recorders"),
        ("aoi_trace/model.py", "import aoi_trace.commands.cli\n", "core imports commands"),
        ("recorders/mcaplog/schema.py", "from ...analysis import report\n", "recorders imports analysis"),
        ("recorders/mcaplog/schema.py", "from ...commands.cli import main\n", "recorders imports commands"),
        ("analysis/report.py", "def f():\n    from aoi_trace.commands import cli\n", "analysis imports commands"),
        ("aoi_trace/model.py", "from . import commands\n", "core imports commands"),
        ("aoi_trace/network/theory.py", "from aoi_trace.recorders.mcaplog import schema\n", "core imports recorders"),
    ],
)
def test_the_checker_finds_an_upward_import(tmp_path: Path, name: str, text: str, found: str) -> None:
    others = {"recorders/mcaplog/schema.py": "", "analysis/report.py": "", "aoi_trace/commands/cli.py": ""}
    root = _tree(tmp_path, {**others, name: text})
    (line,) = upward(root)
    assert line.startswith(f"{name}:") and found in line


def test_the_checker_allows_downward_imports_and_finds_lazy_package_imports(tmp_path: Path) -> None:
    root = _tree(
        tmp_path,
        {
            "recorders/mcaplog/schema.py": "from aoi_trace.errors import *\nfrom ..errors import *\n",
            "analysis/report.py": "from aoi_trace.recorders.mcaplog import schema\nfrom . import draws\n",
            "analysis/draws.py": "def f():\n    from aoi_trace import errors  # lazy\n",
            "aoi_trace/commands/cli.py": "from aoi_trace.analysis import report\nfrom ..recorders import schema\n",
        },
    )
    assert upward(root) == []
    assert package_imports_in_functions(root) == ["analysis/draws.py:2  aoi_trace.analysis.draws -> aoi_trace.errors"]


def test_the_api_check_finds_a_missing_module_or_attribute(tmp_path: Path) -> None:
    table = (
        'API: dict[str, str] = {"a": "aoi_trace.errors:Err", "b": "aoi_trace.analysis.report:gone", '
        '"c": "aoi_trace.analysis.nowhere:x", "d": "aoi_trace.commands:run", "e": "aoi_trace:API"}\n'
    )
    root = _tree(
        tmp_path,
        {
            "aoi_trace/__init__.py": table,
            "aoi_trace/errors.py": "class Err(Exception): ...\n",
            "analysis/report.py": "def here(): ...\n",
            "aoi_trace/commands/__init__.py": "from .cli import run\n",
        },
    )
    assert api_entries_missing(root) == ["b: aoi_trace.analysis.report:gone", "c: aoi_trace.analysis.nowhere:x"]
