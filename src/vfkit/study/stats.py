"""The study's statistics (scipy.stats): the test the seed ran, the proper paired test, effect
sizes and confidence intervals, and the seed's Tables IV.2–IV.4 recomputed.

**Which test the seed ran.** Chapter IV calls its test "the paired t-test ... used without
assuming equal variances ... right-tailed". A paired t-test has no variance assumption to
drop: it tests the mean of the per-trial differences. What "without assuming equal variances"
describes is Welch's two-sample t-test, and it is the test that reproduces every printed
p-value: Welch's unequal-variance two-sample t-test, right-tailed (H1: mean without VF > mean
with VF), as MATLAB's ``ttest2(x, y, 'Vartype', 'unequal', 'Tail', 'right')`` computes it. The
seed's trials are paired only by their order (trial k without VF and trial k with VF of the
same user). That is a weak pairing, but the paired test is the one the seed's design names.
Both are reported: :func:`seed_test` (Welch, right-tailed) and :func:`paired_test` (paired t,
right-tailed on the differences).

The seed prints p-values truncated to six decimals, not rounded: :func:`truncate`.
"""

from __future__ import annotations

import csv
import math
from dataclasses import asdict, dataclass
from importlib import resources
from typing import Any

import numpy as np
from scipy import stats

TASKS = ("plane", "curve", "within")


@dataclass(frozen=True)
class TestResult:
    """One right-tailed test of H1: mean(x) > mean(y). Differences in the data's unit (mm)."""

    test: str  # "welch" or "paired"
    p: float  # right-tailed p-value
    t: float  # t statistic
    df: float  # degrees of freedom (Welch–Satterthwaite for "welch")
    mean_difference: float  # mean(x) − mean(y)
    ci_low: float  # two-sided confidence interval of the mean difference
    ci_high: float
    confidence: float
    effect: float  # Cohen's d_av (welch) or d_z (paired)
    effect_name: str
    n: int  # pairs (paired) or per-group size (welch, equal groups)

    def as_dict(self) -> dict:
        return asdict(self)


def _vectors(x: object, y: object, paired: bool) -> tuple[np.ndarray, np.ndarray]:
    a = np.asarray(x, dtype=float).ravel()
    b = np.asarray(y, dtype=float).ravel()
    if a.size < 2 or b.size < 2:
        raise ValueError(f"each group needs at least 2 values, got {a.size} and {b.size}")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise ValueError("the values must be finite")
    if paired and a.size != b.size:
        raise ValueError(f"a paired test needs equal sizes, got {a.size} and {b.size}")
    return a, b


def seed_test(x: object, y: object, confidence: float = 0.95) -> TestResult:
    """The seed's test: Welch's unequal-variance two-sample t-test, right-tailed.

    x: the trials without VF (n,), y: with VF (m,), any unit (the seed's are mm)."""
    a, b = _vectors(x, y, paired=False)
    r = stats.ttest_ind(a, b, equal_var=False, alternative="greater")
    ci = stats.ttest_ind(a, b, equal_var=False).confidence_interval(confidence)
    s_av = (a.std(ddof=1) + b.std(ddof=1)) / 2.0  # Cohen's d_av: the mean of the two SDs
    diff = float(a.mean() - b.mean())
    return _result("welch", r, ci, confidence, diff, s_av, "cohen_d_av", int(min(a.size, b.size)))


def paired_test(x: object, y: object, confidence: float = 0.95) -> TestResult:
    """The paired t-test on trial k without VF against trial k with VF, right-tailed."""
    a, b = _vectors(x, y, paired=True)
    r = stats.ttest_rel(a, b, alternative="greater")
    ci = stats.ttest_rel(a, b).confidence_interval(confidence)
    d = a - b
    sd = float(d.std(ddof=1))
    diff = float(d.mean())
    return _result("paired", r, ci, confidence, diff, sd, "cohen_d_z", int(a.size))


