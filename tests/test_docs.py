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
