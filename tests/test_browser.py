"""The course in JupyterLab, in a real browser (issue 11): Playwright drives the system Chromium.

One `jupyter lab` (127.0.0.1, random token, temporary runtime/config/settings/workspaces, news
and update checks off) serves a copy of notebook 04, the one with every kind of output the course
shows (a meshcat scene, two rerun viewers, progress bars). It is opened in a browser context of its
own, run through the UI (`notebook:run-all-cells`) at FDP_BUDGET=fast, and checked as a learner
would see it: no error output, the meshcat scene's WebGL canvas drawn with the colours of what the
notebook puts in it, every rerun viewer at a usable size drawing its own recording (the colours of
its series, which rerun's welcome or empty screen does not have), no request to a host other than
this machine, and its kernel shut down with everything it started; the server shuts down at the
end. Notebook 00's exported page, opened from disk, draws its meshcat scene offline.
Screenshots of every scene and viewer land in build/screenshots/ for a person to look at (and of the
whole notebook with FDP_PAGE_SCREENSHOTS=1).
"""
import json
import os
import re
import shutil
import time
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from browser_helpers import (
    CHROMIUM_ARGS,
    JS_RUN_ALL,
    JS_STATE,
    LabServer,
    changed_share,
    chromium_binary,
    colour_pixels,
    decode_png,
    error_outputs,
    is_local,
    save_png,
    shaded_pixels,
)

try:
    from playwright.sync_api import Error as PlaywrightError
    from playwright.sync_api import sync_playwright
except ImportError:  # the test skips below
    sync_playwright = None

REPO = Path(__file__).resolve().parent.parent
CHROMIUM = chromium_binary()
pytestmark = [
    pytest.mark.skipif(sync_playwright is None, reason="playwright is not installed (pip install playwright)"),
    pytest.mark.skipif(CHROMIUM is None, reason="no chromium or chromium-browser on PATH "
                                                "(.ci/run installs Debian's chromium with apt)"),
]

VIEWPORT = {"width": 1280, "height": 900}  # a laptop screen, JupyterLab's file browser open
KERNEL_TIMEOUT_S = 60      # page load until the kernel is idle
RUN_TIMEOUT_S = 150        # run-all until the last cell is done (here 30-45 s for 04)
RENDER_TIMEOUT_S = 40      # a viewer's wasm / a scene's WebGL until they have drawn
MIN_VIEWER_CSS_PX = (400, 250)  # a rerun viewer smaller than this is no use to read a plot in
# share of a canvas's pixels that must differ from a blank page: a meshcat scene fills its frame
# with sky; rerun's light theme is white around thin plot lines
MIN_CHANGED = {"meshcat": 0.3, "rerun": 0.01}
MIN_SERIES_PX = 40         # pixels of a series' colour in a viewer (a legend dot alone has ~50)

# colours (RGB 0-255) of what each notebook draws, read off its cells
PALETTE = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
           (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]  # plots.PALETTE


def rgb(*c):
    return tuple(round(255 * x) for x in c)


def hue_of(colour):
    """Pixels of a lit 3D object of that colour (same hue, in light or shade)."""
    return lambda img: shaded_pixels(img, colour)


# the arm scene's signature colours, as tests/test_render.py counts them in an exported replay
def brick_red(img):
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return int(((r > 150) & (g < 90) & (b < 90)).sum())


def brick_blue(img):
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return int(((b > 140) & (r < 50) & (g < 50)).sum())


def arm_grey(img):  # the arm's dark links (meshcat's dark sky is blue-tinted, not grey)
    return int(((img.max(-1) < 60) & (np.abs(img[..., 0] - img[..., 2]) < 12)).sum())


@dataclass
class Expect:
    scenes: list   # meshcat scenes in output order: {label: (pixel counter, min pixels)}
    # rerun viewers in output order: (what it plots, palette indices of its series, which must show,
    # palette indices of another viewer's series, which must not: each shows its own recording)
    viewers: list


# notebook 00's MJCF cell: the ball (rgba 0.9 0.3 0.2, its trajectory line too), in its exported page
RED_BALL = (hue_of(rgb(0.9, 0.3, 0.2)), 30)

