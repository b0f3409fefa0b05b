"""Success-rate statistics for the kitchen study: per-seed rates, mean/std over seeds, Wilson intervals.

Why Wilson: with 20 episodes a cell, rates near 0 or 1 are common and the normal approximation gives
intervals outside [0, 1]; Wilson's score interval stays inside and is accurate at small n.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

Z_95 = 1.959963984540054


def wilson_interval(successes: int, n: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95% by default)."""
    if n <= 0:
        raise ValueError(f"n must be positive, got {n}")
    if not 0 <= successes <= n:
        raise ValueError(f"successes must be in [0, n={n}], got {successes}")
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass(frozen=True)
class CellSummary:
    """One (method, task) cell: rates averaged over seeds, spread, and a pooled Wilson interval."""

    mean: float
    std: float
    n_seeds: int
    n_episodes: int
    ci95_low: float
    ci95_high: float


def summarize_seeds(per_seed_outcomes: Sequence[Sequence[bool]]) -> CellSummary:
    """Mean and (population) std of per-seed success rates; Wilson interval on all episodes pooled."""
    if not per_seed_outcomes or any(len(o) == 0 for o in per_seed_outcomes):
        raise ValueError("every seed needs at least one episode")
    rates = [sum(map(bool, outcomes)) / len(outcomes) for outcomes in per_seed_outcomes]
    mean = sum(rates) / len(rates)
    std = math.sqrt(sum((r - mean) ** 2 for r in rates) / len(rates))
    successes = sum(sum(map(bool, o)) for o in per_seed_outcomes)
    n = sum(len(o) for o in per_seed_outcomes)
    low, high = wilson_interval(successes, n)
    return CellSummary(mean, std, len(rates), n, low, high)
