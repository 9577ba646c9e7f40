"""Report gates: a small language of conditions on a pose's distortion statistics, for CI jobs.

A gate is ``METRIC.STAT OP NUMBER``::

    conformal.p95<=1.5          the area-weighted 95th percentile of K at most 1.5
    det.min>0                   no vertex inverted or collapsed
    isometric.max<=4
    conformal.above(2)<=0.01    at most 1% of the surface (by vertex area) has K > 2
    inverted.fraction<=0.001    at most 0.1% of the vertices inverted (det DF <= 0)

=========  ===============================================================================
METRIC     ``conformal``, ``det``, ``isometric``, ``symmetric_dirichlet``
           (:data:`gcdeform.analysis.report.METRICS`), and ``inverted``
STAT       of a metric: ``min``, ``max``, ``mean``, ``median``, ``pNN`` (a percentile, 0 to
           100, decimals allowed: ``p99.9``), ``above(X)`` (the fraction of the weight whose
           value exceeds X); of ``inverted``: ``count``, ``fraction`` (of the vertices)
OP         ``<=``, ``<``, ``>=``, ``>``
NUMBER     a decimal or scientific number (``1.5``, ``1e-3``, ``-2``)
=========  ===============================================================================

Statistics are those of the report (:func:`gcdeform.analysis.report.summarize`): vertex-area
weighted where the mesh has faces, the points where the map is undefined (on the cage) left
out. A gate whose value cannot be computed (every point left out) fails. Spaces are allowed
around the parts.

>>> g = parse_gate("conformal.p95 <= 1.5")
>>> g.text, g.holds(1.2), g.holds(1.7)
('conformal.p95<=1.5', True, False)
>>> parse_gate("conformal.p95=<1.5")  # doctest: +ELLIPSIS
Traceback (most recent call last):
...
gcdeform.errors.OptionError: gate 'conformal.p95=<1.5': expected METRIC.STAT OP NUMBER with OP one of <=, ...
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from ..errors import OptionError

OPS = ("<=", "<", ">=", ">")
_GATE = re.compile(r"\s*([a-z_]+)\s*\.\s*([a-z]+[0-9.]*(?:\([^)]*\))?)\s*(<=|>=|<|>)\s*(\S+)\s*")
_NUMBER = re.compile(r"[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?")
_EXAMPLE = "e.g. conformal.p95<=1.5"


@dataclass(frozen=True)
class Gate:
    """One parsed gate (:func:`parse_gate`).

    Attributes
    ----------
    metric, stat : str
        ``"conformal"`` and ``"p"`` / ``"above"`` / ``"max"``, ...; ``"inverted"`` and ``"count"`` /
        ``"fraction"``.
    level : float or None
        The percentile of ``pNN`` (95.0), the bound X of ``above(X)``; else None.
    op : str
        One of :data:`OPS`.
    threshold : float
        The number it is compared with.
    text : str
        The gate written canonically, without spaces (what messages and JUnit name it by).
    """

    metric: str
    stat: str
    level: float | None
    op: str
    threshold: float
    text: str

    def holds(self, value):
        """Whether ``value OP threshold``; a missing or NaN value fails."""
        if value is None or not np.isfinite(value):
            return False
        return {"<=": value <= self.threshold, "<": value < self.threshold, ">=": value >= self.threshold,
                ">": value > self.threshold}[self.op]

    def value(self, metrics, weights=None):
        """The gate's statistic of one pose: ``metrics`` maps each metric to its (N,) values
        (:func:`gcdeform.metrics.distortion`), ``weights`` (N,) or None. None when nothing is left."""
        from .report import weighted_quantile

        if self.metric == "inverted":
            det = np.asarray(metrics["det"], dtype=np.float64)
            count = int(np.sum(det <= 0))
            return float(count) if self.stat == "count" else count / len(det) if len(det) else None
        x = np.asarray(metrics[self.metric], dtype=np.float64)
        w = None if weights is None else np.asarray(weights, dtype=np.float64)
        keep = np.isfinite(x) if w is None else np.isfinite(x) & (w > 0)
        x, w = x[keep], None if w is None else w[keep]
        if not len(x):
            return None
        if self.stat == "min":
            return float(x.min())
        if self.stat == "max":
            return float(x.max())
        if self.stat == "mean":
            return float(np.mean(x) if w is None else np.sum(w * x) / np.sum(w))
        if self.stat in ("median", "p"):
            return float(weighted_quantile(x, w, 0.5 if self.stat == "median" else self.level / 100))
        above = x > self.level  # "above"
        return float(np.mean(above) if w is None else np.sum(w[above]) / np.sum(w))


def _bad(text, what):
    return OptionError(f"gate {text!r}: {what} ({_EXAMPLE})", reason="gate")


def parse_gate(text):
    """A gate from its text, or :class:`OptionError` (``reason="gate"``) naming the bad part."""
    from .report import METRICS

    if isinstance(text, Gate):
        return text
    m = _GATE.fullmatch(str(text))
    if not m:
        raise OptionError(f"gate {text!r}: expected METRIC.STAT OP NUMBER with OP one of {', '.join(OPS)} "
                          f"({_EXAMPLE})", reason="gate")
    metric, stat, op, number = m.groups()
    if metric not in METRICS + ("inverted",):
        raise _bad(text, f"unknown metric {metric!r}; one of {', '.join(METRICS + ('inverted',))}")
    if not _NUMBER.fullmatch(number):
        raise _bad(text, f"{number!r} is not a number")
    threshold, level = float(number), None
    if metric == "inverted":
        if stat not in ("count", "fraction"):
            raise _bad(text, f"inverted has count and fraction, not {stat!r}")
    elif stat in ("min", "max", "mean", "median"):
        pass
    elif re.fullmatch(r"p\d+(\.\d+)?", stat):
        level = float(stat[1:])
        if not 0 <= level <= 100:
            raise _bad(text, f"percentile {stat!r} is not between p0 and p100")
        stat = "p"
    elif stat.startswith("above(") and stat.endswith(")"):
        inner = stat[6:-1].strip()
        if not _NUMBER.fullmatch(inner):
            raise _bad(text, f"above({inner}) needs a number")
        stat, level = "above", float(inner)
    else:
        raise _bad(text, f"unknown statistic {stat!r}; min, max, mean, median, pNN or above(X)")
    canonical = f"{metric}.{m.group(2).replace(' ', '')}{op}{number}"
    return Gate(metric, stat, level, op, threshold, canonical)


def legacy_gates(max_distortion=None, no_inversions=False):
    """The gates that ``--max-distortion X`` and ``--no-inversions`` spell: ``conformal.max<=X`` and
    ``inverted.count<=0``."""
    out = []
    if max_distortion is not None:
        out.append(parse_gate(f"conformal.max<={float(max_distortion)!r}"))
    if no_inversions:
        out.append(parse_gate("inverted.count<=0"))
    return out
