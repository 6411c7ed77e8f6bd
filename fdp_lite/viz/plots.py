"""Plots with rerun: one recording (`rr.RecordingStream`) per figure, saved as build/plots/<name>.rrd.

    fig = plots.scalars("loss", {"train": losses})   # log a line per series over a "step" timeline
    fig.show()                                          # save the .rrd; in Jupyter, also draw it inline
    plots.log_scalar(fig, "loss/val", 0.3, step=100)    # stream one more point into a figure

A Figure remembers what was logged into it, so it can be saved or shown any number of times
(rerun's notebook viewer drains the stream it shows; a Figure replays its log into a fresh one).
Open a saved .rrd with the rerun viewer: `rerun build/plots/loss.rrd`.

In a notebook the viewer's code comes from rerun-notebook with no network, as
RERUN_NOTEBOOK_ASSET says (set it before fdp_lite.viz is imported):
- `serve-local` (the default here): the kernel serves the viewer's JS and wasm on localhost; a
  saved notebook holds only a small reference per plot, and a plot shows while its kernel runs.
- `inline`: every viewer embeds the whole viewer (~23 MB) in the notebook; it still shows after
  the kernel stops, at that cost in file size.
FDP_INLINE_PLOTS=0 makes show() only save and print the path, never draw the viewer (the course
runner's default: a viewer in an executed notebook has no kernel to serve it).
"""
import os
import re
import uuid
import weakref
from pathlib import Path

import numpy as np

# before rerun is imported: the viewer from the kernel on localhost (rerun's default is app.rerun.io)
os.environ.setdefault("RERUN_NOTEBOOK_ASSET", "serve-local")
VIEWER_ASSET = os.environ["RERUN_NOTEBOOK_ASSET"]
import rerun as rr  # noqa: E402
import rerun.blueprint as rrb  # noqa: E402

from ..paths import build_dir  # noqa: E402

TIMELINE = "step"

# A categorical palette (Tableau 10): series i gets PALETTE[i % 10].
PALETTE = [
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
    (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207),
]

# Viridis, sampled at 9 points; heatmaps interpolate between them.
_VIRIDIS = np.array([
    (68, 1, 84), (71, 44, 122), (59, 81, 139), (44, 113, 142), (33, 144, 141),
    (39, 173, 129), (92, 200, 99), (170, 220, 50), (253, 231, 37),
], dtype=np.float64)

_FIGURES = weakref.WeakValueDictionary()  # id(recording stream) -> the Figure that owns it


def new_figure(name):
    """A fresh rerun recording for one figure: application id `name`, its own recording id.

    Characters rerun does not allow in an application id (anything but letters, digits, '_'
    and '-') become '_'.
    """
    return rr.RecordingStream(application_id=_app_id(name), recording_id=uuid.uuid4())


def in_jupyter():
    """True inside a Jupyter kernel (an IPython shell run by IPKernelApp), False elsewhere."""
    try:
        from IPython import get_ipython
    except ImportError:
        return False
    shell = get_ipython()
    return shell is not None and "IPKernelApp" in getattr(shell, "config", {})


def inline_enabled():
    """Whether show() embeds the viewer in the notebook (FDP_INLINE_PLOTS, default "1")."""
    return os.environ.get("FDP_INLINE_PLOTS", "1").strip().lower() not in ("0", "false", "no", "off")


