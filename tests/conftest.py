import os

os.environ.setdefault("MUJOCO_GL", "egl")  # the simulated camera renders offscreen

import numpy as np
import pytest
from hypothesis import settings

settings.register_profile("vfkit", deadline=None, max_examples=60)
settings.load_profile("vfkit")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture(autouse=True)
def no_simulator_warnings(monkeypatch):
    """Any MuJoCo warning (bad controls, unstable simulation, ...) fails the test."""
    from vfkit.sim import plant as plant_mod

    made = []
    init = plant_mod.PumaPlant.__init__

    def tracking_init(self, *a, **kw):
        init(self, *a, **kw)
        made.append(self)

    monkeypatch.setattr(plant_mod.PumaPlant, "__init__", tracking_init)
    yield
    for p in made:
        w = p.warnings()
        assert not w, f"MuJoCo warned during the test: {w}"
