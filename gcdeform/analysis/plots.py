"""Pictures of distortion: heatmap colours, the ``report`` and ``compare`` plots (PNG).

Layout: up to :data:`MAX_PANELS` poses get one histogram panel each (y on a log
scale: the tails are what matters); more poses get ONE summary plot instead,
the weighted median / p95 / max of each pose against the pose index, so the
image size is bounded whatever the number of poses.

Axis range (one rule, :func:`axis_range`, for the histograms' x axis and the
summary's y axis): the bulk of the per-vertex values is [floor, p99.9] for a
metric with a natural floor (K >= 1), [p0.1, p99.9] otherwise (quantiles of the
vertex count, as ``compare`` always did); the axis reaches
the data's min and max but no farther than half the bulk's width past it.
Values left past the axis are never hidden: the figure says how many and how
far they go. NaN values (points on the cage) and zero-weight vertices are left
out, as in :func:`gcdeform.analysis.report.summarize`.

matplotlib is imported inside the functions only; the figures are drawn on an
Agg canvas without pyplot (no global backend switch, no figure registry), so
the output is the same in scripts, servers and notebooks.
"""

from dataclasses import dataclass

import numpy as np

from .report import summarize

MAX_PANELS = 6  # more poses than this: one summary plot
MAX_TICK_NAMES = 20  # up to this many poses: the pose names as x ticks of the summary
BULK = 0.001  # the bulk of the values: quantiles BULK .. 1 - BULK
REACH = 0.5  # the axis goes at most REACH bulk widths past the bulk
BINS = 60
DPI = 110
FLOORS = {"conformal": 1.0, "isometric": 1.0}
LABELS = {"conformal": "conformal distortion K = sigma_1 / sigma_3",
          "det": "det DF",
          "isometric": "isometric distortion max(sigma_1, 1 / sigma_3)",
          "symmetric_dirichlet": "symmetric Dirichlet energy"}
KIND_COLORS = {"green": "#1b9e77", "mvc": "#d95f02"}
STAT_STYLES = {"median": "-", "p95": "--", "max": ":"}
PAST_COLOR = "#c0392b"


def colormap(values, vmin, vmax, name="viridis"):
    """RGBA uint8 colours (N,4) of ``values`` clipped to [vmin, vmax] (perceptual colormap)."""
    matplotlib = require_matplotlib()
    cmap = matplotlib.colormaps[name]
    t = (np.asarray(values, dtype=np.float64) - vmin) / ((vmax - vmin) or 1.0)
    t = np.nan_to_num(np.clip(t, 0.0, 1.0), nan=1.0)
    return (np.asarray(cmap(t)) * 255.0 + 0.5).astype(np.uint8)


# ----------------------------------------------------------------------------- the axis range rule


@dataclass(frozen=True)
class AxisRange:
    """An axis range and what the data leaves past it."""

    lo: float
    hi: float
    below: int = 0  # values < lo
    below_min: float | None = None
    above: int = 0  # values > hi
    above_max: float | None = None

    def count(self, values):
        """The same range with the past-axis counts of ``values`` (finite ones)."""
        x = np.asarray(values, dtype=np.float64).ravel()
        x = x[np.isfinite(x)]
        lo_side, hi_side = x[x < self.lo], x[x > self.hi]
        return AxisRange(self.lo, self.hi, int(lo_side.size), float(lo_side.min()) if lo_side.size else None,
                         int(hi_side.size), float(hi_side.max()) if hi_side.size else None)

    def notes(self, what="values"):
        """The figure's words for the values past the axis: a list of 0, 1 or 2 strings."""
        out = []
        if self.below:
            out.append(f"\u2190 {_count(self.below, what)} below the axis, min {self.below_min:.4g}")
        if self.above:
            out.append(f"{_count(self.above, what)} past the axis, max {self.above_max:.4g} \u2192")
        return out


def _count(n, what):
    return f"{n} {what[:-1] if n == 1 and what.endswith('s') else what}"


def _clean(values, weights=None):
    """Finite values of positive weight (as :func:`summarize` keeps them) and their weights."""
    x = np.asarray(values, dtype=np.float64)
    w = np.ones(x.size) if weights is None else np.broadcast_to(np.asarray(weights, np.float64), x.shape).ravel()
    x = x.ravel()
    keep = np.isfinite(x) & (w > 0)
    return x[keep], w[keep]