def _result(
    test: str,
    r: Any,
    ci: Any,
    confidence: float,
    diff: float,
    spread: float,
    effect_name: str,
    n: int,
) -> TestResult:
    """A :class:`TestResult` from scipy's test ``r`` and interval ``ci``: the effect size is
    the mean difference over ``spread`` (inf for a zero spread)."""
    return TestResult(
        test,
        float(r.pvalue),
        float(r.statistic),
        float(r.df),
        diff,
        float(ci.low),
        float(ci.high),
        confidence,
        diff / spread if spread > 0 else math.inf,
        effect_name,
        n,
    )


def holm(p: object) -> np.ndarray:
    """Holm's step-down correction of the p-values p (n,) (statsmodels' ``multipletests``,
    method "holm"): controls the family-wise error rate at the level each corrected p is
    compared with. A NaN p (a test that could not be done: no spread) stays NaN and is not
    counted among the tests."""
    from statsmodels.stats.multitest import multipletests

    a = np.asarray(p, dtype=float).ravel()
    if np.isinf(a).any() or ((a < 0) | (a > 1)).any():
        raise ValueError("the p-values must be in [0, 1] (or NaN for a test not done)")
    out = np.full(a.shape, np.nan)
    ok = np.isfinite(a)
    if ok.any():
        out[ok] = multipletests(a[ok], method="holm")[1]
    return out


def mixed_model_p(y: object, vf: object, user: object) -> tuple[float, float, bool]:
    """A linear mixed model of a trial's deviation y (n,) mm on the condition vf (n,) (1 with
    the fixture, 0 without) with a random intercept and a random fixture effect per ``user``
    (n,) (statsmodels' ``MixedLM``, REML; users differ in their level and in how much the
    fixture helps them): (the fixture's fixed effect in mm, its right-tailed p for H1: the
    fixture lowers y, from the Wald z, whether the fit converged). NaN where the model
    cannot be fitted (one user, or a singular fit)."""
    import warnings

    from statsmodels.regression.mixed_linear_model import MixedLM

    y = np.asarray(y, dtype=float)
    X = np.column_stack([np.ones(len(y)), np.asarray(vf, dtype=float)])
    g = np.asarray(user)
    if len(np.unique(g)) < 2 or len(y) < 4:
        return math.nan, math.nan, False
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # convergence notes: the result is checked below
            r = MixedLM(y, X, groups=g, exog_re=X).fit(reml=True)
        coef, z = float(r.params[1]), float(r.tvalues[1])
    except (ValueError, np.linalg.LinAlgError):
        return math.nan, math.nan, False
    if not (math.isfinite(coef) and math.isfinite(z)):
        return math.nan, math.nan, False
    # right-tailed on "with < without": z < 0
    return coef, float(stats.norm.cdf(z)), bool(r.converged)


def _by_user(rows: list[dict]) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """One task's trials by user: (user, table metrics without the fixture, with it)."""
    out = []
    for u in sorted({t["user"] for t in rows}):
        mine = [t for t in rows if t["user"] == u]
        x = np.array([t["table_mm"] for t in mine if t["condition"] == "no_vf"], dtype=float)
        y = np.array([t["table_mm"] for t in mine if t["condition"] == "vf"], dtype=float)
        out.append((u, x, y))
    return out


def group_tests(trials: list[dict], confidence: float = 0.95) -> list[dict]:
    """The fixture's effect across users, per task, from the trials' table metrics
    (``task``, ``user``, ``condition`` "no_vf"/"vf", ``table_mm``): the paired t-test on the
    users' means (right-tailed, H1: lower with the fixture), the mixed model's p
    (:func:`mixed_model_p`), and the mean reduction over users with its two-sided
    ``confidence`` interval (t, n − 1 degrees of freedom), in mm."""
    out = []
    for task in TASKS:
        rows = [t for t in trials if t["task"] == task]
        per_user = _by_user(rows)
        users = [u for u, _, _ in per_user]
        m_no = [float(x.mean()) for _, x, _ in per_user]
        m_vf = [float(y.mean()) for _, _, y in per_user]
        d = np.asarray(m_no) - np.asarray(m_vf)
        entry = {"task": task, "users": len(users), "effect_mm": float(d.mean())}
        if len(users) >= 2:
            r = stats.ttest_rel(m_no, m_vf, alternative="greater")
            ci = stats.ttest_rel(m_no, m_vf).confidence_interval(confidence)
            entry["p_paired_users"] = float(r.pvalue)
            entry["effect_mm_ci"] = [float(ci.low), float(ci.high)]
        else:
            entry["p_paired_users"] = math.nan
            entry["effect_mm_ci"] = [math.nan, math.nan]
        coef, p_mixed, converged = mixed_model_p(
            [t["table_mm"] for t in rows],
            [1.0 if t["condition"] == "vf" else 0.0 for t in rows],
            [t["user"] for t in rows],
        )
        entry["p_mixed"] = p_mixed
        entry["mixed_effect_mm"] = -coef if math.isfinite(coef) else math.nan
        entry["mixed_converged"] = converged
        entry["confidence"] = confidence
        out.append(entry)
    return out