EXPECT = {
    "04_arm_tasks_and_demos": Expect(
        # replay_html of two cube-red episodes: red brick and pad, blue brick, the Jaco's dark links
        scenes=[{"red brick / pad": (brick_red, 30), "blue brick": (brick_blue, 30), "dark grey arm": (arm_grey, 500)}],
        # plots.points2d: cube-red and reach, two modes each -> PALETTE[0..3];
        # plots.scalars: place-low's wrist joint in up to 8 episodes -> PALETTE[0..7]; its 5th series
        # (PALETTE[4], purple) is one the first viewer does not have
        viewers=[("04 pinch-site paths from above (points2d)", [0, 1, 2, 3], [4]),
                 ("04 place-low wrist joint (scalars)", [0, 1, 4], [])]),
}


# ------------------------------------------------------------------ fixtures


@dataclass
class Lab:
    server: LabServer
    browser: object
    shots: Path  # build/screenshots


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """One JupyterLab and one Chromium for the module; both closed at the end, even on failure."""
    from fdp_lite.paths import build_dir

    t0 = time.perf_counter()
    tmp = tmp_path_factory.mktemp("lab")
    root = tmp / "root"
    root.mkdir()
    for name in EXPECT:  # copies: the repo's notebooks are never run, changed or saved
        shutil.copy(REPO / "notebooks" / f"{name}.ipynb", root / f"{name}.ipynb")
    env = {
        "FDP_BUDGET": "fast",
        "MUJOCO_GL": "egl",
        "FDP_INLINE_PLOTS": "1",  # tests/conftest.py turns inline plots off for the other tests
        "RERUN_NOTEBOOK_ASSET": None,  # unset: the course's default (serve-local, from fdp_lite.viz.plots)
        "FDP_BUILD_DIR": str(tmp / "build"),  # what the notebooks write stays out of the repo's build/
    }
    server = LabServer(root, tmp / "state", env=env)
    pw = browser = None
    try:
        pw = sync_playwright().start()
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        print(f"\njupyter lab and chromium started in {time.perf_counter() - t0:.1f} s")
        yield Lab(server, browser, build_dir("screenshots"))
    finally:
        if browser is not None:
            browser.close()
        if pw is not None:
            pw.stop()
        server.stop()
        print(f"\ntest_browser: {time.perf_counter() - t0:.1f} s in all")


@dataclass
class Run:
    name: str
    state: dict = None
    run_all: str = ""
    requests: list = field(default_factory=list)
    scenes: list = field(default_factory=list)   # per meshcat iframe: what was measured
    viewers: list = field(default_factory=list)  # per rerun viewer: what was measured
    console_errors: list = field(default_factory=list)
    kernel_left: list = field(default_factory=list)
    kernel_ids: list = field(default_factory=list)   # the kernel it started
    kernel_pids: list = field(default_factory=list)  # that kernel's process
    times: dict = field(default_factory=dict)


@dataclass
class Opened:
    """A notebook's page, its kernel idle and run-all started."""
    run: Run
    context: object
    page: object = None
    started: float = 0.0  # perf_counter() when run-all was started


def open_and_run_all(lab, name):
    """Open one notebook's copy in a browser context of its own, wait for its kernel, start run-all."""
    r = Run(name)
    ids, children = lab.server.kernels()
    t = time.perf_counter()
    context = lab.browser.new_context(viewport=VIEWPORT, device_scale_factor=1)
    opened = Opened(r, context)
    try:
        context.on("request", lambda req: r.requests.append(req.url))
        page = opened.page = context.new_page()
        page.on("websocket", lambda ws: r.requests.append(ws.url))
        page.on("worker", lambda w: r.requests.append(w.url))
        page.on("console", lambda m: r.console_errors.append(m.text[:300]) if m.type == "error" else None)
        page.goto(lab.server.lab_url(f"{name}.ipynb", workspace=f"test-{name}"))
        kernel_idle = f"() => {{ const s = ({JS_STATE})(false); return s && s.ready && s.kernel === 'idle'; }}"
        page.wait_for_function(kernel_idle, timeout=KERNEL_TIMEOUT_S * 1000, polling=250)
        r.times["open + kernel"] = time.perf_counter() - t
        page.evaluate(JS_RUN_ALL)
        opened.started = time.perf_counter()
    finally:  # the kernel it started: the one new since
        now_ids, now_children = lab.server.kernels()
        r.kernel_ids = sorted(now_ids - ids)
        r.kernel_pids = sorted(set(now_children) - set(children))
        if not opened.started:  # the page did not get as far as run-all: closed here
            close(lab, opened)
    return opened


