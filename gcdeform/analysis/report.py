"""Distortion summaries of deformations: statistics, the JSON schema, the tables.

The pictures are in :mod:`gcdeform.analysis.plots`.

JSON schema ``gcdeform.report/1`` (one object per deformed cage)::

    {"schema": "gcdeform.report/1", "coords": "arm.npz", "points": 2089,
     "exterior": 0, "on_surface": 0,   # bound points outside (exit faces) / on the cage
     "weighting": "vertex-area" | "uniform",
     "cages": [{"cage": "pose.obj", "index": 0, "inverted": 0,
                "inverted_fraction": 0.0,
                "metrics": {"conformal": {"min", "mean", "median", "p95", "p99", "max"},
                            "det": {...}, "isometric": {...}, "symmetric_dirichlet": {...}},
                "gates": {"max_distortion": true|false|null, "no_inversions": true|false|null}}]}

Statistics are weighted by vertex area (one third of the adjacent rest faces'
areas) when the mesh has faces, unweighted for point sets. The weighted quantile
q is the smallest value whose cumulative weight reaches q of the total.
``inverted`` counts vertices (not area) with det DF <= 0. A gate is ``true``
where the cage passed it, ``false`` where it failed, ``null`` where it was not
asked for; a ``heatmap`` object (metric, vmin, vmax, files) is added when one
was written.
"""

import numpy as np

SCHEMA = "gcdeform.report/1"
METRICS = ("conformal", "det", "isometric", "symmetric_dirichlet")
STATS = ("min", "mean", "median", "p95", "p99", "max")


def vertex_areas(vertices, faces, *, relative=False):
    """One third of the areas of the faces around each vertex, (N,).

    The cross products are taken in the mesh's unit frame and scaled back by the
    frame's (power-of-two) scale squared: raw, their squares overflow from meshes
    of ~1e77 up and underflow to zero areas below ~1e-77. ``relative=True``
    leaves them in the unit frame: weights (for the report's statistics), which
    stay finite for any mesh where the areas themselves would overflow.
    """
    from ..arrays import normalize

    v = np.asarray(vertices, dtype=np.float64)
    if v.shape[1] == 2:
        v = np.column_stack([v, np.zeros(len(v))])
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    w = np.zeros(len(v))
    if len(f) and len(v):
        _, scale, v = normalize(v)
        a = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
        np.add.at(w, f.ravel(), np.repeat(a / 3.0, 3))
        if not relative:
            with np.errstate(over="ignore"):  # areas past float64 are inf; unused vertices' 0 stays 0
                w = w * scale * scale
    return w


def weighted_quantiles(values, weights, qs):
    """Weighted quantiles of ``values`` (N,) for each q in ``qs`` (0..1), from one sort.

    The quantile q is x_(k), the smallest value whose cumulative weight reaches
    q of the total: with x_(1) <= ... <= x_(N) (a stable sort, ties in input
    order) and W_k = w_(1) + ... + w_(k) summed in that order, k is the least
    index with W_k >= q W_N. ``weights=None`` means all ones: then W_k = k
    exactly, k = max(ceil(q N), 1), and a partial sort (O(N)) finds the values.
    ``values`` must be NaN-free and non-empty, ``weights`` (N,) >= 0.

    >>> weighted_quantiles(np.array([4.0, 1.0, 3.0, 2.0]), np.array([7.0, 1.0, 1.0, 1.0]), [0.1, 0.3, 0.5])
    [1.0, 3.0, 4.0]
    >>> weighted_quantiles(np.array([4.0, 1.0, 3.0, 2.0]), None, [0.1, 0.3, 0.5])
    [1.0, 2.0, 2.0]
    """
    x = np.asarray(values, dtype=np.float64)
    n = len(x)
    if weights is None:
        ks = [min(max(int(np.ceil(q * float(n))) - 1, 0), n - 1) for q in qs]
        part = np.partition(x, sorted(set(ks)))
        return [float(part[k]) for k in ks]
    order = np.argsort(x, kind="stable")
    cw = np.cumsum(np.asarray(weights, dtype=np.float64)[order])
    ks = np.searchsorted(cw, np.asarray(qs, dtype=np.float64) * cw[-1], side="left")
    return [float(x[order[min(k, n - 1)]]) for k in ks]


def weighted_quantile(values, weights, q):
    """Smallest value whose cumulative weight reaches ``q`` (0..1) of the total.

    >>> weighted_quantile(np.array([1.0, 2.0, 3.0, 4.0]), np.array([1.0, 1.0, 1.0, 7.0]), 0.5)
    4.0
    """
    return weighted_quantiles(values, weights, [q])[0]


