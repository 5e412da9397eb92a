"""Integer distributions for generator parameters (truncation lengths, gap counts, gap lengths).

A parameter is written in a pipeline file as one of:

- an integer: ``gap_length = 3`` (always 3);
- ``{uniform = [lo, hi]}``: uniform on ``lo..hi`` inclusive;
- ``{values = [1, 2, 5], weights = [0.5, 0.3, 0.2]}``: categorical (weights are normalised);
- ``{poisson = 1.5, max = 10}``: Poisson truncated at ``max`` (the tail mass goes to ``max``).

Sampling is by inverse CDF on a uniform draw, so it is vectorised and deterministic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from rmpdata.arrays import FloatArray, IntArray

#: The largest magnitude a parameter may take. Parameters count steps or gaps of one history (the
#: longest history of any source is 50 steps, a whole AV2 scenario 110), so this bounds what a pipeline
#: file can make a machine allocate (a distribution holds at most 2 * MAX_VALUE + 1 values) while
#: leaving room for any dataset; the data-dependent bounds (history length) are checked later.
MAX_VALUE = 1_000


class DistributionError(ValueError):
    """A distribution spec that cannot be parsed; the message names the field."""


def _integer(value: Any, field: str, what: str) -> int:
    """``value`` as an int if it is a whole number (not a bool) of magnitude <= :data:`MAX_VALUE`."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise DistributionError(f"{field}: {what}: expected a whole number, got {value!r}")
    if not float(value).is_integer():
        raise DistributionError(f"{field}: {what}: expected a whole number, got {value!r}")
    _bounded(value, field, what)
    return int(value)


def _bounded(value: float, field: str, what: str) -> None:
    if abs(value) > MAX_VALUE:
        raise DistributionError(
            f"{field}: {what}: {value!r} is beyond the largest supported value {MAX_VALUE} "
            "(parameters count steps or gaps of one scenario's history)"
        )