def tlx_tests(blocks: list[dict], confidence: float = 0.95) -> list[dict]:
    """The NASA-TLX per task across participants (the seed claims a lower workload with the
    fixture but never measured it): each participant's raw TLX without and with the fixture
    (``blocks``: ``user``, ``task``, ``condition``, ``raw_tlx``), the mean of each, and the
    paired t-test (right-tailed, H1: lower with the fixture) with the mean reduction's
    two-sided ``confidence`` interval; NaN with fewer than two participants."""
    out = []
    for task in TASKS:
        rated = {(b["user"], b["condition"]): b["raw_tlx"] for b in blocks if b["task"] == task}
        users = sorted({u for u, c in rated if (u, "no_vf") in rated and (u, "vf") in rated})
        x = [rated[(u, "no_vf")] for u in users]
        y = [rated[(u, "vf")] for u in users]
        entry = {
            "task": task,
            "participants": len(users),
            "mean_without": float(np.mean(x)) if x else math.nan,
            "mean_with": float(np.mean(y)) if y else math.nan,
            "p_paired": math.nan,
            "reduction_ci": [math.nan, math.nan],
        }
        if len(users) >= 2 and np.ptp(np.subtract(x, y)) == 0:  # a t-test needs a spread
            entry["note"] = "every participant's reduction is the same: no t-test"
        elif len(users) >= 2:
            entry["p_paired"] = float(stats.ttest_rel(x, y, alternative="greater").pvalue)
            ci = stats.ttest_rel(x, y).confidence_interval(confidence)
            entry["reduction_ci"] = [float(ci.low), float(ci.high)]
        out.append(entry)
    return out


def truncate(p: float, digits: int = 6) -> float:
    """``p`` truncated (not rounded) to ``digits`` decimals, as the seed prints it."""
    scale = 10**digits
    return math.floor(p * scale + 1e-9) / scale


def _read(name: str) -> list[dict]:
    text = resources.files("vfkit").joinpath(f"study/data/{name}").read_text()
    lines = [ln for ln in text.splitlines() if ln and not ln.startswith("#")]
    return list(csv.DictReader(lines))


def seed_table_data() -> dict[tuple[str, int], dict]:
    """The seed's Tables IV.2–IV.4 as shipped (``vfkit/study/data``): (task, user) →
    {"without": (5,) mm, "with": (5,) mm, "p_printed": the printed text}."""
    out: dict[tuple[str, int], dict] = {}
    for r in _read("seed_tables.csv"):
        key = (r["task"], int(r["user"]))
        d = out.setdefault(key, {"without": [], "with": []})
        d["without"].append(float(r["without_mm"]))
        d["with"].append(float(r["with_mm"]))
    for r in _read("seed_pvalues.csv"):
        out[(r["task"], int(r["user"]))]["p_printed"] = r["p_printed"]
    for d in out.values():
        d["without"] = np.array(d["without"])
        d["with"] = np.array(d["with"])
    return out


#: The largest sample a power analysis searches (participants, or trials per condition).
POWER_N_MAX = 10_000