def finish(lab, opened):
    """Wait for run-all to finish, measure what the page shows, close it and shut its kernel down."""
    r, page = opened.run, opened.page
    try:
        r.state, r.run_all = wait_for_run(page, RUN_TIMEOUT_S - (time.perf_counter() - opened.started))
        r.times["run all"] = time.perf_counter() - opened.started
        t = time.perf_counter()
        r.scenes = measure_scenes(page, lab.shots, r.name, EXPECT[r.name])
        r.times["meshcat"] = time.perf_counter() - t
        t = time.perf_counter()
        r.viewers = measure_viewers(page, lab.shots, r.name, EXPECT[r.name])
        r.times["rerun"] = time.perf_counter() - t
        if os.environ.get("FDP_PAGE_SCREENSHOTS") == "1":  # the whole notebook in one image: 5-10 s each
            t = time.perf_counter()
            whole_page_screenshot(page, lab.shots / f"{r.name}.png")
            r.times["screenshot"] = time.perf_counter() - t
    finally:
        close(lab, opened)
    return r


def close(lab, opened):
    r, t = opened.run, time.perf_counter()
    opened.context.close()
    if len(r.kernel_ids) == 1 and len(r.kernel_pids) == 1:
        r.kernel_left = lab.server.shutdown_kernel(r.kernel_ids[0], r.kernel_pids[0])
    else:  # not the one kernel expected: the kernel test names what was found
        r.kernel_left = [f"kernels started: ids {r.kernel_ids}, processes {r.kernel_pids}"]
    r.times["kernel shutdown"] = time.perf_counter() - t
    print(f"\n{r.name}: " + ", ".join(f"{k} {v:.1f} s" for k, v in r.times.items()))


@pytest.fixture(scope="module")
def runs(lab):
    """Every notebook of EXPECT opened, run through the UI and measured, its kernel shut down at the end;
    name -> Run, or the exception its run raised (its tests raise it)."""
    done = {}
    for name in EXPECT:
        try:
            done[name] = finish(lab, open_and_run_all(lab, name))
        except Exception as e:  # reported by that notebook's tests
            done[name] = e
    return done


@pytest.fixture(scope="module", params=list(EXPECT))
def run(request, runs):
    """One notebook's run (see `runs`)."""
    r = runs[request.param]
    if isinstance(r, Exception):
        raise r
    return r


def wait_for_run(page, timeout):
    """Poll the notebook model until run-all has finished and no cell is queued or running."""
    deadline = time.monotonic() + timeout
    while True:
        state = page.evaluate(JS_STATE, False)
        done = page.evaluate("() => window.__fdpRunAll")
        busy = [c["index"] for c in state["cells"] if c["running"]]
        if done != "pending" and not busy and state["kernel"] == "idle":
            return page.evaluate(JS_STATE, True), done
        if time.monotonic() > deadline:
            return page.evaluate(JS_STATE, True), f"timed out after {timeout} s (cells still running: {busy})"
        time.sleep(0.5)


def panel_id(page):
    """The DOM id of the notebook panel in front (selectors are scoped to it)."""
    return page.evaluate("() => window.jupyterapp.shell.currentWidget.id")


def measure_scenes(page, shots, name, expect):
    """Each iframe in an output: whether its page holds a WebGL canvas, and its screenshot's
    changed share and colour counts (polled until the expected colours show, or time is up)."""
    found = []
    frames = page.locator(f"#{panel_id(page)} .jp-OutputArea iframe")
    for k in range(frames.count()):
        el = frames.nth(k)
        scroll_to(page, el)
        t0 = time.monotonic()
        deadline = t0 + RENDER_TIMEOUT_S
        want = expect.scenes[k] if k < len(expect.scenes) else {}
        polls = []
        while True:
            frame = el.element_handle().content_frame()
            gl = None
            if frame is not None:
                try:
                    gl = frame.evaluate("""() => { const c = document.querySelector('canvas');
                        return c ? {width: c.width, height: c.height,
                                    webgl: !!(c.getContext('webgl2') || c.getContext('webgl'))} : null; }""")
                except PlaywrightError:
                    gl = None
            png = shot(page, el)
            img = decode_png(png)
            colours = {label: count(img) for label, (count, _) in want.items()}
            polls.append((round(time.monotonic() - t0, 1), bool(gl), round(changed_share(img), 2), colours))
            ok = (gl and changed_share(img) > MIN_CHANGED["meshcat"]  # what the tests check, drawn in full
                  and all(colours[label] >= n for label, (_, n) in want.items()))
            if ok or time.monotonic() > deadline:
                break
            time.sleep(0.5)
        save_png(png, shots / f"{name}_meshcat_{k}.png")
        box = el.bounding_box()
        found.append({"canvas": gl, "changed": changed_share(img), "colours": colours, "polls": polls,
                      "want": {label: n for label, (_, n) in want.items()},
                      "box": (box["width"], box["height"]), "src": el.get_attribute("src"),
                      "srcdoc": el.get_attribute("srcdoc") is not None})
    return found


