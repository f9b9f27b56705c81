"""User fixture types without packaging (a scene's ``imports``, ``--plugin``), the fixture
check (``check_fixture``, ``vfkit check-fixture``) and a scene's errors one line each."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

from vfkit.cli import main
from vfkit.fixtures import (
    ProjectionFixture,
    Terms,
    TermsMany,
    check_fixture,
    fixture_types,
    unregister_fixture,
)
from vfkit.scene import SceneError, load_scene, loads_scene, packaged_scene

FUNNEL = """
import numpy as np
from vfkit.fixtures import ProjectionFixture, Terms, register_fixture

@register_fixture("{name}")
class Funnel(ProjectionFixture):
    VERSION = {version}

    def __init__(self, target, axis=(0.0, 0.0, 1.0), **options):
        super().__init__(**options)
        self.target = np.asarray(target, float)
        self.axis = np.asarray(axis, float)

    def terms(self, p, v):
        a = np.outer(self.axis, self.axis)
        return Terms(a, np.eye(3) - a, 0.1)
"""


@pytest.fixture
def plugin_dir(tmp_path, monkeypatch):
    """A folder with a plug-in file registering ``tfunnel`` and a scene that imports it;
    the type is forgotten afterwards."""
    monkeypatch.delenv("VFKIT_PLUGINS", raising=False)
    (tmp_path / "myfix.py").write_text(FUNNEL.format(name="tfunnel", version=1))
    (tmp_path / "s.toml").write_text(
        'imports = ["myfix.py"]\n[fixtures.f]\ntype = "tfunnel"\ntarget = [0.5, 0.0, 0.3]\n'
    )
    yield tmp_path
    unregister_fixture("tfunnel")


def test_a_scene_imports_its_own_fixture_file_once_per_content(plugin_dir):
    a = load_scene(plugin_dir / "s.toml")
    b = load_scene(plugin_dir / "s.toml")
    assert type(a.fixtures["f"]) is type(b.fixtures["f"])  # imported once, reused
    assert type(a.fixtures["f"]).VERSION == 1 and "tfunnel" in fixture_types()
    (plugin_dir / "myfix.py").write_text(FUNNEL.format(name="tfunnel", version=2))
    c = load_scene(plugin_dir / "s.toml")  # edited: imported anew, its type replaced
    assert type(c.fixtures["f"]).VERSION == 2 and fixture_types()["tfunnel"].VERSION == 2
    unregister_fixture("tfunnel")  # forgotten: the scene naming the file registers it again
    assert type(load_scene(plugin_dir / "s.toml").fixtures["f"]).VERSION == 2


def test_a_page_load_runs_only_imports_already_imported(plugin_dir):
    with pytest.raises(SceneError, match="imports: .*may not run new code.*--plugin"):
        load_scene(plugin_dir / "s.toml", run_imports=False)
    assert "tfunnel" not in fixture_types()
    load_scene(plugin_dir / "s.toml")
    s = load_scene(plugin_dir / "s.toml", run_imports=False)  # the same content: allowed
    assert "f" in s.fixtures


def test_imports_name_modules_too_and_say_what_failed(plugin_dir, monkeypatch):
    (plugin_dir / "labfix_t.py").write_text(FUNNEL.format(name="tfunnel", version=3))
    monkeypatch.syspath_prepend(str(plugin_dir))
    s = loads_scene('imports = ["labfix_t"]\n[fixtures.f]\ntype = "tfunnel"\ntarget = [0, 0, 0]\n')
    assert type(s.fixtures["f"]).VERSION == 3
    sys.modules.pop("labfix_t", None)
    cases = {
        'imports = ["nothere.py"]': r"imports: plug-in file .*nothere\.py: No such file",
        'imports = ["no_such_module_xyz"]': r"plug-in module 'no_such_module_xyz' not found",
        'imports = ["a b"]': r"neither a \.py file nor a module name",
        "imports = 3": r"imports must be a list",
        'imports = ["boom.py"]': r"plug-in .*boom\.py failed: ZeroDivisionError",
    }
    (plugin_dir / "boom.py").write_text("1 / 0\n")
    for text, message in cases.items():
        with pytest.raises(SceneError, match=message):
            loads_scene(text + "\n", base=plugin_dir)


def test_the_cli_takes_plugins_and_says_how_to_make_a_type_known(plugin_dir, capsys):
    scene = plugin_dir / "noimports.toml"
    scene.write_text('[fixtures.f]\ntype = "tfunnel"\ntarget = [0.5, 0.0, 0.3]\n')
    assert main(["scene", str(scene)]) == 2
    err = capsys.readouterr().err
    assert "unknown fixture type 'tfunnel'" in err and "register_fixture" in err
    assert "imports" in err and "--plugin" in err and "entry point" in err
    assert len(err.strip().splitlines()) == 2  # the heading and one line
    assert main(["scene", str(scene), "--plugin", str(plugin_dir / "myfix.py")]) == 0
    assert "f: Funnel" in capsys.readouterr().out


class Disagrees(ProjectionFixture):
    """terms_many forgets the one-sided soft gain of terms."""

    def __init__(self, **options):
        super().__init__(**options)
        self.origin = np.array([0.5, 0.0, 0.3])

    def terms(self, p, v):
        n = np.array([0.0, 0.0, 1.0])
        k = 0.1 if p[2] > 0.3 else 0.0
        return Terms(np.eye(3) - np.outer(n, n), np.outer(n, n), k, distance=p[2] - 0.3)

    def terms_many(self, P, V):
        n = np.array([0.0, 0.0, 1.0])
        return TermsMany(np.eye(3) - np.outer(n, n), np.outer(n, n), 0.1, distance=P[:, 2] - 0.3)


class NaNBelow(Disagrees):
    """A NaN projector below the plane."""

    def terms(self, p, v):
        t = super().terms(p, v)
        if p[2] < 0.3:
            t.allowed = np.full((3, 3), np.nan)
        return t

    terms_many = ProjectionFixture.terms_many


def test_check_fixture_finds_a_disagreeing_terms_many_and_invalid_terms():
    r = check_fixture(Disagrees(), n=300)
    assert not r.ok and r.failures == 0 and r.max_diff > 1e-3
    assert any("terms_many disagrees" in w for w in r.warnings)
    assert r.law_applied == 300 and r.us_filter > 0 and r.us_filter_into > 0
    bad = check_fixture(NaNBelow(), n=300)
    assert not bad.ok and 0 < bad.failures < 300
    f = bad.first_failure
    assert f["p"][2] < 0.3 and "NaNBelow.terms: allowed has a non-finite entry" in f["problem"]
    assert "FAILED" in str(bad) and "first failure" in str(bad)


def test_check_fixture_passes_the_builtin_laws_about_their_geometry():
    scene = packaged_scene()
    for name in ("plane", "curve", "within"):
        r = check_fixture(scene.fixtures[name], n=200, seed=1)
        assert r.ok and r.max_diff <= 1e-9 and r.failures == 0, (name, str(r))
        assert r.law_applied > 0 and r.passed_through > 0  # samples both sides of the law
        assert np.linalg.norm(np.array(r.around) - scene.planes["table"].origin) < 0.01
    with pytest.raises(ValueError, match="n must be an integer"):
        check_fixture(scene.fixtures["plane"], n=0)
    with pytest.raises(ValueError, match="takes a Fixture"):
        check_fixture("plane")


def test_vfkit_check_fixture_prints_the_report_and_fails_on_a_bad_fixture(plugin_dir, capsys):
    (plugin_dir / "bad.py").write_text(
        FUNNEL.format(name="tnanbelow", version=1).replace(
            "return Terms(a,", "return Terms(a * np.nan if p[2] < 0.3 else a,"
        )
    )
    (plugin_dir / "b.toml").write_text(
        'imports = ["bad.py"]\n[fixtures.b]\ntype = "tnanbelow"\ntarget = [0.5, 0, 0.3]\n'
    )
    try:
        assert main(["check-fixture", "--scene", str(plugin_dir / "s.toml"), "f", "--n", "50"]) == 0
        out = capsys.readouterr().out
        assert out.startswith("Funnel: ok (50 samples") and "filter_into" in out
        rc = main(["check-fixture", "--scene", str(plugin_dir / "b.toml"), "b", "--json"])
        report = json.loads(capsys.readouterr().out)
        assert rc == 1 and report["ok"] is False and report["failures"] > 0
        assert main(["check-fixture", "--scene", str(plugin_dir / "s.toml"), "nope"]) == 2
        assert "no fixture 'nope' (it has: f)" in capsys.readouterr().err
    finally:
        unregister_fixture("tnanbelow")


def test_scene_errors_are_one_line_each_with_the_value_and_what_is_accepted(plugin_dir):
    load_scene(plugin_dir / "s.toml")  # registers tfunnel
    text = (
        '[fixtures.f]\ntype = "tfunnel"\ntarget = [450.0, 0.0, 100.0]\naxis = "up"\n'
        '[fixtures.g]\ntype = "plane"\nplane = "t"\nkp_plan = 0.01\nka = "x"\n'
    )
    with pytest.raises(SceneError) as e:
        loads_scene(text)
    lines = str(e.value).splitlines()[1:]
    assert len(lines) == 4, lines  # one per key, no validator internals
    assert not any("function-after" in x or "list[" in x for x in lines)
    by_key = {x.split(":")[0].strip(): x for x in lines}
    assert "this looks like millimetres" in by_key["fixtures.f.target"]
    assert "450 mm = 0.45 m" in by_key["fixtures.f.target"]
    assert "got 'up'" in by_key["fixtures.f.axis"]
    assert "did you mean 'kp_plane'?" in by_key["fixtures.g.kp_plan"]
    assert "accepted: " in by_key["fixtures.g.kp_plan"]
    assert "expected a number (got 'x')" in by_key["fixtures.g.ka"]


def test_plugin_reaches_a_commands_worker_processes(plugin_dir, monkeypatch):
    """--plugin is carried by VFKIT_PLUGINS to the processes a command starts (study and
    sweep workers): a fresh interpreter with it knows the type."""
    import os
    import subprocess

    from vfkit.cli._common import use_plugins

    (plugin_dir / "noimports.toml").write_text(
        '[fixtures.f]\ntype = "tfunnel"\ntarget = [0, 0, 0]\n'
    )
    monkeypatch.chdir(plugin_dir)
    use_plugins(["myfix.py"])  # relative, as typed
    entry = os.environ["VFKIT_PLUGINS"]
    assert entry == str(plugin_dir / "myfix.py")  # made absolute for the workers
    code = "from vfkit.scene import load_scene; print(load_scene('noimports.toml').fixtures)"
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=os.environ
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert "Funnel" in r.stdout
