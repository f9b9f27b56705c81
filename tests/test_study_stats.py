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
