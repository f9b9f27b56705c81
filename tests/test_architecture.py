"""The layers of docs/architecture.md, checked on the sources: every ``vfkit`` import (at
module level or inside a function) points down or sideways as the document lists, and the
packages import one another without a cycle."""

import ast
import sys
from pathlib import Path

import vfkit

ROOT = Path(vfkit.__file__).parent

#: docs/architecture.md's layers, lowest first.
LAYERS = [
    {"_config", "_checks", "_jit", "_scene_errors"},  # helpers
    {"geometry", "fixtures", "robot"},  # core
    {"control", "sim", "scene", "plugins", "teleop", "specify", "vision"},  # adapters
    {"station"},
    {"study", "experiments"},
    {"cli", "bench", "demo", "__main__", "__init__"},
]
#: The imports within a layer that the document allows (package -> what it may import).
SIDEWAYS = {
    "fixtures": {"geometry"},
    "scene": {"control", "sim", "plugins"},
    "teleop": {"sim"},
    "specify": {"scene"},
    "vision": {"sim"},
    "study": set(),
    "experiments": {"study"},
    "cli": {"bench", "demo"},
    "__main__": {"cli"},
}
RANK = {pkg: i for i, layer in enumerate(LAYERS) for pkg in layer}


def _package(path: Path) -> str:
    return path.relative_to(ROOT).parts[0].removesuffix(".py")


def _imports(path: Path) -> set[str]:
    """The vfkit packages (first name after ``vfkit.``) that ``path`` imports."""
    rel = path.relative_to(ROOT).parts
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against the file's package
                base = rel[: len(rel) - node.level]
                names = [".".join(("vfkit", *base, *([node.module] if node.module else [])))]
            elif node.module:
                names = [node.module]
        for name in names:
            parts = name.split(".")
            if parts[0] == "vfkit" and len(parts) > 1:
                out.add(parts[1])
    return out


def edges() -> dict[str, dict[str, list[str]]]:
    """package -> imported package -> the files that import it."""
    got: dict[str, dict[str, list[str]]] = {}
    for path in sorted(ROOT.rglob("*.py")):
        a = _package(path)
        for b in _imports(path) - {a}:
            got.setdefault(a, {}).setdefault(b, []).append(str(path.relative_to(ROOT)))
    return got


def test_every_package_is_in_a_layer():
    pkgs = {_package(p) for p in ROOT.rglob("*.py")}
    assert pkgs <= set(RANK), sorted(pkgs - set(RANK))


def test_nothing_imports_upwards_or_sideways_unlisted():
    bad = []
    for a, targets in edges().items():
        for b, files in targets.items():
            if RANK[b] > RANK[a]:
                bad.append(f"{a} imports {b} (a higher layer): {files}")
            elif RANK[b] == RANK[a] and b not in SIDEWAYS.get(a, set()):
                bad.append(f"{a} imports {b} (same layer, not listed): {files}")
    assert not bad, "\n".join(bad)


def test_no_package_cycle():
    g = {a: set(t) for a, t in edges().items()}
    seen: dict[str, int] = {}  # 1: on the path, 2: done

    def visit(a: str, path: list[str]) -> None:
        seen[a] = 1
        for b in sorted(g.get(a, ())):
            if seen.get(b) == 1:
                raise AssertionError(" -> ".join([*path, a, b]))
            if b not in seen:
                visit(b, [*path, a])
        seen[a] = 2

    for a in sorted(g):
        if a not in seen:
            visit(a, [])


def test_the_check_sees_an_upward_import(tmp_path, monkeypatch):
    """The parser finds a function-level upward import and a relative one."""
    pkg = tmp_path / "vfkit"
    (pkg / "geometry").mkdir(parents=True)
    (pkg / "geometry" / "x.py").write_text(
        "def f():\n    from vfkit.station import loop\n\nfrom ..study import y\n"
    )
    monkeypatch.setattr(sys.modules[__name__], "ROOT", pkg)
    assert edges() == {"geometry": {"station": ["geometry/x.py"], "study": ["geometry/x.py"]}}


#: The longest function docs/architecture.md allows (lines, signature and docstring included).
FUNCTION_MAX = 120
#: A longer file needs its row in docs/architecture.md's "Files over 600 lines".
FILE_MAX = 600
DOC = ROOT.parents[1] / "docs" / "architecture.md"


def _long_functions(root: Path) -> list[str]:
    out = []
    for path in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                n = node.end_lineno - node.lineno + 1
                if n > FUNCTION_MAX:
                    out.append(f"{path.relative_to(root)}:{node.lineno} {node.name} ({n} lines)")
    return out


def test_no_function_is_longer_than_the_document_allows():
    assert not _long_functions(ROOT), _long_functions(ROOT)


def test_every_long_file_has_its_reason_in_the_document():
    section = DOC.read_text(encoding="utf-8").split("## Files over 600 lines", 1)[1]
    listed = {row.split("`")[1] for row in section.splitlines() if row.startswith("| `")}
    long = {
        str(p.relative_to(ROOT))
        for p in ROOT.rglob("*.py")
        if len(p.read_text(encoding="utf-8").splitlines()) > FILE_MAX
    }
    assert long <= listed, sorted(long - listed)


def test_the_length_check_sees_a_long_function(tmp_path):
    body = "\n".join(f"    x{i} = {i}" for i in range(FUNCTION_MAX))
    (tmp_path / "m.py").write_text(f"def f():\n{body}\n\ndef g():\n    return 1\n")
    assert _long_functions(tmp_path) == [f"m.py:1 f ({FUNCTION_MAX + 1} lines)"]
