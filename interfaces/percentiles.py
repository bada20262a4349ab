"""The percentiles every summary prints: latency, compute time and link figures, one rule for all.

Over n sorted values t_0 <= ... <= t_{n-1}, the q-th percentile is t_k with k = round(q (n - 1)),
ties to even: numpy's ``method="nearest"`` (Hyndman and Fan 1996, the nearest-rank reading of their
definition 7), so that every figure is a value that was measured. The C flight software's summary
takes the same rank (``nearbyint``, ties to even) over its histogram.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

QUANTILES: tuple[float, float] = (0.5, 0.99)
"""The p50 and p99 of a summary."""


def percentiles(values: Iterable[float], *, divide_by: float = 1.0,
                mean: bool = False) -> dict[str, float | None]:
    """p50, p99 and max (and the mean with ``mean=True``) of ``values`` / ``divide_by``; None for none.

    Parameters
    ----------
    values : iterable of float
        The samples, in any order (an ``array("d")``, a list, an ndarray).
    divide_by : float
        Unit conversion applied to every sample (1000 for microseconds shown in milliseconds).
    mean : bool
        Also give the arithmetic mean.
    """
    v = np.fromiter(values, dtype=float) / divide_by
    keys = ("p50", "p99", "max", "mean") if mean else ("p50", "p99", "max")
    if v.size == 0:
        return dict.fromkeys(keys)
    p50, p99 = np.quantile(v, QUANTILES, method="nearest")
    out: dict[str, float | None] = {"p50": float(p50), "p99": float(p99), "max": float(v.max())}
    if mean:
        out["mean"] = float(v.mean())
    return out
