"""The seed's experiments (Chapter IV): tasks, statistics and the protocol.

:mod:`vfkit.study.stats` recomputes the seed's Tables IV.2–IV.4 and names the test the seed
actually ran (Welch's unequal-variance two-sample t-test, right-tailed).
"""

from vfkit.study.stats import (
    TestResult,
    paired_test,
    recompute_seed_tables,
    seed_table_data,
    seed_test,
    truncate,
)

__all__ = [
    "TestResult",
    "paired_test",
    "recompute_seed_tables",
    "seed_table_data",
    "seed_test",
    "truncate",
]