def axis_range(values, weights=None, floor=None, include=()):
    """The axis range of ``values``, see the module doc; returns an :class:`AxisRange`
    with the counts of the values past it.

    The bulk quantiles count vertices, not area (one big triangle at K = 9 must
    not stretch the axis for everyone else); ``weights`` (same shape as
    ``values`` or broadcastable) only leave out the zero-weight vertices, as
    :func:`summarize` does. ``floor``: the metric's lower bound (the axis starts
    there, or at a lower value). ``include``: values to bring into the range (a
    gate threshold) when they lie within one range width of it.
    """
    x, _ = _clean(values, weights)
    if not x.size:
        lo = 0.0 if floor is None else float(floor)
        return AxisRange(lo, lo + 1.0)
    xmin, xmax = float(x.min()), float(x.max())
    b_lo = float(floor) if floor is not None else float(np.quantile(x, BULK))
    b_hi = float(np.quantile(x, 1.0 - BULK))
    reach = REACH * (b_hi - b_lo)
    lo = min(xmin, b_lo) if floor is not None else max(xmin, b_lo - reach)
    hi = min(xmax, b_hi + reach)
    tiny = 1e-6 * max(1.0, abs(lo), abs(hi))
    if b_hi - b_lo <= tiny:  # no bulk width to measure by: show everything
        lo, hi = min(xmin, b_lo), xmax
    if hi - lo <= tiny:
        lo, hi = (lo, lo + tiny) if floor is not None else (lo - tiny / 2, hi + tiny / 2)
    for t in include:
        if t is not None and np.isfinite(t) and lo - (hi - lo) <= t <= hi + (hi - lo):
            lo, hi = min(lo, float(t)), max(hi, float(t))
    return AxisRange(lo, hi).count(x)


# ----------------------------------------------------------------------------- what is plotted


def pose_series(values, weights=None):
    """Per pose: the weighted median, p95 and max of ``values`` (a list of (N,) arrays); NaN when empty."""
    out = {s: [] for s in STAT_STYLES}
    for v in values:
        s = summarize(v, weights)
        for k in out:
            out[k].append(np.nan if s[k] is None else s[k])
    return {k: np.array(v, dtype=np.float64) for k, v in out.items()}


def report_layout(labels, values, weights, metric="conformal", threshold=None):
    """What :func:`plot_report` draws, as plain data (tested without rendering).

    Returns a dict: ``mode`` ("panels" or "summary"), ``range`` (the
    :class:`AxisRange` of the histograms' x axis or the summary's y axis, its
    counts over all the plotted values), ``panels`` (panels: the range with
    each pose's own counts), ``notes`` (per panel: the past-axis notes of that
    pose; summary: one list for the plot), ``series`` (summary:
    median / p95 / max per pose), ``threshold`` and ``threshold_note`` (the
    words when the threshold lies off the axis), ``size`` (width, height) in px.
    """
    values = [np.asarray(v, dtype=np.float64) for v in values]
    labels = list(labels)
    if len(labels) != len(values):
        raise ValueError(f"{len(labels)} labels for {len(values)} poses")
    w = None if weights is None else np.asarray(weights, dtype=np.float64)
    pooled = np.stack(values) if values else np.zeros((0, 0))
    rng = axis_range(pooled, w, FLOORS.get(metric), include=(threshold,))
    d = dict(mode="panels" if len(values) <= MAX_PANELS else "summary", labels=labels, metric=metric,
             weighted=w is not None, threshold=threshold, threshold_note=_threshold_note(threshold, rng))
    if d["mode"] == "panels":
        d["range"] = rng
        d["panels"] = [rng.count(_clean(v, w)[0]) for v in values]
        d["notes"] = [r.notes() for r in d["panels"]]
        d["size"] = _size(7.0, 2.2 * max(len(values), 1) + 0.6)
    else:
        d["series"] = pose_series(values, w)
        d["range"] = rng.count(np.concatenate(list(d["series"].values())))
        d["notes"] = d["range"].notes("pose values")
        d["size"] = _size(*_SUMMARY_SIZE)
    return d


def comparison_layout(names, values_by_kind, weights):
    """What :func:`plot_comparison` draws, as plain data; see :func:`report_layout` (metric K)."""
    names = list(names)
    vals = {kind: [np.asarray(v, dtype=np.float64) for v in vs] for kind, vs in values_by_kind.items()}
    for kind, vs in vals.items():
        if len(vs) != len(names):
            raise ValueError(f"{kind}: {len(vs)} poses for {len(names)} names")
    w = None if weights is None else np.asarray(weights, dtype=np.float64)
    pooled = np.stack([v for vs in vals.values() for v in vs]) if names and vals else np.zeros((0, 0))
    rng = axis_range(pooled, w, FLOORS["conformal"])
    d = dict(mode="panels" if len(names) <= MAX_PANELS else "summary", labels=names, metric="conformal",
             kinds=list(vals), weighted=w is not None, threshold=None, threshold_note=None)
    if d["mode"] == "panels":
        d["range"] = rng
        d["panels"] = [rng.count(np.concatenate([_clean(vs[row], w)[0] for vs in vals.values()]))
                       for row in range(len(names))]
        d["notes"] = [r.notes() for r in d["panels"]]
        d["size"] = _size(7.0, 2.4 * max(len(names), 1) + 0.6)
    else:
        d["series"] = {kind: pose_series(vs, w) for kind, vs in vals.items()}
        everything = [s for ser in d["series"].values() for s in ser.values()]
        d["range"] = rng.count(np.concatenate(everything) if everything else [])
        d["notes"] = d["range"].notes("pose values")
        d["size"] = _size(*_SUMMARY_SIZE)
    return d


