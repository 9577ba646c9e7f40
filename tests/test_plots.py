"""The pictures of report and compare: layout, axis range, values past the axis, size, determinism."""

import io
import struct
import subprocess
import sys

import numpy as np
import pytest

from gcdeform.analysis import plots, report
from gcdeform.analysis.plots import (
    axis_range,
    comparison_layout,
    plot_comparison,
    plot_report,
    report_layout,
)

PNG = b"\x89PNG\r\n\x1a\n"
N = 1500


def poses(count, seed=0, spread=0.1):
    """``count`` poses of a K-like metric (>= 1, a smooth tail), NaN on a few points (on the cage)."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(count):
        v = 1.0 + np.abs(rng.normal(scale=spread * (1 + k / max(count, 1)), size=N))
        v[:3] = np.nan
        out.append(v)
    return out


def weights(seed=1):
    w = np.random.default_rng(seed).uniform(0.5, 2.0, N)
    w[5] = 0.0  # an unreferenced vertex: left out, as summarize does
    return w


def png_size(data):
    assert data[:8] == PNG
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def render(fn, *args, **kw):
    buf = io.BytesIO()
    fn(buf, *args, **kw)
    return buf.getvalue()


def labels(count):
    return [f"poses/arm_pose_{k:03d}.obj" for k in range(count)]


def figure_texts(fig):
    return [t.get_text() for ax in fig.axes for t in ax.texts + [ax.title, ax._left_title, ax._right_title]]


# ----------------------------------------------------------------------------- size and layout


@pytest.mark.parametrize("count", [1, 3, pytest.param(6, marks=pytest.mark.slow), 7, 50, 400])  # 6: ~1 s, 6 panels
def test_report_png_size_is_bounded(count):
    data = render(plot_report, labels(count), poses(count), weights(), "conformal", threshold=1.3)
    w, h = png_size(data)
    assert w <= 1000 and h <= 1600, (count, w, h)
    assert (w, h) == report_layout(labels(count), poses(count), weights())["size"]


def test_fifty_poses_give_one_summary_plot_not_fifty_panels():
    data = render(plot_report, labels(50), poses(50), weights(), "conformal")
    assert png_size(data) == (990, 550)  # was 770 x 12166 with one panel per pose
    fig = plots.report_figure(labels(50), poses(50), weights(), "conformal")
    assert len(fig.axes) == 1
    # 50 poses: integer index ticks, not 50 names
    assert fig.axes[0].get_xlabel().startswith("pose index")


@pytest.mark.parametrize("count, mode, n_axes", [(1, "panels", 1), (3, "panels", 3), (6, "panels", 6),
                                                  (7, "summary", 1), (50, "summary", 1)])
def test_panels_up_to_six_poses_then_a_summary(count, mode, n_axes):
    d = report_layout(labels(count), poses(count), weights(), "conformal")
    assert d["mode"] == mode
    assert ("series" in d) == (mode == "summary")
    fig = plots.report_figure(labels(count), poses(count), weights(), "conformal")
    assert len(fig.axes) == n_axes
    if mode == "panels":
        assert [ax.get_title(loc="left") for ax in fig.axes] == labels(count)
        assert all(ax.get_yscale() == "log" for ax in fig.axes)  # as compare: the tails matter


def test_summary_ticks_are_the_pose_names_when_few():
    fig = plots.report_figure(labels(12), poses(12), weights(), "conformal")
    ticks = [t.get_text() for t in fig.axes[0].get_xticklabels()]
    assert len(ticks) == 12 and ticks[0].endswith("arm_pose_000.obj") and ticks[-1].endswith("arm_pose_011.obj")


def test_summary_series_are_the_report_statistics():
    vals, w = poses(9), weights()
    d = report_layout(labels(9), vals, w, "conformal")
    for k, v in enumerate(vals):
        s = report.summarize(v, w)
        assert d["series"]["median"][k] == s["median"]
        assert d["series"]["p95"][k] == s["p95"]
        assert d["series"]["max"][k] == s["max"]
    # unweighted (point sets)
    plain = report_layout(labels(9), vals, None, "conformal")
    assert plain["series"]["p95"][4] == report.summarize(vals[4])["p95"] != d["series"]["p95"][4]
    # and what is drawn is those series (within the axis range)
    fig = plots.report_figure(labels(9), vals, w, "conformal")
    drawn = {ln.get_label(): ln.get_ydata() for ln in fig.axes[0].get_lines()}
    np.testing.assert_array_equal(drawn["median"], d["series"]["median"])
    np.testing.assert_array_equal(drawn["max"], d["series"]["max"])


def test_comparison_layout_and_size():
    vals = poses(50)
    by_kind = {"green": vals, "mvc": [1 + 2 * (v - 1) for v in vals]}
    d = comparison_layout(labels(50), by_kind, weights())
    assert d["mode"] == "summary" and set(d["series"]) == {"green", "mvc"}
    assert d["series"]["mvc"]["p95"][7] == report.summarize(by_kind["mvc"][7], weights())["p95"]
    assert png_size(render(plot_comparison, labels(50), by_kind, weights())) == (990, 550)
    d = comparison_layout(labels(2), {k: v[:2] for k, v in by_kind.items()}, weights())
    assert d["mode"] == "panels" and len(plots.comparison_figure(labels(2), {k: v[:2] for k, v in by_kind.items()},
                                                                  weights()).axes) == 2


# ----------------------------------------------------------------------------- the axis range and what lies past it


def test_axis_range_shows_a_tail_that_is_not_an_outlier():
    # the review's case: p99.9 clipping hid a max K of 1.54; a tail within reach is shown whole
    x = np.concatenate([1 + np.linspace(0, 0.4, 10_000), [1.54]])
    r = axis_range(x, floor=1.0)
    assert r.lo == 1.0 and r.hi == 1.54 and r.above == 0 and r.notes() == []


def test_axis_range_clips_an_outlier_and_says_so():
    x = np.concatenate([1 + np.linspace(0, 0.4, 10_000), [40.0, 7.0]])
    r = axis_range(x, floor=1.0)
    assert 1.4 <= r.hi <= 1.0 + 1.5 * 0.4 + 1e-9
    assert (r.above, r.above_max) == (2, 40.0)
    assert r.notes() == ["2 values past the axis, max 40 \u2192"]


def test_axis_range_without_floor_clips_both_sides():
    x = np.concatenate([np.linspace(0.9, 1.1, 10_000), [-3.0, 9.0]])
    r = axis_range(x)
    assert (r.below, r.below_min, r.above, r.above_max) == (1, -3.0, 1, 9.0)
    assert r.notes() == ["\u2190 1 value below the axis, min -3", "1 value past the axis, max 9 \u2192"]


def test_axis_range_leaves_out_nan_and_zero_weight():
    x = np.array([1.0, 1.2, np.nan, 50.0, 1.1])
    w = np.array([1.0, 1.0, 1.0, 0.0, 1.0])
    r = axis_range(x, w, floor=1.0)
    assert (r.lo, r.hi, r.above, r.below) == (1.0, 1.2, 0, 0)


def test_axis_range_of_constant_data_is_not_empty():
    r = axis_range(np.ones(100), floor=1.0)
    assert r.hi > r.lo == 1.0 and r.notes() == []
    r = axis_range(np.full(100, 2.0))
    assert r.lo < 2.0 < r.hi


def test_panel_note_exactly_when_a_pose_is_clipped():
    vals = poses(3)
    d = report_layout(labels(3), vals, weights(), "conformal")
    assert d["notes"] == [[], [], []]
    fig = plots.report_figure(labels(3), vals, weights(), "conformal")
    assert not any("past the axis" in t for t in figure_texts(fig))
    vals[1] = vals[1].copy()
    vals[1][100] = 25.0
    d = report_layout(labels(3), vals, weights(), "conformal")
    assert d["notes"] == [[], ["1 value past the axis, max 25 \u2192"], []]
    fig = plots.report_figure(labels(3), vals, weights(), "conformal")
    texts = [[t.get_text() for t in ax.texts] for ax in fig.axes]
    assert texts[0] == [] and texts[2] == [] and "1 value past the axis, max 25" in texts[1][0]
    markers = [[ln.get_marker() for ln in ax.get_lines()] for ax in fig.axes]
    assert markers == [[], [">"], []]  # and a marker on the edge the value is past


def test_values_past_the_axis_are_not_piled_into_the_edge_bin():
    vals, w = poses(1), weights()
    vals[0][100], w[100] = 25.0, 500.0  # heavy, far out
    d = report_layout(labels(1), vals, w, "conformal")
    fig = plots.report_figure(labels(1), vals, w, "conformal")
    (hist,) = fig.axes[0].patches  # one filled step artist
    bars = hist.get_data().values
    inside = np.isfinite(vals[0]) & (vals[0] <= d["range"].hi)
    assert len(bars) == plots.BINS
    np.testing.assert_allclose(sum(bars), w[inside].sum())
    assert max(bars) < 500.0


def test_summary_note_exactly_when_a_pose_value_is_clipped():
    vals = poses(20)
    d = report_layout(labels(20), vals, weights(), "conformal")
    assert d["notes"] == [] and d["range"].hi >= max(d["series"]["max"])
    fig = plots.report_figure(labels(20), vals, weights(), "conformal")
    assert not any("past the axis" in t for t in figure_texts(fig))
    vals[7] = vals[7].copy()
    vals[7][10] = 1e3
    d = report_layout(labels(20), vals, weights(), "conformal")
    assert d["range"].hi < 1e3 and d["notes"] == ["1 pose value past the axis, max 1000 \u2192"]
    fig = plots.report_figure(labels(20), vals, weights(), "conformal")
    assert any("1 pose value past the axis, max 1000" in t for t in figure_texts(fig))
    # the clipped point is drawn on the edge, not off the picture
    drawn = {ln.get_label(): ln.get_ydata() for ln in fig.axes[0].get_lines()}
    assert drawn["max"][7] == d["range"].hi


def test_comparison_notes_clipped_values():
    vals = poses(2)
    by_kind = {"green": vals, "mvc": [v.copy() for v in vals]}
    assert comparison_layout(labels(2), by_kind, None)["notes"] == [[], []]
    by_kind["mvc"][0][50] = 80.0
    assert comparison_layout(labels(2), by_kind, None)["notes"] == [["1 value past the axis, max 80 \u2192"], []]


# ----------------------------------------------------------------------------- threshold


def horizontal_lines(ax):
    return [ln.get_ydata()[0] for ln in ax.get_lines()
            if len(set(np.asarray(ln.get_ydata(), float))) == 1 and ln.get_label().startswith("threshold")]


def test_summary_threshold_line_when_given():
    vals = poses(10)
    fig = plots.report_figure(labels(10), vals, weights(), "conformal", threshold=1.3)
    assert horizontal_lines(fig.axes[0]) == [1.3]
    fig = plots.report_figure(labels(10), vals, weights(), "conformal")
    assert horizontal_lines(fig.axes[0]) == []


def test_panel_threshold_line_when_given():
    fig = plots.report_figure(labels(2), poses(2), weights(), "conformal", threshold=1.3)
    for ax in fig.axes:
        assert [ln.get_xdata()[0] for ln in ax.get_lines() if ln.get_label().startswith("threshold")] == [1.3]
    fig = plots.report_figure(labels(2), poses(2), weights(), "conformal")
    assert not any(ln.get_label().startswith("threshold") for ax in fig.axes for ln in ax.get_lines())


def test_threshold_is_brought_into_range_or_noted():
    vals = poses(10)
    top = report_layout(labels(10), vals, weights())["range"].hi
    d = report_layout(labels(10), vals, weights(), threshold=top + 0.1)  # near: the axis reaches it
    assert d["range"].hi == top + 0.1 and d["threshold_note"] is None
    d = report_layout(labels(10), vals, weights(), threshold=1e4)  # far: said, not drawn off the axis
    assert d["range"].hi == top and d["threshold_note"] == "threshold 1e+04 above the axis \u2191"
    fig = plots.report_figure(labels(10), vals, weights(), threshold=1e4)
    assert horizontal_lines(fig.axes[0]) == [] and any("threshold 1e+04" in t for t in figure_texts(fig))


# ----------------------------------------------------------------------------- the rest


def test_nan_values_are_left_out():
    vals = poses(8)
    d = report_layout(labels(8), vals, None, "conformal")
    clean = report_layout(labels(8), [v[3:] for v in vals], None, "conformal")
    assert d["range"] == clean["range"]
    for s in ("median", "p95", "max"):
        np.testing.assert_array_equal(d["series"][s], clean["series"][s])
    assert np.isnan(report_layout(labels(8), [np.full(N, np.nan)] * 8, None)["series"]["max"]).all()
    assert png_size(render(plot_report, labels(8), [np.full(N, np.nan)] * 8, None, "conformal"))


def test_renders_are_deterministic_pngs():
    for count in (3, 9):
        a = render(plot_report, labels(count), poses(count), weights(), "det", threshold=0.0)
        b = render(plot_report, labels(count), poses(count), weights(), "det", threshold=0.0)
        assert a[:8] == PNG and a == b


def test_colormap_unchanged():
    def before(values, vmin, vmax, name="viridis"):  # the implementation that moved from report.py
        import matplotlib

        cmap = matplotlib.colormaps[name]
        t = (np.asarray(values, dtype=np.float64) - vmin) / ((vmax - vmin) or 1.0)
        t = np.nan_to_num(np.clip(t, 0.0, 1.0), nan=1.0)
        return (np.asarray(cmap(t)) * 255.0 + 0.5).astype(np.uint8)

    x = np.array([np.nan, -1.0, 1.0, 1.5, 2.0, 9.0])
    for args in [(1.0, 2.0), (2.0, 2.0), (0.0, 1.0, "magma")]:
        got = plots.colormap(x, *args)
        assert got.dtype == np.uint8 and got.shape == (6, 4)
        np.testing.assert_array_equal(got, before(x, *args))


def test_importing_the_plots_module_does_not_import_matplotlib():
    code = "import sys, gcdeform.analysis.plots; print('matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_mismatched_labels_are_an_error():
    with pytest.raises(ValueError, match="2 labels for 3 poses"):
        report_layout(labels(2), poses(3), None)
