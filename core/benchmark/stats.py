"""Success rates with confidence intervals for benchmark reports (docs/design.md §8).

The Wilson score interval is used because benchmark sets are small (100 states) and rates near
0 or 1 are common: unlike the normal approximation it stays inside [0, 1] and does not collapse
to a point at 0/n or n/n.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Iterable
from dataclasses import dataclass
from statistics import NormalDist
from typing import Any


def _check_counts(successes: int, n: int) -> tuple[int, int]:
    """The counts as ints (numpy integers accepted), validated."""
    out = []
    for name, value in (("successes", successes), ("n", n)):
        if isinstance(value, bool | float) or not hasattr(value, "__index__"):
            raise ValueError(f"{name} must be an int, got {type(value).__name__}")
        out.append(operator.index(value))
    k, m = out
    if m < 1:
        raise ValueError(f"n must be >= 1, got {m}")
    if not 0 <= k <= m:
        raise ValueError(f"successes must be in [0, n] = [0, {m}], got {k}")
    return k, m


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval ``(low, high)`` for a binomial rate ``successes / n``.

    ``confidence`` in (0, 1) is the two-sided coverage (0.95 -> z = 1.96). The bounds are exactly
    0 at ``successes == 0`` and exactly 1 at ``successes == n``. E.g. 70/100 -> (0.604, 0.781).
    """
    successes, n = _check_counts(successes, n)
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    z = NormalDist().inv_cdf(0.5 + 0.5 * confidence)
    p = successes / n
    z2n = z * z / n
    center = (p + 0.5 * z2n) / (1.0 + z2n)
    half = z / (1.0 + z2n) * math.sqrt(p * (1.0 - p) / n + 0.25 * z2n / n)
    low = 0.0 if successes == 0 else max(0.0, center - half)
    high = 1.0 if successes == n else min(1.0, center + half)
    return low, high


@dataclass(frozen=True)
class SuccessSummary:
    """``successes`` out of ``n`` episodes, with the rate's Wilson interval at ``confidence``."""

    successes: int
    n: int
    confidence: float = 0.95

    def __post_init__(self) -> None:
        successes, n = _check_counts(self.successes, self.n)
        object.__setattr__(self, "successes", successes)
        object.__setattr__(self, "n", n)
        if not 0.0 < self.confidence < 1.0:
            raise ValueError(f"confidence must be in (0, 1), got {self.confidence}")

    @classmethod
    def from_outcomes(cls, outcomes: Iterable[bool], confidence: float = 0.95) -> SuccessSummary:
        """Summary of a sequence of per-episode outcomes (True = success)."""
        values = [bool(x) for x in outcomes]
        return cls(successes=sum(values), n=len(values), confidence=confidence)

    @property
    def rate(self) -> float:
        return self.successes / self.n

    @property
    def interval(self) -> tuple[float, float]:
        return wilson_interval(self.successes, self.n, self.confidence)

    @property
    def low(self) -> float:
        return self.interval[0]

    @property
    def high(self) -> float:
        return self.interval[1]

    def to_dict(self) -> dict[str, Any]:
        low, high = self.interval
        return {
            "successes": self.successes,
            "n": self.n,
            "rate": self.rate,
            "low": low,
            "high": high,
            "confidence": self.confidence,
        }

    def __str__(self) -> str:
        low, high = self.interval
        return (
            f"{100 * self.rate:.1f}% [{100 * low:.1f}%, {100 * high:.1f}%] "
            f"({self.successes}/{self.n}, {100 * self.confidence:g}% Wilson)"
        )


@dataclass(frozen=True)
class PairedComparison:
    """Policy B against policy A on the same start states: ``b_only`` states only B solved,
    ``a_only`` states only A solved. ``p_value`` is the exact two-sided McNemar (sign) test on the
    discordant states: the chance of a split at least this uneven if both policies were equally good.
    On the same states this is far more sensitive than comparing the two Wilson intervals."""

    b_only: int
    a_only: int

    @classmethod
    def from_outcomes(cls, a: Iterable[bool], b: Iterable[bool]) -> PairedComparison:
        a_list, b_list = [bool(x) for x in a], [bool(x) for x in b]
        if len(a_list) != len(b_list):
            raise ValueError(f"paired outcomes need the same states: {len(a_list)} vs {len(b_list)} episodes")
        return cls(b_only=sum(y and not x for x, y in zip(a_list, b_list, strict=True)),
                   a_only=sum(x and not y for x, y in zip(a_list, b_list, strict=True)))

    @property
    def p_value(self) -> float:
        n = self.b_only + self.a_only
        if n == 0:
            return 1.0
        tail = sum(math.comb(n, k) for k in range(min(self.b_only, self.a_only) + 1)) / 2**n
        return min(1.0, 2.0 * tail)
