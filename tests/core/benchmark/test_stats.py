"""Wilson intervals and success summaries."""

from __future__ import annotations

import numpy as np
import pytest

from core.benchmark.stats import SuccessSummary, wilson_interval


@pytest.mark.parametrize(
    ("successes", "n", "expected"),
    [
        (70, 100, (0.6042, 0.7811)),
        (82, 100, (0.7333, 0.8829)),
        (3, 10, (0.1078, 0.6032)),
        (0, 10, (0.0, 0.2775)),
        (10, 10, (0.7225, 1.0)),
        (1, 1, (0.2065, 1.0)),
    ],
)
def test_wilson_known_values(successes, n, expected):
    low, high = wilson_interval(successes, n)
    assert low == pytest.approx(expected[0], abs=1e-4)
    assert high == pytest.approx(expected[1], abs=1e-4)


def test_wilson_edges_are_exact_and_symmetric():
    assert wilson_interval(0, 10)[0] == 0.0
    assert wilson_interval(10, 10)[1] == 1.0
    for k in range(11):
        low, high = wilson_interval(k, 10)
        mirror_low, mirror_high = wilson_interval(10 - k, 10)
        assert 0.0 <= low <= k / 10 <= high <= 1.0
        assert low == pytest.approx(1.0 - mirror_high, abs=1e-12)
        assert high == pytest.approx(1.0 - mirror_low, abs=1e-12)


def test_wilson_confidence_widens_and_numpy_counts_work():
    narrow = wilson_interval(50, 100, confidence=0.8)
    wide = wilson_interval(50, 100, confidence=0.99)
    assert wide[0] < narrow[0] and narrow[1] < wide[1]
    assert wilson_interval(np.int64(7), np.int64(10)) == wilson_interval(7, 10)


@pytest.mark.parametrize(
    ("args", "kwargs"),
    [((0, 0), {}), ((11, 10), {}), ((-1, 10), {}), ((5, 10), {"confidence": 1.0}), ((0.5, 10), {})],
)
def test_wilson_rejects_bad_input(args, kwargs):
    with pytest.raises(ValueError):
        wilson_interval(*args, **kwargs)


def test_success_summary():
    summary = SuccessSummary.from_outcomes([True] * 82 + [False] * 18)
    assert (summary.successes, summary.n) == (82, 100)
    assert summary.rate == pytest.approx(0.82)
    assert summary.interval == wilson_interval(82, 100)
    assert summary.low < summary.rate < summary.high
    d = summary.to_dict()
    assert d["rate"] == pytest.approx(0.82) and d["n"] == 100 and d["confidence"] == 0.95
    assert str(summary).startswith("82.0% [73.3%, 88.3%]")
    with pytest.raises(ValueError):
        SuccessSummary.from_outcomes([])


def test_paired_comparison_counts_discordant_states_and_gives_the_exact_mcnemar_p() -> None:
    from core.benchmark.stats import PairedComparison

    a = [True, False, False, True, False, True]
    b = [True, True, True, False, False, True]
    paired = PairedComparison.from_outcomes(a, b)
    assert (paired.b_only, paired.a_only) == (2, 1)
    assert paired.p_value == 1.0  # 2 vs 1 discordant: 2 * P(X <= 1 | 3, 1/2) = 2 * 4/8, capped
    assert PairedComparison(10, 1).p_value == pytest.approx(2 * 12 / 2**11)  # 0.0117
    assert PairedComparison(0, 0).p_value == 1.0
    assert PairedComparison(5, 0).p_value == pytest.approx(2 / 32)
    with pytest.raises(ValueError, match="same states"):
        PairedComparison.from_outcomes([True], [True, False])