class Figure:
    """One rerun recording plus the record of what was logged into it.

    `.rec` is the stream to log into (through `.log`, `.columns` or `log_scalar`, so that the
    figure can replay it); `.save()` writes build/plots/<name>.rrd; `.show()` saves and, in a
    Jupyter kernel, draws the recording in the notebook.
    """

    def __init__(self, name, blueprint=None):
        self.name = _check_name(name)
        self.blueprint = blueprint
        self.path = None
        self._ops = []  # callables op(stream), replayed by save() and show()
        self.rec = self._new_stream()

    def _new_stream(self):
        rec = new_figure(self.name)
        _FIGURES[id(rec)] = self
        return rec

    def _apply(self, op):
        op(self.rec)
        self._ops.append(op)
        return self

    def log(self, entity, archetype, step=None, static=False):
        """Log one archetype at `entity`, at `step` on the step timeline (or static)."""

        def op(rec):
            if step is None:
                rec.reset_time()
            else:
                rec.set_time(TIMELINE, sequence=int(step))
            rec.log(entity, archetype, static=static)

        return self._apply(op)

    def log_scalar(self, name, value, step):
        """Stream one value into series `name` at `step` (what `fdp_lite.train.fit(figure=...)` calls)."""
        return log_scalar(self, name, value, step)

    def columns(self, entity, steps, columns):
        """Send many rows at once: `columns` (e.g. rr.Scalars.columns(...)) at the given steps."""
        steps = np.asarray(steps, dtype=np.int64)

        def op(rec):
            rec.send_columns(entity, indexes=[rr.TimeColumn(TIMELINE, sequence=steps)], columns=columns)

        return self._apply(op)

    def _replay(self, stream):
        for op in self._ops:
            op(stream)

    def save(self, path=None):
        """Write everything logged so far to `path` (default build/plots/<name>.rrd); return it."""
        path = Path(path) if path is not None else build_dir("plots") / f"{_slug(self.name).replace('/', '_')}.rrd"
        path.parent.mkdir(parents=True, exist_ok=True)
        out = rr.RecordingStream(application_id=_app_id(self.name), recording_id=self.rec.get_recording_id())
        out.save(path, default_blueprint=self.blueprint)
        self._replay(out)
        out.flush()
        out.disconnect()
        self.path = path
        return path

    def show(self, width=None, height=None):
        """Save the .rrd, then draw it in the notebook when running in a Jupyter kernel.

        The figure's stream becomes the shown one, so points logged afterwards (log_scalar)
        reach the live viewer. Display never breaks a run: on failure it prints why and the
        path. With FDP_INLINE_PLOTS=0, or outside Jupyter, only the path is printed.
        """
        path = self.save()
        if not (in_jupyter() and inline_enabled()):
            print(f"rerun recording: {path}  (open with: rerun {path})")
            return path
        try:
            _no_update_check_once()
            stream = self._new_stream()
            self._replay(stream)
            stream.notebook_show(width=width, height=height, blueprint=self.blueprint)
            self.rec = stream
        except Exception as exc:  # a viewer that cannot be drawn must not stop the notebook
            print(f"(could not draw the rerun viewer here: {type(exc).__name__}: {exc})")
            print(f"rerun recording: {path}  (open with: rerun {path})")
        return path

    def __repr__(self):
        return f"Figure({self.name!r}, {len(self._ops)} log calls, saved={str(self.path) if self.path else None})"


# rerun's web viewer asks api.github.com for its latest release when it starts, unless its stored
# app options (the page's localStorage, key "app") say not to: set them before the first viewer
NO_UPDATE_CHECK_JS = """try { const k = 'app', v = localStorage.getItem(k);
  if (v === null) localStorage.setItem(k, '(app_options:(check_for_updates_on_startup:false))');
  else if (v.includes('check_for_updates_on_startup:true'))
    localStorage.setItem(k, v.split('check_for_updates_on_startup:true').join('check_for_updates_on_startup:false'));
} catch (e) {}"""


_UPDATE_CHECK_OFF = False  # set once per kernel: the setting stays in the page's localStorage


def _no_update_check_once():
    """Before the first viewer of this kernel starts: no request to the network for updates."""
    global _UPDATE_CHECK_OFF
    if _UPDATE_CHECK_OFF:
        return
    from IPython.display import Javascript, display  # lazy: only inside a notebook

    display(Javascript(NO_UPDATE_CHECK_JS))
    _UPDATE_CHECK_OFF = True


def scalars(name, series, steps=None):
    """Line plot: `series` maps label -> 1D sequence, drawn over the "step" timeline.

    `steps` (optional) gives the step of each value: one sequence for all series, or a dict
    label -> sequence; by default 0, 1, 2, ...
    """
    if not isinstance(series, dict) or not series:
        raise ValueError(f"series: got {type(series).__name__}, expected a non-empty dict label -> 1D sequence")
    fig = Figure(name, blueprint=rrb.Blueprint(rrb.TimeSeriesView(origin="/", name=str(name)), collapse_panels=True))
    for i, (label, values) in enumerate(series.items()):
        values = _as_array(values, f"series[{label!r}]", ndim=1)
        s = steps.get(label) if isinstance(steps, dict) else steps
        s = np.arange(len(values)) if s is None else _as_array(s, f"steps for {label!r}", ndim=1)
        if len(s) != len(values):
            raise ValueError(f"steps for {label!r}: got {len(s)} steps, expected one per value ({len(values)})")
        entity = _slug(label)
        fig.log(entity, rr.SeriesLines(names=str(label), colors=[PALETTE[i % len(PALETTE)]]), static=True)
        fig.columns(entity, s, rr.Scalars.columns(scalars=values.astype(np.float64)))
    return fig