_SUMMARY_SIZE = (9.0, 5.0)  # inches


def _size(w_in, h_in):
    return int(round(w_in * DPI)), int(round(h_in * DPI))


def _threshold_note(threshold, rng):
    if threshold is None or rng.lo <= threshold <= rng.hi:
        return None
    return f"threshold {threshold:.4g} " + ("above the axis \u2191" if threshold > rng.hi else "below the axis \u2193")


def _short(name, n=24):
    return name if len(name) <= n else "\u2026" + name[-(n - 1):]


# ----------------------------------------------------------------------------- drawing


def report_figure(labels, values, weights, metric="conformal", threshold=None):
    """The matplotlib Figure of :func:`plot_report` (Agg canvas, no pyplot)."""
    d = report_layout(labels, values, weights, metric, threshold)
    values = [np.asarray(v, dtype=np.float64) for v in values]
    w = None if weights is None else np.asarray(weights, dtype=np.float64)
    fig = _figure(d["size"])
    label = LABELS.get(metric, metric)
    if d["mode"] == "panels":
        axes = fig.subplots(max(len(values), 1), 1, squeeze=False, sharex=True, sharey=True)[:, 0]
        for ax, name, v, past in zip(axes, d["labels"], values, d["panels"], strict=False):
            x, wx = _clean(v, w)
            _histogram(ax, x, wx if w is not None else None, d["range"], color="#3b528b")
            _panel(ax, name, d, past)
        axes[-1].set_xlabel(label)
        axes[-1].set_xlim(d["range"].lo, d["range"].hi)
    else:
        ax = fig.subplots()
        idx = np.arange(len(values))
        colors = {"median": "#21918c", "p95": "#3b528b", "max": "#440154"}
        for stat, y in d["series"].items():
            _series(ax, idx, y, d["range"], color=colors[stat], linestyle=STAT_STYLES[stat], label=stat)
        _summary_axes(ax, d, label, f"{'area-weighted ' if d['weighted'] else ''}median / p95 / max "
                                    f"per pose ({len(values)} poses)")
    fig.tight_layout()
    return fig


def comparison_figure(names, values_by_kind, weights):
    """The matplotlib Figure of :func:`plot_comparison` (Agg canvas, no pyplot)."""
    d = comparison_layout(names, values_by_kind, weights)
    vals = {kind: [np.asarray(v, dtype=np.float64) for v in vs] for kind, vs in values_by_kind.items()}
    w = None if weights is None else np.asarray(weights, dtype=np.float64)
    fig = _figure(d["size"])
    label = LABELS["conformal"]
    if d["mode"] == "panels":
        axes = fig.subplots(max(len(d["labels"]), 1), 1, squeeze=False, sharex=True, sharey=True)[:, 0]
        for row, (ax, name) in enumerate(zip(axes, d["labels"], strict=False)):
            for kind, vs in vals.items():
                x, wx = _clean(vs[row], w)
                _histogram(ax, x, wx if w is not None else None, d["range"], color=KIND_COLORS.get(kind),
                           alpha=0.55, label=kind)
            _panel(ax, name, d, d["panels"][row])
            ax.legend(fontsize=8, loc="upper center")
        axes[-1].set_xlabel(label)
        axes[-1].set_xlim(d["range"].lo, d["range"].hi)
    else:
        ax = fig.subplots()
        idx = np.arange(len(d["labels"]))
        for kind, ser in d["series"].items():
            for stat, y in ser.items():
                _series(ax, idx, y, d["range"], color=KIND_COLORS.get(kind), linestyle=STAT_STYLES[stat],
                        label=f"{kind} {stat}")
        _summary_axes(ax, d, label, f"K {'area-weighted ' if d['weighted'] else ''}median / p95 / max per pose "
                                    f"and kind ({len(d['labels'])} poses)")
    fig.tight_layout()
    return fig


def plot_report(file, labels, values, weights, metric="conformal", threshold=None):
    """PNG of a per-vertex metric over poses: one histogram panel per pose up to
    :data:`MAX_PANELS` poses, else one per-pose summary plot (weighted median / p95 / max).

    ``labels``: pose names; ``values``: one (N,) array per pose; ``weights``: (N,)
    vertex areas or None; ``threshold``: a gate value drawn as a line (for
    "conformal": the max_distortion gate), or None. ``file``: a path or a binary file.
    """
    _save(report_figure(labels, values, weights, metric, threshold), file)