def measure_viewers(page, shots, name, expect):
    """Each rerun viewer's canvas: its CSS box, and its screenshot's changed share and the pixel
    counts of its series' colours (polled while the wasm loads and the recording arrives)."""
    found = []
    canvases = page.locator(f"#{panel_id(page)} .jp-OutputArea .rerun_notebook canvas")
    for k in range(canvases.count()):
        el = canvases.nth(k)
        scroll_to(page, el)
        want = expect.viewers[k][1] if k < len(expect.viewers) else []
        deadline = time.monotonic() + RENDER_TIMEOUT_S
        while True:
            loading = el.evaluate("c => !!c.parentElement.querySelector('.rerun-progress-bar')")
            png = shot(page, el)
            img = decode_png(png)
            colours = {i: colour_pixels(img, PALETTE[i]) for i in range(len(PALETTE))}
            ok = (not loading and changed_share(img) > MIN_CHANGED["rerun"]
                  and all(colours[i] >= MIN_SERIES_PX for i in want))
            if ok or time.monotonic() > deadline:
                break
            time.sleep(0.5)
        save_png(png, shots / f"{name}_rerun_{k}.png")
        box = el.bounding_box()
        container = el.evaluate("""c => {
            const w = c.closest('.rerun_notebook'), o = c.closest('.jp-OutputArea-output');
            const b = e => { const r = e.getBoundingClientRect(); return [Math.round(r.width), Math.round(r.height)]; };
            return {widget: b(w), output: b(o), style: w.getAttribute('style')}; }""")
        found.append({"box": (box["width"], box["height"]), "changed": changed_share(img), "loading": loading,
                      "colours": colours, "want": want, "container": container})
    return found


def scroll_to(page, el, timeout=10.0):
    """Scroll the notebook until `el` sits inside the viewport, laid out. JupyterLab skips the
    layout of cells off screen (content-visibility: auto) and sizes them by estimate, so the
    first scroll can land short of the element: scroll again until it stays put."""
    deadline = time.monotonic() + timeout
    while True:
        el.evaluate("e => e.scrollIntoView({block: 'center', inline: 'nearest'})")
        page.wait_for_timeout(250)
        box = el.bounding_box()
        inside = box and box["width"] > 0 and box["height"] > 0 and (
            box["y"] >= 0 and box["y"] + box["height"] <= VIEWPORT["height"]
            or box["y"] <= 0 <= VIEWPORT["height"] <= box["y"] + box["height"])
        if inside or time.monotonic() > deadline:
            return box


def shot(page, el):
    """A screenshot of `el` as it shows in the viewport (scrolled there first)."""
    box = scroll_to(page, el)
    if not box or box["width"] <= 0 or box["height"] <= 0:
        raise AssertionError(f"element {el} has no box on the page: {box}")
    return page.screenshot(clip=box)