def log_scalar(rec, name, value, step):
    """Stream one value into series `name` of a figure at `step` (e.g. a loss from a training loop).

    `rec` is a Figure, or the `.rec` of one (then the figure keeps the value for save/show);
    a bare RecordingStream is logged into directly.
    """
    value = float(value)
    fig = rec if isinstance(rec, Figure) else _FIGURES.get(id(rec))
    if fig is None:
        if not isinstance(rec, rr.RecordingStream):
            raise ValueError(f"rec: got {type(rec).__name__}, expected a Figure or a rerun RecordingStream")
        rec.set_time(TIMELINE, sequence=int(step))
        rec.log(_slug(name), rr.Scalars(value))
        return rec
    return fig.log(_slug(name), rr.Scalars(value), step=step)


def points2d(name, clouds, radii=None):
    """Scatter plot: `clouds` maps label -> (N, 2) array; each cloud gets its own colour."""
    if not isinstance(clouds, dict) or not clouds:
        raise ValueError(f"clouds: got {type(clouds).__name__}, expected a non-empty dict label -> (N, 2) array")
    fig = _scatter_figure(name)
    arrays = {label: _as_array(xy, f"clouds[{label!r}]", ndim=2, cols=2) for label, xy in clouds.items()}
    radii = _default_radii(list(arrays.values())) if radii is None else radii
    for i, (label, xy) in enumerate(arrays.items()):
        fig.log(_slug(label), _points(xy, radii, PALETTE[i % len(PALETTE)]), static=True)
    return fig


def _whisker(x, interval):
    """The vertical line strip of `interval` (low, high) at x (the 2D view's y points down), or None
    when the interval is missing or open (a None end)."""
    if interval is None or None in interval:
        return None
    low, high = map(float, interval)
    return [(x, -low), (x, -high)]


def errorbars(name, points):
    """Scatter plot with interval bars: `points` maps label -> {"x", "y", optional "x_interval" and
    "y_interval" (low, high) or None, optional "radius"}; each point gets its own colour and shows its
    label, its bars drawn as lines through it."""
    if not isinstance(points, dict) or not points:
        raise ValueError(f"points: got {type(points).__name__}, expected a non-empty dict label -> {{x, y, ...}}")
    fig = _scatter_figure(name)
    span = max(1e-9, max(max(abs(p["x"]), abs(p["y"])) for p in points.values()))
    for i, (label, p) in enumerate(points.items()):
        if not all(np.isfinite([p["x"], p["y"]])):
            raise ValueError(f"points[{label!r}]: got x={p['x']!r}, y={p['y']!r}, expected finite numbers")
        colour = PALETTE[i % len(PALETTE)]
        strips = []
        if p.get("x_interval") and None not in p["x_interval"]:
            strips.append([(p["x_interval"][0], -p["y"]), (p["x_interval"][1], -p["y"])])
        whisker = _whisker(p["x"], p.get("y_interval"))
        if whisker:
            strips.append(whisker)
        path = _slug(label)
        fig.log(path, rr.Points2D([(p["x"], -p["y"])], radii=p.get("radius", 0.01 * span), colors=[colour],
                                  labels=[str(label)]), static=True)
        if strips:
            fig.log(f"{path}/interval", rr.LineStrips2D(strips, colors=[colour], radii=0.002 * span), static=True)
    return fig