def _smallest_n(power_of, target: float) -> float:
    """The smallest n ≥ 2 with power_of(n) ≥ target (NaN beyond POWER_N_MAX)."""
    lo, hi = 2, 2
    while power_of(hi) < target:
        if hi >= POWER_N_MAX:
            return math.nan
        lo, hi = hi, min(2 * hi, POWER_N_MAX)
    while lo < hi:  # power grows with n: bisect on [lo, hi]
        mid = (lo + hi) // 2
        lo, hi = (mid + 1, hi) if power_of(mid) < target else (lo, mid)
    return float(hi)


def power_analysis(trials: list[dict], alpha: float = 0.05, power: float = 0.8) -> list[dict]:
    """How many participants and trials detect the fixture's effect, per task, from a
    (simulated) population's trials (as :func:`group_tests` takes them): the users the
    paired t-test on user means needs (right-tailed; d_z = mean over SD of the users'
    reductions), and the trials per condition a typical user (the median d over users: the
    mean difference over the pooled SD of its trials) needs for the seed's two-sample test,
    right-tailed (statsmodels' t-test power), at ``alpha`` with ``power``. NaN where it
    cannot be said (one user, no spread, no effect, or more than POWER_N_MAX)."""
    from statsmodels.stats.power import TTestIndPower, TTestPower

    out = []
    for task in TASKS:
        red, d_trial = [], []
        for _, x, y in _by_user([t for t in trials if t["task"] == task]):
            red.append(x.mean() - y.mean())
            s = math.sqrt((x.var(ddof=1) + y.var(ddof=1)) / 2.0) if min(x.size, y.size) > 1 else 0.0
            d_trial.append((x.mean() - y.mean()) / s if s > 0 else math.nan)
        red_a = np.asarray(red)
        sd = float(red_a.std(ddof=1)) if red_a.size > 1 else 0.0
        dz = float(red_a.mean()) / sd if sd > 0 else math.nan
        dt = float(np.nanmedian(d_trial)) if np.isfinite(d_trial).any() else math.nan
        users = trials_n = math.nan
        if math.isfinite(dz) and dz > 0:
            users = _smallest_n(
                lambda n, d=dz: TTestPower().power(d, n, alpha, alternative="larger"), power
            )
        if math.isfinite(dt) and dt > 0:
            trials_n = _smallest_n(
                lambda n, d=dt: TTestIndPower().power(d, n, alpha, alternative="larger"), power
            )
        out.append(
            {
                "task": task,
                "alpha": alpha,
                "power": power,
                "effect_d_users": dz,
                "users_needed": users,
                "effect_d_trials": dt,
                "trials_needed": trials_n,
            }
        )
    return out


def seed_trials() -> list[dict]:
    """The seed's own trials (Tables IV.2–IV.4) as :func:`group_tests` takes them."""
    return [
        {"task": task, "user": user, "condition": cond, "table_mm": float(v)}
        for (task, user), d in seed_table_data().items()
        for cond, key in (("no_vf", "without"), ("vf", "with"))
        for v in d[key]
    ]


def seed_group_tests() -> list[dict]:
    """:func:`group_tests` on the seed's own trials: the fixture's effect across its six
    users."""
    return group_tests(seed_trials())


def recompute_seed_tables() -> list[dict]:
    """Every (task, user) of Tables IV.2–IV.4: the printed p-value, the seed's test
    recomputed (and truncated as printed), the paired test, effect sizes and 95 % CIs."""
    rows = []
    for (task, user), d in sorted(
        seed_table_data().items(), key=lambda kv: (TASKS.index(kv[0][0]), kv[0][1])
    ):
        s = seed_test(d["without"], d["with"])
        pr = paired_test(d["without"], d["with"])
        digits = len(d["p_printed"].split(".")[1])
        rows.append(
            {
                "task": task,
                "user": user,
                "p_seed_printed": float(d["p_printed"]),
                "p_seed_test": s.p,
                "p_seed_test_truncated": truncate(s.p, digits),
                "reproduced": truncate(s.p, digits) == float(d["p_printed"]),
                "p_paired": pr.p,
                "mean_without_mm": float(d["without"].mean()),
                "mean_with_mm": float(d["with"].mean()),
                "seed_test": s.as_dict(),
                "paired": pr.as_dict(),
            }
        )
    return rows