def whole_page_screenshot(page, path, chunk_height=3000):
    """The whole notebook in one image, under its tab and toolbar: the viewport made taller for
    a moment, the notebook scrolled through from the top, the pieces stacked."""
    import cv2

    js_geometry = """(top) => { const n = window.jupyterapp.shell.currentWidget.content;
        const outer = n.node.querySelector('.jp-WindowedPanel-outer') || n.node;
        if (top !== null) outer.scrollTop = top;
        const o = outer.getBoundingClientRect(), last = n.widgets[n.widgets.length - 1].node.getBoundingClientRect();
        return {x: o.x, y: o.y, width: o.width, height: outer.clientHeight, scroll: outer.scrollTop,
                end: last.bottom - o.y + outer.scrollTop + 16}; }"""
    page.set_viewport_size({"width": VIEWPORT["width"], "height": chunk_height})
    try:
        g = page.evaluate(js_geometry, 0)
        page.wait_for_timeout(500)
        g = page.evaluate(js_geometry, None)
        full = decode_png(page.screenshot())
        x0, x1, y0 = int(g["x"]), int(g["x"] + g["width"]), int(g["y"])
        pieces, covered = [full[:y0, x0:x1]], 0  # the notebook's tab and toolbar
        while True:
            shot_png = page.screenshot(clip={"x": g["x"], "y": g["y"], "width": g["width"], "height": g["height"]})
            img = decode_png(shot_png)
            start = covered - int(g["scroll"])  # rows of this piece already in the image
            rows = min(img.shape[0], int(g["end"] - g["scroll"]))
            if rows > start:
                pieces.append(img[start:rows])
                covered = int(g["scroll"]) + rows
            if covered >= g["end"] - 1:
                break
            before = g["scroll"]
            page.evaluate(js_geometry, before + g["height"])
            page.wait_for_timeout(250)
            g = page.evaluate(js_geometry, None)  # cells laid out for the first time may move the end
            if g["scroll"] <= before:
                break
        stacked = np.concatenate(pieces, axis=0).astype(np.uint8)[..., ::-1]
        save_png(cv2.imencode(".png", stacked)[1].tobytes(), path)
    finally:
        page.set_viewport_size(VIEWPORT)


# ------------------------------------------------------------------ the checks


def console_note(run, n=8):
    """The page's console errors, for a failure message."""
    errors = list(dict.fromkeys(run.console_errors))[:n]
    return ("\npage console errors:\n  " + "\n  ".join(errors)) if errors else ""


def test_every_cell_ran_without_an_error(run):
    assert run.run_all.startswith("done"), f"{run.name}: run-all {run.run_all}"
    errors = error_outputs(run.state)
    assert not errors, f"{run.name}: error outputs:\n" + "\n".join(errors)
    not_run = [f"cell {c['index']} ({c['source'][:50]!r})" for c in run.state["cells"] if c["execution_count"] is None]
    assert not not_run, f"{run.name}: cells that never ran: {not_run}"


def test_meshcat_scene_renders_with_the_colours_it_draws(run):
    expect = EXPECT[run.name]
    print(f"\n{run.name} meshcat: " + json.dumps([{k: v for k, v in s.items() if k != 'want'} for s in run.scenes]))
    assert len(run.scenes) == len(expect.scenes), (
        f"{run.name}: {len(run.scenes)} meshcat iframes in the outputs, expected {len(expect.scenes)}")
    for k, scene in enumerate(run.scenes):
        where = f"{run.name}: meshcat scene {k} (iframe src={scene['src']!r}, srcdoc={scene['srcdoc']})"
        assert scene["canvas"] and scene["canvas"]["webgl"], (
            f"{where}: its page holds no WebGL canvas (a blank frame: a relative src that does not resolve "
            f"from where the notebook is opened?); screenshot {run.name}_meshcat_{k}.png")
        assert scene["changed"] > MIN_CHANGED["meshcat"], (
            f"{where}: only {scene['changed']:.1%} of pixels differ from blank")
        missing = {label: f"{scene['colours'][label]} px < {n}" for label, n in scene["want"].items()
                   if scene["colours"][label] < n}
        assert not missing, f"{where}: colours of what the notebook draws are missing: {missing}" + console_note(run)