def curves(name, lines, log_x=False, x_name="x"):
    """Lines with interval bars, for a measured quantity against a setting (success against the
    number of demonstrations, say): `lines` maps label -> a list of points {"x", "y", optional
    "y_interval" (low, high)}. x is drawn from 0 to 1 across all points (on a log scale with `log_x`),
    y as it is (success: 0 to 1); every point is labelled with its line, x and y, and every x value
    is written under the axis, named `x_name`."""
    placed = curve_layout(lines, log_x)
    fig = _scatter_figure(name)
    for i, (label, points) in enumerate(placed.items()):
        colour, path = PALETTE[i % len(PALETTE)], _slug(label)
        xy = [(p["px"], -p["y"]) for p in points]
        fig.log(path, rr.Points2D(xy, radii=0.012, colors=[colour],
                                  labels=[f"{label} {p['x']:g}: {p['y']:.2f}" for p in points]), static=True)
        if len(xy) > 1:
            fig.log(f"{path}/line", rr.LineStrips2D([xy], colors=[colour], radii=0.003), static=True)
        bars = [w for w in (_whisker(p["px"], p.get("y_interval")) for p in points) if w]
        if bars:
            fig.log(f"{path}/interval", rr.LineStrips2D(bars, colors=[colour], radii=0.002), static=True)
    ticks = sorted({(p["px"], p["x"]) for points in placed.values() for p in points})
    fig.log("axis", rr.Points2D([(px, 0.08) for px, _ in ticks], radii=0.004, colors=[(90, 90, 90)],
                                labels=[f"{x_name} {x:g}" for _, x in ticks]), static=True)
    return fig


def curve_layout(lines, log_x=False):
    """`curves`' points, each with "px": its x mapped to 0..1 over every point (log10 with `log_x`)."""
    if not isinstance(lines, dict) or not lines or not all(lines.values()):
        raise ValueError(f"lines: got {lines!r:.80}, expected a non-empty dict label -> non-empty list of points")
    for label, points in lines.items():
        for p in points:
            if not all(np.isfinite([p["x"], p["y"]])) or (log_x and p["x"] <= 0):
                raise ValueError(f"lines[{label!r}]: got x={p['x']!r}, y={p['y']!r}, expected finite numbers"
                                 + (" and x > 0 (log_x)" if log_x else ""))
    scale = np.log10 if log_x else np.asarray
    xs = [float(scale(p["x"])) for points in lines.values() for p in points]
    lo, span = min(xs), (max(xs) - min(xs)) or 1.0
    return {label: [{**p, "px": (float(scale(p["x"])) - lo) / span} for p in points] for label, points in lines.items()}


def _scatter_figure(name):
    return Figure(name, blueprint=rrb.Blueprint(rrb.Spatial2DView(origin="/", name=str(name)), collapse_panels=True))


def _default_radii(arrays):
    """Point radius about 1/200 of the span of the given (N, 2) arrays."""
    nonempty = any(len(a) for a in arrays)
    span = np.ptp(np.concatenate(arrays), axis=0).max() if nonempty else 1.0
    return 0.005 * (span if span > 0 else 1.0)


def _points(xy, radii, colour):
    # drawn with y negated: rerun's 2D view points y down, like an image; a plot points it up
    return rr.Points2D(xy * [1.0, -1.0], radii=radii, colors=[colour])


def heatmap(name, grid, extent=None):
    """A 2D array as a colour image (viridis: low = dark purple, high = yellow).

    grid[i, j] is row i, column j; with `extent` = (xmin, xmax, ymin, ymax) the rows are taken
    as increasing y and drawn bottom-up, as in a plot, and the extent is noted beside it.
    """
    grid = _as_array(grid, "grid", ndim=2)
    if extent is not None:
        extent = tuple(float(v) for v in extent)
        if len(extent) != 4:
            raise ValueError(f"extent: got {len(extent)} numbers, expected 4: (xmin, xmax, ymin, ymax)")
        grid = grid[::-1]
    finite = grid[np.isfinite(grid)]
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    fig = Figure(name, blueprint=rrb.Blueprint(
        rrb.Horizontal(rrb.Spatial2DView(origin="/image", name=str(name)),
                       rrb.TextDocumentView(origin="/info", name="scale"), column_shares=[4, 1]),
        collapse_panels=True))
    fig.log("image", rr.Image(colormap(grid, lo, hi), magnification_filter="Nearest"), static=True)
    note = f"value range: {lo:.4g} (dark purple) to {hi:.4g} (yellow)\nshape: {grid.shape[0]} x {grid.shape[1]}"
    if extent is not None:
        note += (f"\nx: {extent[0]:.4g} .. {extent[1]:.4g} (left to right)"
                 f"\ny: {extent[2]:.4g} .. {extent[3]:.4g} (bottom to top)")
    fig.log("info", rr.TextDocument(note), static=True)
    return fig