def summarize(values, weights=None):
    """min, mean, median, p95, p99, max of ``values`` (weighted if ``weights``), NaN-free.

    Values that are not finite or have weight <= 0 are left out; None for every
    statistic when nothing is left. mean = sum(w x) / sum(w); the quantiles as
    :func:`weighted_quantiles` (one sort for the three).

    >>> summarize([3.0, np.nan, 1.0, 2.0])["median"]
    2.0
    """
    x = np.asarray(values, dtype=np.float64)
    w = None if weights is None else np.asarray(weights, dtype=np.float64)
    keep = np.isfinite(x) if w is None else np.isfinite(x) & (w > 0)
    x = x[keep]
    if not len(x):
        return dict.fromkeys(STATS)
    if w is None:
        mean = float(np.sum(x) / len(x))
    else:
        w = w[keep]
        mean = float(np.sum(w * x) / np.sum(w))
    median, p95, p99 = weighted_quantiles(x, w, (0.5, 0.95, 0.99))
    return {"min": float(x.min()), "mean": mean, "median": median, "p95": p95, "p99": p99,
            "max": float(x.max())}


def cage_summary(name, index, metrics, weights, max_distortion=None, no_inversions=False, gates=()):
    """The JSON object of one cage; ``metrics`` as returned by :func:`gcdeform.metrics.distortion`,
    ``gates`` (:class:`gcdeform.analysis.gates.Gate`) evaluated into ``checks``, the spelled ones
    (``max_distortion``, ``no_inversions``) first, also as the ``gates`` booleans."""
    from .gates import legacy_gates

    inverted = int(np.sum(metrics["det"] <= 0))  # NaN rows (points on the cage) are left out
    d = dict(cage=name, index=index, inverted=inverted, inverted_fraction=inverted / len(metrics["det"]),
             metrics={m: summarize(metrics[m], weights) for m in METRICS})
    k_max = d["metrics"]["conformal"]["max"]
    d["gates"] = dict(
        max_distortion=None if max_distortion is None else bool(k_max is not None and k_max <= max_distortion),
        no_inversions=(inverted == 0) if no_inversions else None,
    )
    spelled = legacy_gates(max_distortion, no_inversions)
    flags = (["max_distortion"] if max_distortion is not None else []) + (["no_inversions"] if no_inversions else [])
    d["checks"] = []
    for flag, g in [*zip(flags, spelled, strict=True), *((None, g) for g in gates)]:
        v = g.value(metrics, weights)
        d["checks"].append(dict(gate=g.text, flag=flag, value=v, threshold=g.threshold, passed=g.holds(v)))
    return d


def passed(summary):
    return all(c["passed"] for c in summary.get("checks", [])) and all(v is not False for v in
                                                                       summary["gates"].values())


def _weighting(doc):
    return "statistics weighted by vertex area" if doc["weighting"] == "vertex-area" else "statistics unweighted"


def format_table(report):
    """A readable, fixed-width table of a report dict."""
    where = (f", {report['exterior']} outside (through exit faces)" if report.get("exterior") else "") + (
        f", {report['on_surface']} on the cage surface (left out)" if report.get("on_surface") else "")
    lines = [f"{report['coords']}: {report['points']} points{where}, {_weighting(report)}"]
    for c in report["cages"]:
        lines.append("")
        verdict = "" if all(v is None for v in c["gates"].values()) else ("  PASS" if passed(c) else "  FAIL")
        lines.append(f"[{c['index']}] {c['cage']}: {c['inverted']} inverted vertices "
                     f"({100 * c['inverted_fraction']:.2f}%){verdict}")
        lines.append(f"  {'metric':<20}" + "".join(f"{s:>12}" for s in STATS))
        for m in METRICS:
            row = c["metrics"][m]
            lines.append(f"  {m:<20}" + "".join(f"{_fmt(row[s]):>12}" for s in STATS))
    return "\n".join(lines)


def _fmt(x):
    if x is None:
        return "-"
    return f"{x:.6g}"


def format_comparison(doc):
    """The table of ``gcdeform compare``: K median / p95 / max and inversions per pose and kind."""
    w = max([8] + [len(k) + 2 for k in doc["kinds"]])  # kinds may be labelled with their quad scheme
    lines = [f"{doc['mesh']} in {doc['cage']}: {doc['points']} points, {_weighting(doc)}",
             "", f"  {'pose':<32}{'kind':<{w}}{'K median':>12}{'K p95':>12}{'K max':>12}{'inverted':>10}"]
    for pose in doc["poses"]:
        for kind, c in pose["kinds"].items():
            k = c["metrics"]["conformal"]
            name = pose["cage"] if len(pose["cage"]) <= 30 else "..." + pose["cage"][-27:]
            lines.append(f"  {name:<32}{kind:<{w}}{_fmt(k['median']):>12}{_fmt(k['p95']):>12}"
                         f"{_fmt(k['max']):>12}{c['inverted']:>10}")
    return "\n".join(lines)