@dataclass(frozen=True)
class IntDistribution:
    """A distribution over integers, kept as (sorted values, probabilities).

    Attributes:
        values: (K,) distinct integers, ascending.
        probabilities: (K,) probabilities summing to 1.
    """

    values: tuple[int, ...]
    probabilities: tuple[float, ...]

    @classmethod
    def fixed(cls, value: int) -> IntDistribution:
        """The distribution that always gives ``value``."""
        return cls((int(value),), (1.0,))

    @classmethod
    def categorical(cls, values: Any, weights: Any, *, field: str = "value") -> IntDistribution:
        """A categorical distribution; zero-weight values are dropped, duplicates merged."""
        vals = np.asarray(values)
        wts = np.asarray(weights, dtype=np.float64)
        if vals.ndim != 1 or wts.shape != vals.shape or vals.size == 0:
            raise DistributionError(f"{field}: values and weights must be non-empty lists of equal length")
        if not np.all(np.isfinite(wts)) or np.any(wts < 0) or wts.sum() <= 0:
            raise DistributionError(f"{field}: weights must be finite, >= 0 and not all 0")
        if vals.size > 2 * MAX_VALUE + 1:
            raise DistributionError(f"{field}: {vals.size} values, more than the {2 * MAX_VALUE + 1} allowed")
        if vals.dtype.kind not in "iuf" or not np.all(np.isfinite(vals)):
            raise DistributionError(f"{field}: values must be integers")
        if not np.all(np.equal(np.mod(vals, 1), 0)):
            raise DistributionError(f"{field}: values must be integers")
        if vals.size and np.abs(vals).max() > MAX_VALUE:
            _bounded(float(np.abs(vals).max()), field, "values")
        vals = vals.astype(np.int64)
        uniq, inverse = np.unique(vals, return_inverse=True)
        summed = np.bincount(inverse, weights=wts, minlength=uniq.size)
        keep = summed > 0
        probs = summed[keep] / summed[keep].sum()
        return cls(tuple(int(v) for v in uniq[keep]), tuple(float(p) for p in probs))

    @classmethod
    def parse(cls, spec: Any, *, field: str) -> IntDistribution:
        """Parse a spec (see the module docstring); ``field`` names the parameter in errors."""
        if isinstance(spec, IntDistribution):
            return spec
        if isinstance(spec, bool):
            raise DistributionError(f"{field}: expected an integer or a distribution, got {spec!r}")
        if isinstance(spec, int) or (isinstance(spec, float) and spec.is_integer()):
            return cls.fixed(int(spec))
        if not isinstance(spec, dict):
            raise DistributionError(f"{field}: expected an integer or a distribution table, got {spec!r}")
        keys = set(spec)
        if keys == {"uniform"}:
            bounds = spec["uniform"]
            if not (isinstance(bounds, (list, tuple)) and len(bounds) == 2):
                raise DistributionError(f"{field}: uniform needs [lo, hi]")
            lo, hi = (_integer(b, field, "uniform bounds") for b in bounds)
            if hi < lo:
                raise DistributionError(f"{field}: uniform [lo, hi] needs lo <= hi, got [{lo}, {hi}]")
            return cls(tuple(range(lo, hi + 1)), tuple([1.0 / (hi - lo + 1)] * (hi - lo + 1)))
        if keys == {"values", "weights"}:
            return cls.categorical(spec["values"], spec["weights"], field=field)
        if keys in ({"poisson"}, {"poisson", "max"}):
            rate = spec["poisson"]
            if isinstance(rate, bool) or not isinstance(rate, (int, float)):
                raise DistributionError(f"{field}: poisson rate must be a finite number >= 0, got {rate!r}")
            lam = float(rate)
            if not lam >= 0 or not math.isfinite(lam):
                raise DistributionError(f"{field}: poisson rate must be a finite number >= 0")
            _bounded(lam, field, "poisson rate")
            default_top = min(MAX_VALUE, max(10, math.ceil(lam + 10 * math.sqrt(lam + 1))))
            top = _integer(spec.get("max", default_top), field, "poisson max")
            if top < 0:
                raise DistributionError(f"{field}: poisson max must be >= 0, got {top}")
            ks = np.arange(top + 1)
            log_pmf = (
                ks * math.log(lam) - lam - np.array([math.lgamma(k + 1) for k in ks]) if lam > 0 else None
            )
            pmf = np.exp(log_pmf) if log_pmf is not None else (ks == 0).astype(np.float64)
            pmf[-1] += max(0.0, 1.0 - pmf.sum())  # truncated tail folded into the cap
            return cls.categorical(ks, pmf, field=field)
        raise DistributionError(
            f"{field}: unknown distribution {spec!r}; use an integer, {{uniform = [lo, hi]}}, "
            "{values = [...], weights = [...]} or {poisson = rate, max = cap}"
        )

    @property
    def min(self) -> int:
        """The smallest value with non-zero probability."""
        return self.values[0]

    @property
    def max(self) -> int:
        """The largest value with non-zero probability."""
        return self.values[-1]

    @property
    def mean(self) -> float:
        """The expected value."""
        return float(np.dot(self.values, self.probabilities))

    def sample(self, u: FloatArray) -> IntArray:
        """Inverse-CDF samples.

        Args:
            u: float64 uniforms in [0, 1), any shape.

        Returns:
            int64 values (the distribution's units, e.g. steps) of the same shape.
        """
        values = np.asarray(self.values, dtype=np.int64)
        if values.size == 1:
            return np.full(np.shape(u), values[0], dtype=np.int64)
        cdf = np.cumsum(np.asarray(self.probabilities, dtype=np.float64))
        index = np.searchsorted(cdf[:-1], u, side="right")
        return values[index]

    def to_json(self) -> int | dict[str, list]:
        """The canonical spec: an integer when fixed, else ``{values, weights}``."""
        if len(self.values) == 1:
            return self.values[0]
        return {"values": list(self.values), "weights": list(self.probabilities)}