def bars(name, values, labels=None, intervals=None):
    """Bar chart of `values` (1D) in a 2D view: each bar is labelled on the chart with its name (from
    `labels`) and value, and `intervals` (one (low, high) or None per bar) are drawn as whiskers."""
    values = _as_array(values, "values", ndim=1)
    n = len(values)
    if labels is not None and len(labels) != n:
        raise ValueError(f"labels: got {len(labels)} labels, expected one per value ({n})")
    if intervals is not None and len(intervals) != n:
        raise ValueError(f"intervals: got {len(intervals)} intervals, expected one (low, high) or None per value ({n})")
    labels = [str(i) for i in range(n)] if labels is None else [str(x) for x in labels]
    whiskers = [(i, iv) for i, iv in enumerate(intervals or []) if _whisker(0, iv)]
    top = max([abs(float(v)) for v in values] + [abs(float(x)) for _, iv in whiskers for x in iv] + [1e-12])
    step = 0.3 * top  # bars 0.2 * top wide, so that the chart is about as tall as three bars are wide
    fig = _scatter_figure(name)
    centres = [(i * step, -v / 2) for i, v in enumerate(values)]  # y up: the 2D view's y axis points down
    fig.log("bars", rr.Boxes2D(centers=centres, half_sizes=[(0.1 * top, abs(v) / 2) for v in values],
                               colors=[PALETTE[i % len(PALETTE)] for i in range(n)]), static=True)
    # each bar's name and value, written just above it
    fig.log("names", rr.Points2D([(i * step, -max(v, 0.0) - 0.04 * top) for i, v in enumerate(values)],
                                 radii=0.001 * top, colors=[(60, 60, 60)],
                                 labels=[f"{lab}: {v:.3g}" for lab, v in zip(labels, values)]), static=True)
    if whiskers:
        fig.log("intervals", rr.LineStrips2D([_whisker(i * step, iv) for i, iv in whiskers],
                                             colors=[(40, 40, 40)], radii=0.004 * top), static=True)
    fig.log("axis", rr.LineStrips2D([[(-0.15 * top, 0.0), ((n - 1) * step + 0.15 * top, 0.0)]],
                                    colors=[(90, 90, 90)], radii=0.004 * top), static=True)
    return fig