def plot_comparison(file, names, values_by_kind, weights):
    """PNG of the conformal distortion K of several coordinate kinds: up to
    :data:`MAX_PANELS` poses one panel per pose with the kinds' histograms overlaid,
    else one per-pose summary plot (median / p95 / max of each kind).

    ``values_by_kind``: {kind: one (N,) array per pose}; ``weights``: (N,) or None.
    """
    _save(comparison_figure(names, values_by_kind, weights), file)


def require_matplotlib():
    """matplotlib, or one clear error naming the extra that installs it."""
    from .._optional import require

    return require("matplotlib", extra="plots", what="drawing plots and heatmaps")


def _figure(size_px):
    require_matplotlib()
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(size_px[0] / DPI, size_px[1] / DPI), dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def _save(fig, file):
    # no bbox_inches="tight": the pixel size is the figure size, bounded
    fig.savefig(file, format="png", dpi=DPI, metadata={"Software": None})


def _histogram(ax, x, w, rng, **style):
    """One filled step artist (not BINS bar patches: a sixth of the drawing time)."""
    inside = (x >= rng.lo) & (x <= rng.hi)  # values past the axis are not piled into the edge bins
    counts, edges = np.histogram(x[inside], bins=np.linspace(rng.lo, rng.hi, BINS + 1),
                                 weights=None if w is None else w[inside])
    ax.stairs(counts, edges, fill=True, linewidth=0, **style)


def _panel(ax, name, d, past):
    from matplotlib.transforms import blended_transform_factory

    ax.set_yscale("log")  # the tails are what tells poses and kinds apart
    ax.set_title(_short(name, 60), fontsize=9, loc="left")
    ax.set_ylabel("area" if d["weighted"] else "vertices", fontsize=8)
    ax.tick_params(labelsize=8)
    if d["threshold"] is not None and d["threshold_note"] is None:
        ax.axvline(d["threshold"], color=PAST_COLOR, linestyle="--", linewidth=1.2,
                   label=f"threshold {d['threshold']:.4g}")
        ax.legend(fontsize=8, loc="upper center")
    edge = blended_transform_factory(ax.transData, ax.transAxes)
    for n, at, marker in ((past.below, past.lo, "<"), (past.above, past.hi, ">")):
        if n:  # a marker on the edge the values are past
            ax.plot([at], [0.0], marker=marker, color=PAST_COLOR, markersize=9, transform=edge, clip_on=False,
                    zorder=5)
    lines = past.notes() + ([d["threshold_note"]] if d["threshold_note"] else [])
    if lines:
        ax.text(0.99, 0.95, "\n".join(lines), transform=ax.transAxes, ha="right", va="top", fontsize=8,
                color=PAST_COLOR, bbox=dict(boxstyle="round,pad=0.25", fc="white", ec=PAST_COLOR, alpha=0.9))


def _series(ax, idx, y, rng, **style):
    ax.plot(idx, np.clip(y, rng.lo, rng.hi), marker="o", markersize=3, **style)
    for side, past in (("lo", y < rng.lo), ("hi", y > rng.hi)):  # points past the axis: a marker on the edge
        if np.any(past):
            ax.plot(idx[past], np.full(int(past.sum()), getattr(rng, side)), linestyle="none",
                    marker="v" if side == "lo" else "^", markersize=8, color=PAST_COLOR, clip_on=False, zorder=5)


def _summary_axes(ax, d, label, title):
    from matplotlib.ticker import MaxNLocator

    rng, n = d["range"], len(d["labels"])
    pad = 0.03 * (rng.hi - rng.lo)
    ax.set_ylim(rng.lo - pad, rng.hi + pad)
    ax.set_xlim(-0.5, n - 0.5)
    if d["threshold"] is not None and d["threshold_note"] is None:
        ax.axhline(d["threshold"], color=PAST_COLOR, linestyle="--", linewidth=1.2,
                   label=f"threshold {d['threshold']:.4g}")
    if n <= MAX_TICK_NAMES:
        ax.set_xticks(np.arange(n))
        ax.set_xticklabels([_short(s) for s in d["labels"]], rotation=45, ha="right", fontsize=7)
        ax.set_xlabel("pose")
    else:
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_xlabel("pose index (order given)")
    ax.set_ylabel(label, fontsize=9)
    ax.set_title(title, fontsize=9, loc="left")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best", ncol=2 if len(d.get("kinds", ())) > 1 else 1)
    lines = list(d["notes"]) + ([d["threshold_note"]] if d["threshold_note"] else [])
    if lines:  # above the plot, clear of the markers on its top edge
        ax.set_title("\n".join(s.replace("\u2192", "\u2191").replace("\u2190", "\u2193") for s in lines),
                     loc="right", fontsize=8, color=PAST_COLOR)
