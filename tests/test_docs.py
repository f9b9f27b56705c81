"""The user guide and API reference build with no warnings (mkdocs --strict), as in CI."""

import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_docs_build_strict_and_cover_the_api(tmp_path):
    mkdocs = Path(sys.executable).with_name("mkdocs")
    exe = str(mkdocs) if mkdocs.exists() else shutil.which("mkdocs")
    assert exe, "mkdocs is not installed (the docs extra)"
    r = subprocess.run(
        [exe, "build", "--strict", "--site-dir", str(tmp_path / "site")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert "WARNING" not in r.stderr, r.stderr[-3000:]
    site = tmp_path / "site"
    fixtures = (site / "api" / "fixtures" / "index.html").read_text()
    for name in ("ProjectionFixture", "TermsMany", "register_fixture", "WithinCurveFixture"):
        assert name in fixtures, name
    assert ":class:" not in fixtures and ":meth:" not in fixtures  # roles rendered as code
    assert "puma_ik" in (site / "api" / "robot" / "index.html").read_text()
    guide = (site / "guide" / "fixtures" / "index.html").read_text()
    for cls in ("Wall", "Sphere", "FastSphere"):  # the worked examples, included from the file
        assert f'<span class="nc">{cls}</span>' in guide, cls


def test_every_test_the_docs_name_exists():
    # docs/*.md name the regression test of each bound as `file.py::test_name` (a bare
    # `::test_name` continues the file before it): each must be a test of that file
    import re

    missing, last = [], ""
    for md in sorted((ROOT / "docs").rglob("*.md")):
        for cell in re.findall(r"`([^`\s]*::test_[A-Za-z0-9_]+)", md.read_text()):
            file, name = cell.split("::")[:2]
            file = last = file or last
            src = ROOT / "tests" / Path(file).name
            found = src.exists() and re.search(rf"^(def {name}\(|{name} = )", src.read_text(), re.M)
            if not found:
                missing.append(f"{md.name}: {file}::{name}")
    assert not missing, missing


def _blocks(md: Path) -> list[tuple[str, str]]:
    """The fenced blocks of ``md``: (info, text), snippets (``--8<-- "file[:section]"``)
    expanded from the repository's files as mkdocs expands them."""
    import re

    out = []
    for info, body in re.findall(r"^```(\w*)\n(.*?)^```", md.read_text(), re.S | re.M):
        lines = []
        for line in body.splitlines():
            m = re.fullmatch(r'--8<-- "([^":]+)(?::(\w+))?"', line.strip())
            if m is None:
                lines.append(line)
                continue
            text = (ROOT / m.group(1)).read_text()
            if m.group(2):
                start, end = f"# --8<-- [start:{m.group(2)}]", f"# --8<-- [end:{m.group(2)}]"
                text = text.split(start, 1)[1].split(end, 1)[0]
            lines.extend(text.splitlines())
        out.append((info, "\n".join(lines) + "\n"))
    return out


def test_the_your_fixture_tutorial_runs_as_written(tmp_path, monkeypatch, capsys):
    """docs/guide/your-fixture.md, every block in order in a fresh folder: files written,
    Python run, each ``$ vfkit ...`` line through the command line (status 0)."""
    import shlex

    from vfkit.cli import main
    from vfkit.fixtures import unregister_fixture

    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delenv("VFKIT_PLUGINS", raising=False)
    for name in ("funnel", "fast_funnel"):
        unregister_fixture(name)
    namespace: dict = {"__name__": "tutorial"}
    ran = {"python": 0, "console": 0, "file": 0}
    try:
        for info, text in _blocks(ROOT / "docs" / "guide" / "your-fixture.md"):
            first = text.splitlines()[0] if text.strip() else ""
            if first.startswith("# file: "):
                (tmp_path / first.removeprefix("# file: ").strip()).write_text(text)
                ran["file"] += 1
            elif info == "python":
                exec(compile(text, "your-fixture.md", "exec"), namespace)
                ran["python"] += 1
            elif info == "console":
                for line in text.splitlines():
                    if line.startswith("$ vfkit "):
                        assert main(shlex.split(line)[2:]) == 0, (line, capsys.readouterr())
                        ran["console"] += 1
    finally:
        for name in ("funnel", "fast_funnel"):
            unregister_fixture(name)
        sys.modules.pop("myfunnel", None)
    assert ran == {"python": 5, "console": 4, "file": 2}, ran
    assert (tmp_path / "funnel.parquet").is_file()


def test_the_constraint_types_worked_example_runs_as_written(capsys):
    """docs/constraints.md's worked example: a new forbidden region in a few lines, and a
    master pushing the tool towards it stopping at its margin on the true tip."""
    namespace: dict = {"__name__": "constraints_example"}
    blocks = [t for info, t in _blocks(ROOT / "docs" / "constraints.md") if info == "python"]
    assert len(blocks) == 2
    for text in blocks:
        exec(compile(text, "constraints.md", "exec"), namespace)
    d = namespace["vessel"].distance(namespace["plant"].tip())[0]
    assert 0.3e-3 < d < 1.5e-3
    assert "the tool stopped" in capsys.readouterr().out