def colormap(grid, lo=None, hi=None):
    """Map a 2D array to an (H, W, 3) uint8 viridis image; NaN/inf become black."""
    grid = np.asarray(grid, dtype=np.float64)
    lo = np.nanmin(grid) if lo is None else lo
    hi = np.nanmax(grid) if hi is None else hi
    t = (grid - lo) / (hi - lo) if hi > lo else np.zeros_like(grid)
    t = np.clip(np.nan_to_num(t, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0) * (len(_VIRIDIS) - 1)
    i = np.minimum(t.astype(int), len(_VIRIDIS) - 2)
    frac = (t - i)[..., None]
    rgb = _VIRIDIS[i] * (1 - frac) + _VIRIDIS[i + 1] * frac
    rgb[~np.isfinite(grid)] = 0
    return rgb.round().astype(np.uint8)


def _as_array(x, argname, ndim, cols=None):
    """x as a float array of the expected shape, or a ValueError naming argname, got and expected."""
    want = {1: "a 1D sequence (N,)", 2: f"an (N, {cols}) array" if cols else "a 2D array (H, W)"}[ndim]
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{argname}: got {type(x).__name__} that is not numeric ({exc}), expected {want}") from None
    if a.ndim != ndim or (cols is not None and a.shape[1] != cols):
        raise ValueError(f"{argname}: got an array of shape {a.shape}, expected {want}")
    return a


def _app_id(name):
    return re.sub(r"[^A-Za-z0-9_-]+", "_", str(name)).strip("_") or "figure"


def _check_name(name):
    if not isinstance(name, str) or not name.strip():
        raise ValueError(f"name: got {name!r}, expected a non-empty string")
    return name


def _slug(text):
    """A safe entity path / file name part: letters, digits, '_', '-', '.'; '/' kept as a separator."""
    parts = [re.sub(r"[^A-Za-z0-9_.-]+", "_", p).strip("_") or "_" for p in str(text).split("/")]
    return "/".join(parts)


def smooth(values, width):
    """Moving average of `width` consecutive values, each placed at its window's last step.

    Returns (steps, means), two arrays of len(values) - width + 1, ready for
    `scalars(name, {label: means}, steps={label: steps})`. `width` is clamped to [1, len(values)].
    """
    values = _as_array(values, "values", ndim=1)
    if len(values) == 0:
        raise ValueError("values: got an empty sequence, expected at least one value")
    if isinstance(width, bool) or not isinstance(width, (int, np.integer)):
        raise ValueError(f"width: got {width!r}, expected an integer (clamped to [1, len(values)])")
    width = max(1, min(int(width), len(values)))
    means = np.convolve(values, np.ones(width) / width, mode="valid")
    return np.arange(width - 1, len(values)), means


def panels(groups, dx=1.6, dy=1.6):
    """Point clouds laid out side by side in a grid, for one `points2d` figure.

    `groups` maps label -> a list (or tuple) of (N, 2) clouds, one per row; a single array or
    tensor is one row, and None leaves a cell empty. Label j's clouds form column j: row i is
    shifted by (j·dx, -i·dy), so rows go down the picture. Returns label -> one (M, 2) array of
    all its shifted clouds:

        plots.points2d("samples", plots.panels({"exact": [a, b], "model": [c, d]}, dx=1.5)).show()
    """
    if not isinstance(groups, dict) or not groups:
        raise ValueError(f"groups: got {type(groups).__name__}, "
                         "expected a non-empty dict label -> list of (N, 2) clouds")
    for name, v in (("dx", dx), ("dy", dy)):
        if isinstance(v, bool) or not isinstance(v, (int, float, np.number)) or not np.isfinite(v) or v <= 0:
            raise ValueError(f"{name}: got {v!r}, expected a positive number")
    out = {}
    for j, (label, rows) in enumerate(groups.items()):
        rows = list(rows) if isinstance(rows, (list, tuple)) else [rows]
        if not rows:
            raise ValueError(f"groups[{label!r}]: got an empty list, expected at least one (N, 2) cloud")
        shifted = [_as_array(xy, f"groups[{label!r}][{i}]", ndim=2, cols=2) + [j * dx, -i * dy]
                   for i, xy in enumerate(rows) if xy is not None]
        out[label] = np.concatenate(shifted) if shifted else np.zeros((0, 2))
    return out


def points2d_frames(name, frames, steps=None, label="samples", reference=None, radii=None):
    """An animated scatter plot: cloud `frames[i]` ((N, 2), e.g. a sample cloud after i reverse
    diffusion steps) is logged at `steps[i]` on the "step" timeline (default 0, 1, 2, ...), so that
    scrubbing or playing the timeline animates it. `reference` (optional, (M, 2), e.g. the data)
    is drawn static, in grey, behind every frame.

        plots.points2d_frames("reverse", [x_T, ..., x_0], reference=data).show()
    """
    if not hasattr(frames, "__len__") or len(frames) == 0:   # a list of clouds, or an (F, N, 2) array
        raise ValueError(f"frames: got {'an empty sequence' if hasattr(frames, '__len__') else type(frames).__name__}, "
                         "expected a non-empty list of (N, 2) clouds, one per step")
    arrays = [_as_array(xy, f"frames[{i}]", ndim=2, cols=2) for i, xy in enumerate(frames)]
    steps = np.arange(len(arrays)) if steps is None else np.asarray(steps)
    if steps.ndim != 1 or len(steps) != len(arrays):
        raise ValueError(f"steps: got {steps.size} steps, expected one per frame ({len(arrays)})")
    if not np.issubdtype(steps.dtype, np.integer) or (np.diff(steps) <= 0).any():
        raise ValueError(f"steps: got {steps.tolist()[:6]}..., expected strictly increasing integers")
    fig = _scatter_figure(name)
    ref = None if reference is None else _as_array(reference, "reference", ndim=2, cols=2)
    if radii is None:  # sized by the final (or reference) cloud
        radii = _default_radii([ref if ref is not None and len(ref) else arrays[-1]])
    if ref is not None:
        fig.log("reference", _points(ref, radii, PALETTE[7]), static=True)
    entity = _slug(label)
    for s, xy in zip(steps, arrays):
        fig.log(entity, _points(xy, radii, PALETTE[0]), step=int(s))
    return fig
