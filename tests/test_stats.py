"""Study statistics against known values."""

from __future__ import annotations

import pytest

from lerobot_mimicplay.evaluation.stats import summarize_seeds, wilson_interval


def test_wilson_matches_reference_values():
    # Reference: Wilson 95% for 8/20 is (0.2188, 0.6134) (Newcombe 1998 formula, z = 1.96).
    low, high = wilson_interval(8, 20)
    assert low == pytest.approx(0.2188, abs=1e-4)
    assert high == pytest.approx(0.6134, abs=1e-4)


def test_wilson_stays_in_unit_interval_at_the_edges():
    low, high = wilson_interval(0, 20)
    assert low == 0.0 and 0.15 < high < 0.17  # 0.1611
    low, high = wilson_interval(20, 20)
    assert high == 1.0 and 0.83 < low < 0.85


def test_wilson_rejects_bad_counts():
    with pytest.raises(ValueError, match="positive"):
        wilson_interval(0, 0)
    with pytest.raises(ValueError, match="successes"):
        wilson_interval(5, 4)


def test_summarize_seeds_mean_std_and_pooled_interval():
    summary = summarize_seeds([[True] * 10 + [False] * 10, [True] * 15 + [False] * 5])
    assert summary.mean == pytest.approx(0.625)
    assert summary.std == pytest.approx(0.125)
    assert (summary.n_seeds, summary.n_episodes) == (2, 40)
    # Pooled over the 40 episodes (25 successes), not the mean of per-seed intervals.
    assert (summary.ci95_low, summary.ci95_high) == pytest.approx(wilson_interval(25, 40))
    assert (summary.ci95_low, summary.ci95_high) == pytest.approx((0.470, 0.758), abs=1e-3)
    with pytest.raises(ValueError):
        summarize_seeds([[]])