def test_every_rerun_viewer_shows_its_own_recording_at_a_usable_size(run):
    expect = EXPECT[run.name]
    print(f"\n{run.name} rerun: " + json.dumps(
        [{**v, "colours": {i: n for i, n in v["colours"].items() if n}} for v in run.viewers]))
    assert len(run.viewers) == len(expect.viewers), (
        f"{run.name}: {len(run.viewers)} rerun viewers in the outputs, expected {len(expect.viewers)}")
    problems = []
    for k, (v, (what, want, foreign)) in enumerate(zip(run.viewers, expect.viewers)):
        where = f"viewer {k} ({what}; screenshot {run.name}_rerun_{k}.png)"
        w, h = v["box"]
        if w < MIN_VIEWER_CSS_PX[0] or h < MIN_VIEWER_CSS_PX[1]:
            problems.append(f"{where}: {w:.0f}x{h:.0f} CSS px, smaller than {MIN_VIEWER_CSS_PX[0]}x"
                            f"{MIN_VIEWER_CSS_PX[1]} (widget box {v['container']['widget']}, output box "
                            f"{v['container']['output']}, style {v['container']['style']!r})")
        if v["loading"]:
            problems.append(f"{where}: still loading rerun's wasm after {RENDER_TIMEOUT_S} s")
        if v["changed"] <= MIN_CHANGED["rerun"]:
            problems.append(f"{where}: only {v['changed']:.1%} of pixels differ from blank")
        missing = {f"PALETTE[{i}] {PALETTE[i]}": v["colours"][i] for i in want if v["colours"][i] < MIN_SERIES_PX}
        if missing:
            problems.append(f"{where}: its series' colours do not show (px: {missing}): "
                            "rerun's welcome / empty screen instead of the recording?")
        shown = {f"PALETTE[{i}] {PALETTE[i]}": v["colours"][i] for i in foreign if v["colours"][i] >= MIN_SERIES_PX}
        if shown:
            problems.append(f"{where}: shows colours of another figure's series (px: {shown}): not its own recording")
    assert not problems, f"{run.name}:\n" + "\n".join(problems) + console_note(run)


# where requests to outside hosts come from, to name the cause in a failure
KNOWN_OUTSIDE = {
    "api.github.com/repos/rerun-io/rerun/releases": (
        "rerun's web viewer asks GitHub for its latest release when it starts: its setting 'Check for updates "
        "on startup' (app_options.check_for_updates_on_startup, kept in the page's localStorage under 'app'); "
        "rerun-notebook passes the viewer no option to turn it off; storing "
        "(app_options:(check_for_updates_on_startup:false)) there before a viewer starts does"),
    "app.rerun.io": "rerun-notebook's default asset URL: RERUN_NOTEBOOK_ASSET was not set before rerun was imported",
    "jupyterlab.github.io": "JupyterLab's news feed (LabApp.news_url, the notification setting fetchNews)",
    "pypi.org": "JupyterLab's update check or extension manager",
}


def test_no_request_leaves_the_machine(run):
    outside = sorted({u for u in run.requests if not is_local(u)})
    assert run.requests, "no request was recorded at all"
    lines = [u + "".join(f"\n    <- {why}" for key, why in KNOWN_OUTSIDE.items() if key in u) for u in outside]
    assert not outside, (f"{run.name}: the page contacted hosts other than 127.0.0.1/localhost "
                         f"({len(run.requests)} requests in all):\n" + "\n".join(lines))


def test_kernel_shuts_down_with_everything_it_started(run):
    assert run.kernel_ids, f"{run.name}: no kernel was running to shut down"
    assert not run.kernel_left, f"{run.name}: processes left after the kernel shut down: {run.kernel_left}"


def test_news_and_update_checks_are_off(lab):
    """What the server and the page read (JupyterLab 4): news disabled in the page config and by the
    user setting, no news fetched, the update check a no-op."""
    page = urllib.request.urlopen(f"{lab.server.url}/lab?token={lab.server.token}", timeout=10).read().decode()
    config = json.loads(re.search(r'<script id="jupyter-config-data" type="application/json">(.*?)</script>',
                                  page, re.S).group(1))
    assert config["news"] == {"disabled": True}, config["news"]
    settings = lab.server.api("GET", "/lab/api/settings/@jupyterlab/apputils-extension:notification")["settings"]
    assert settings["fetchNews"] == "false" and settings["checkForUpdates"] is False, settings
    assert lab.server.api("GET", "/lab/api/news") == {"news": []}
    assert lab.server.api("GET", "/lab/api/update") == {"notification": None}


def test_server_shuts_down_cleanly(lab):
    """Last: POST /api/shutdown; the server exits by itself and leaves no process behind."""
    seen = dict(lab.server.note_children())
    clean, leftovers = lab.server.stop()
    print(f"\nserver exit code {lab.server.proc.returncode}; processes it had started: {len(seen)}")
    assert clean, f"jupyter lab did not exit cleanly (code {lab.server.proc.returncode}):\n{lab.server.log_tail()}"
    assert not leftovers, f"processes left after the server shut down: {leftovers}"


