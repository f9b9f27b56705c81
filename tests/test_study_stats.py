"""The study's statistics: the seed's Tables IV.2-IV.4 recomputed, and which test it ran."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy import stats

from vfkit.study.stats import (
    TASKS,
    paired_test,
    recompute_seed_tables,
    seed_table_data,
    seed_test,
    truncate,
)


def test_every_printed_p_value_is_reproduced_by_welchs_right_tailed_test():
    rows = recompute_seed_tables()
    assert len(rows) == 18  # 3 tasks x 6 users
    assert {(r["task"], r["user"]) for r in rows} == {
        (t, u) for t in ("plane", "curve", "within") for u in range(1, 7)
    }
    for r in rows:
        assert truncate(r["p_seed_test"], 6) == r["p_seed_printed"], r


def test_the_seed_did_not_run_a_paired_or_an_equal_variance_test():
    data = seed_table_data()
    paired = student = 0
    for d in data.values():
        printed = float(d["p_printed"])
        x, y = d["without"], d["with"]
        paired += truncate(stats.ttest_rel(x, y, alternative="greater").pvalue) == printed
        student += truncate(stats.ttest_ind(x, y, alternative="greater").pvalue) == printed
    assert paired == 0 and student == 0  # neither reproduces a single printed value


def test_the_table_data_is_the_seeds_as_printed():
    d = seed_table_data()
    assert len(d) == 18 and all(len(v["without"]) == 5 == len(v["with"]) for v in d.values())
    assert d["plane", 1]["without"][0] == 2.286286 and d["within", 6]["with"][4] == 1.045577
    assert d["curve", 3]["without"][3] == 47.75791 and d["curve", 4]["p_printed"] == "0.011057"


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.floats(0.1, 50.0), min_size=3, max_size=12),
    st.lists(st.floats(0.1, 50.0), min_size=3, max_size=12),
)
def test_welchs_test_matches_its_formula(x, y):
    a, b = np.array(x), np.array(y)
    assume(a.std() > 1e-3 and b.std() > 1e-3)  # spread enough for a stable statistic
    va, vb = a.var(ddof=1) / a.size, b.var(ddof=1) / b.size
    t = (a.mean() - b.mean()) / math.sqrt(va + vb)
    df = (va + vb) ** 2 / (va**2 / (a.size - 1) + vb**2 / (b.size - 1))
    r = seed_test(a, b)
    assert r.t == pytest.approx(t, rel=1e-9, abs=1e-9)
    assert r.df == pytest.approx(df, rel=1e-9)
    assert r.p == pytest.approx(stats.t.sf(t, df), rel=1e-6, abs=1e-12)
    assert r.ci_low <= r.mean_difference <= r.ci_high


def test_the_paired_test_uses_the_differences():
    x = np.array([3.0, 4.0, 5.0, 6.0, 7.0])
    y = x - np.array([1.0, 1.2, 0.8, 1.1, 0.9])
    r = paired_test(x, y)
    d = x - y
    assert r.t == pytest.approx(d.mean() / (d.std(ddof=1) / math.sqrt(5)))
    assert r.df == 4 and r.effect == pytest.approx(d.mean() / d.std(ddof=1))
    assert r.effect_name == "cohen_d_z" and r.ci_low < 1.0 < r.ci_high


def test_truncation_and_bad_inputs():
    assert truncate(0.01404499, 6) == 0.014044
    assert truncate(0.014044, 6) == 0.014044  # an exact value stays (no float slip)
    assert truncate(0.0000519, 6) == 0.000051
    with pytest.raises(ValueError, match="at least 2 values"):
        seed_test([1.0], [1.0, 2.0])
    with pytest.raises(ValueError, match="finite"):
        seed_test([1.0, math.nan], [1.0, 2.0])
    with pytest.raises(ValueError, match="equal sizes"):
        paired_test([1.0, 2.0, 3.0], [1.0, 2.0])


def test_vfkit_tables_json():
    r = subprocess.run(
        [sys.executable, "-m", "vfkit", "tables", "--json"], capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr
    rows = json.loads(r.stdout)
    assert len(rows) == 18
    for row in rows:
        assert set(row) == {"task", "user", "p_seed_printed", "p_seed_test", "p_paired"}
        assert truncate(row["p_seed_test"]) == row["p_seed_printed"]
    text = subprocess.run(
        [sys.executable, "-m", "vfkit", "tables"], capture_output=True, text=True
    ).stdout
    assert "Welch" in text and "18 of 18 printed p-values reproduced" in text


def _trials(effect: float, users: int = 6, k: int = 5, seed: int = 0) -> list[dict]:
    """Synthetic trials: per user a level, the fixture lowering it by ``effect`` mm on
    average (each user by a different amount), noise per trial."""
    rng = np.random.default_rng(seed)
    out = []
    for task in TASKS:
        for u in range(1, users + 1):
            level, gain = rng.uniform(2.0, 6.0), effect * rng.uniform(0.6, 1.4)
            for _ in range(k):
                out.append(
                    dict(task=task, user=u, condition="no_vf", table_mm=level + rng.normal(0, 0.5))
                )
                out.append(
                    dict(
                        task=task,
                        user=u,
                        condition="vf",
                        table_mm=level - gain + rng.normal(0, 0.5),
                    )
                )
    return out


def test_the_group_tests_find_an_effect_across_users_and_its_size():
    from vfkit.study.stats import group_tests

    for g in group_tests(_trials(2.0)):
        lo, hi = g["effect_mm_ci"]
        assert lo < g["effect_mm"] < hi and lo < 2.0 < hi  # the CI holds the true reduction
        assert g["p_paired_users"] < 0.01 and g["p_mixed"] < 0.01
        assert g["mixed_effect_mm"] == pytest.approx(g["effect_mm"], rel=0.05)
    for g in group_tests(_trials(0.0, seed=1)):  # no effect: nothing to find
        assert g["p_paired_users"] > 0.01 and g["p_mixed"] > 0.01


def test_one_user_has_no_test_across_users():
    from vfkit.study.stats import group_tests

    for g in group_tests(_trials(2.0, users=1)):
        assert math.isnan(g["p_paired_users"]) and math.isnan(g["p_mixed"])
        assert g["effect_mm"] > 0


def test_holms_correction_steps_down():
    from vfkit.study.stats import holm

    # sorted p (0.01, 0.03, 0.04, 0.5) × (4, 3, 2, 1), made monotone: 0.04, 0.09, 0.09, 0.5
    np.testing.assert_allclose(holm([0.01, 0.04, 0.03, 0.5]), [0.04, 0.09, 0.09, 0.5])
    # a test that could not be done (NaN) stays NaN and is not counted among the tests
    np.testing.assert_allclose(holm([0.01, math.nan, 0.04]), [0.02, math.nan, 0.04])
    with pytest.raises(ValueError, match=r"in \[0, 1\]"):
        holm([0.1, 1.5])


def test_across_its_six_users_the_seeds_curve_effect_is_not_significant():
    from vfkit.study.stats import seed_group_tests

    g = {x["task"]: x for x in seed_group_tests()}
    assert g["plane"]["p_paired_users"] < 0.001 and g["within"]["p_paired_users"] < 0.001
    lo, hi = g["curve"]["effect_mm_ci"]  # one user (3) carries most of the curve's effect
    assert lo < 0.0 < hi and 0.01 < g["curve"]["p_paired_users"] < 0.05
    assert g["curve"]["effect_mm"] == pytest.approx(10.03, abs=0.01)


def test_the_power_analysis_asks_for_more_users_when_they_differ_more():
    from statsmodels.stats.power import TTestPower

    from vfkit.study.stats import power_analysis

    tight = {r["task"]: r for r in power_analysis(_trials(2.0))}
    for r in tight.values():  # the n found is the smallest with 80 % power
        n, d = r["users_needed"], r["effect_d_users"]
        assert TTestPower().power(d, n, 0.05, alternative="larger") >= 0.8
        if n > 2:
            assert TTestPower().power(d, n - 1, 0.05, alternative="larger") < 0.8
        assert r["trials_needed"] >= 2
    small = {r["task"]: r for r in power_analysis(_trials(0.3))}
    for task in TASKS:  # a smaller effect among as varied users needs more of them
        assert small[task]["users_needed"] > tight[task]["users_needed"]
    for r in power_analysis(_trials(2.0, users=1)):
        assert math.isnan(r["users_needed"]) and r["trials_needed"] >= 2


def test_the_seeds_curve_task_had_fewer_users_than_its_power_needs():
    from vfkit.study.stats import power_analysis, seed_trials

    r = {x["task"]: x for x in power_analysis(seed_trials())}
    assert r["curve"]["users_needed"] > 6 >= r["plane"]["users_needed"]