@pytest.mark.notebook_run("00_tools_tour")
def test_an_exported_page_shows_its_meshcat_scene_offline(lab, tmp_path, notebook_runs):
    """`python -m fdp_lite course` exports each executed notebook to build/html/: notebook 00's page,
    opened from disk, draws its meshcat scene (WebGL, the ball's red) and asks nothing of the network.
    The page is exported from notebook 00's committed run of the session (tests/notebook_runs.py)."""
    from fdp_lite.course import export_html

    run = notebook_runs.get("00_tools_tour").committed
    assert run.result["status"] == "ok", run.result["error"]
    page_path = export_html(run.executed, tmp_path)
    context = lab.browser.new_context(viewport=VIEWPORT, device_scale_factor=1)
    requests = []
    context.on("request", lambda req: requests.append(req.url))
    try:
        page = context.new_page()
        page.goto(page_path.as_uri())
        frames = page.locator("iframe")
        assert frames.count() >= 1, "the exported page holds no meshcat iframe"
        el = frames.first
        el.scroll_into_view_if_needed()
        count, need = RED_BALL
        deadline = time.monotonic() + RENDER_TIMEOUT_S
        while True:
            png = el.screenshot()
            img = decode_png(png)
            if (changed_share(img) > MIN_CHANGED["meshcat"] and count(img) >= need) or time.monotonic() > deadline:
                break
            time.sleep(0.5)
        save_png(png, lab.shots / "00_tools_tour_exported_meshcat.png")
    finally:
        context.close()
    assert changed_share(img) > MIN_CHANGED["meshcat"], f"the scene is blank: {changed_share(img):.1%} changed"
    assert count(img) >= need, f"no red ball in the exported scene ({count(img)} px)"
    outside = [u for u in requests if not u.startswith(("file:", "data:", "blob:", "about:"))]
    assert not outside, f"the exported page asked the network for: {outside[:5]}"


@pytest.mark.notebook_run("00_tools_tour")
def test_the_rendered_course_opens_its_pages_and_plots_offline(lab, tmp_path, notebook_runs):
    """The rendered course as `python -m fdp_lite course` writes it (build/html/index.html, the
    exported pages, one local copy of rerun's viewer in build/html/viewer/ and the saved .rrd files in
    build/plots/), served from the build folder: the index links notebook 00's page, which holds its
    meshcat scene, and a plot, which the local viewer draws; nothing is asked of the network."""
    import functools
    import http.server
    import threading

    from fdp_lite.course import export_html, write_index
    from fdp_lite.viz import plots

    run = notebook_runs.get("00_tools_tour").committed
    assert run.result["status"] == "ok", run.result["error"]
    html_dir = tmp_path / "html"
    html_dir.mkdir()
    page_path = export_html(run.executed, html_dir)
    plots.scalars("00 course check", {"height (m)": [1.0, 0.8, 0.3, 0.0]}).save(tmp_path / "plots" / "00_check.rrd")
    index = write_index([{"notebook": "00_tools_tour", "seconds": 30.0, "status": "ok", "html": str(page_path)}],
                        "course", html_dir)
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(tmp_path))
    handler.log_message = lambda *a: None
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    base = f"http://127.0.0.1:{server.server_address[1]}"
    context = lab.browser.new_context(viewport=VIEWPORT, device_scale_factor=1)
    requests = []
    context.on("request", lambda req: requests.append(req.url))
    try:
        page = context.new_page()
        page.goto(f"{base}/html/{index.name}")
        page.click(f'a[href="{page_path.name}"]')
        page.wait_for_load_state()
        assert page.locator("iframe").count() >= 1, "notebook 00's page holds no meshcat scene"
        page.go_back()
        page.click('a[href^="viewer/index.html?url="]')
        canvas = page.locator("canvas").first
        canvas.wait_for(timeout=RENDER_TIMEOUT_S * 1000)
        series = np.array(plots.PALETTE[0])  # the plotted line's colour, and its legend's dot
        deadline = time.monotonic() + RENDER_TIMEOUT_S
        while True:
            png = page.screenshot()
            drawn = int(np.all(np.abs(decode_png(png).astype(int) - series) < 40, axis=-1).sum())
            if drawn >= 300 or time.monotonic() > deadline:
                break
            time.sleep(0.5)
        save_png(png, lab.shots / "course_index_plot.png")
    finally:
        context.close()
        server.shutdown()
    assert drawn >= 300, f"the local viewer drew no line of the plot's colour ({drawn} px)"
    outside = sorted({u for u in requests if not is_local(u) and not u.startswith(("data:", "blob:"))})
    assert not outside, f"the rendered course asked the network for: {outside[:5]}"
