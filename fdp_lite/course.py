"""Run the course: execute every notebook in order into build/notebooks/, export each to a
self-contained HTML page in build/html/ (meshcat scenes inline), then print a summary.

Each notebook runs in a fresh kernel with FDP_BUDGET (its step counts) and FDP_NOTEBOOK (its
name, under which it records a headline number) set. A failing notebook (a cell that raises or
times out, or a kernel that dies) is reported with the cell that failed, the other notebooks still
run, and the run exits non-zero.
"""
import json
import os
import re
import sys
import time
from pathlib import Path

import nbformat
from nbclient import NotebookClient
from nbclient.exceptions import CellExecutionError, CellTimeoutError, DeadKernelError
from tqdm.auto import tqdm

from .budget import check
from .paths import REPO, build_dir, write_json_atomic
from .report import table

NOTEBOOKS = REPO / "notebooks"
CELL_TIMEOUT = {"fast": 300, "course": 3600, "full": None}
# each notebook's run time at the course budget, as its first cell states it: written only by this command
TIMES = REPO / "data" / "course_times.json"
TIMES_COMMAND = "python -m fdp_lite course --record-times"


def notebooks(only=None, directory=NOTEBOOKS):
    """The course's notebooks in order; `only` keeps those whose name starts with one of the
    comma-separated prefixes (e.g. '02' or '01,03'). A ValueError when `directory` holds none
    (or is no folder)."""
    found = sorted(Path(directory).glob("[0-9][0-9]_*.ipynb"))
    if not found:
        raise ValueError(f"--dir: got {str(directory)!r}, expected a folder with the course's notebooks "
                         "(NN_*.ipynb)")
    if only:
        prefixes = [p.strip() for p in str(only).split(",") if p.strip()]
        found = [p for p in found if any(p.stem.startswith(x) for x in prefixes)]
        if not found:
            names = ", ".join(p.stem for p in sorted(Path(directory).glob("[0-9][0-9]_*.ipynb")))
            raise ValueError(f"only: got {only!r}, expected a prefix of one of: {names}")
    return found


def run_notebook(path, budget="course", out_dir=None, progress=None, inline_plots=False, env=None):
    """Execute one notebook; returns a dict with name, seconds, status, headline, error. A cell that
    raises or times out, or a kernel that dies, gives status FAILED and an error naming the cell.

    The kernel gets this process's environment plus the course's variables and `env`; this
    process's own environment is left alone, so notebooks can run side by side in threads."""
    path = Path(path)
    name = path.stem
    out_dir = Path(out_dir) if out_dir else build_dir("notebooks")
    root = (env or {}).get("FDP_BUILD_DIR")  # the kernel's build folder, when `env` moves it
    headline_file = (Path(root) / "headlines" if root else build_dir("headlines")) / f"{name}.json"
    headline_file.unlink(missing_ok=True)
    nb = nbformat.read(path, as_version=4)
    code_cells = [i for i, c in enumerate(nb.cells) if c.cell_type == "code"]
    # FDP_INLINE_PLOTS=0: a rerun viewer in an executed notebook has no kernel left to serve it;
    # the plots are saved as build/plots/*.rrd instead (open them with `rerun FILE.rrd`)
    kernel_env = {**os.environ, "FDP_BUDGET": budget, "FDP_NOTEBOOK": name,
                  "FDP_INLINE_PLOTS": "1" if inline_plots else "0", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
                  **(env or {})}
    # the kernel is stopped at once when the last cell is done (SIGKILL to its process group: the meshcat
    # server and vector-env workers it started go with it); its outputs and files are all in by then, and
    # a graceful shutdown waited 1-3 s per notebook for the interpreter's teardown
    client = NotebookClient(nb, timeout=CELL_TIMEOUT[budget], kernel_name="python3", shutdown_kernel="immediate",
                            resources={"metadata": {"path": str(path.parent)}})
    current = {"cell": None}  # the cell running now: the one to blame when the kernel dies
    client.on_cell_start = lambda cell, cell_index: current.update(cell=cell_index)
    if progress is not None:
        progress.reset(total=len(code_cells))
        progress.set_description(name)
        client.on_cell_executed = lambda **kw: progress.update(1)
    record = {"notebook": name, "seconds": 0.0, "status": "ok", "headline": "", "error": ""}
    start = time.perf_counter()
    try:
        client.execute(env=kernel_env)
    except (CellExecutionError, CellTimeoutError) as e:
        record["status"] = "FAILED"
        record["error"] = _describe_failure(nb, e)
    except DeadKernelError as e:  # os._exit, a crash in native code, out of memory
        record["status"] = "FAILED"
        record["error"] = f"{_cell_label(nb, current['cell'])}: the kernel died ({type(e).__name__}: {e})"
    record["seconds"] = round(time.perf_counter() - start, 1)
    nbformat.write(nb, out_dir / path.name)
    if headline_file.exists():
        h = json.loads(headline_file.read_text())
        record["headline"] = f"{h['label']} = {h['text']}"
    return record


JUPYTER_SETTINGS = {"fdp_course.json": ("etc", "jupyter", "jupyter_server_config.d"),
                    "overrides.json": ("share", "jupyter", "lab", "settings")}


def install_jupyter_settings(prefix=None):
    """Merge the course's Jupyter settings (fdp_lite/jupyter/: no news feed, no update check) into
    the virtual environment's etc/ and share/ (`prefix`, default sys.prefix); returns the paths
    written. Outside a virtual environment it writes nothing.

    Each file is {section: {key: value}} (a JupyterLab plugin, or the server's LabApp): the course's
    keys are set in their section, every other key and section of an existing file stays, and the
    file is replaced atomically; installing twice gives the same file. An existing file that is not
    a JSON object is left as it is, with a one-line warning naming it on stderr (the notebooks run
    the same without these settings)."""
    if prefix is None:
        if sys.prefix == sys.base_prefix:
            return []
        prefix = sys.prefix
    written = []
    for name, parts in JUPYTER_SETTINGS.items():
        target = Path(prefix).joinpath(*parts) / name
        ours = json.loads((Path(__file__).parent / "jupyter" / name).read_text())
        try:
            settings = json.loads(target.read_text()) if target.exists() else {}
            if not isinstance(settings, dict):
                raise ValueError(f"got a {type(settings).__name__}")
        except ValueError as e:  # json.JSONDecodeError and UnicodeDecodeError are ValueErrors
            print(f"warning: {target}: expected a JSON object ({e}); left as it is, without the course's "
                  "settings", file=sys.stderr)
            continue
        for section, keys in ours.items():
            mine = settings.get(section)
            settings[section] = {**(mine if isinstance(mine, dict) else {}), **keys}
        written.append(write_json_atomic(target, settings, indent=2))
    return written


def export_html(notebook_path, out_dir=None):
    """Write an executed notebook as one self-contained HTML page (images and meshcat scenes inline,
    no MathJax or other page fetched from the network); returns its path."""
    from nbconvert import HTMLExporter  # lazy: only the course command exports

    notebook_path = Path(notebook_path)
    exporter = HTMLExporter(template_name="lab", embed_images=True)
    # offline: nothing from a CDN (the equations stay as LaTeX source; the pages hold no widgets)
    for url in ("mathjax_url", "require_js_url", "widget_renderer_url", "jquery_url", "mermaid_js_url",
                "mermaid_layout_elk_js_url", "jupyter_widgets_base_url"):
        setattr(exporter, url, "data:text/javascript,")
    # the markdown's figures (notebooks/figures/*.svg) are embedded from the course's notebook folder
    body, _ = exporter.from_notebook_node(nbformat.read(notebook_path, as_version=4),
                                          resources={"metadata": {"path": str(REPO / "notebooks")}})
    out = Path(out_dir) if out_dir else build_dir("html")
    page = out / f"{notebook_path.stem}.html"
    page.write_text(body, encoding="utf-8")
    return page


def _cell_label(nb, i):
    """'cell 2 (`its first line`)'."""
    first = next((ln for ln in nb.cells[i].source.splitlines() if ln.strip()), "")
    return f"cell {i} (`{first.strip()[:60]}`)"


def _describe_failure(nb, exc):
    for i, cell in enumerate(nb.cells):
        for out in cell.get("outputs", []):
            if out.get("output_type") == "error":
                return f"{_cell_label(nb, i)}: {out['ename']}: {out['evalue']}"
    return f"{type(exc).__name__}: {str(exc).strip().splitlines()[-1] if str(exc).strip() else ''}"


def run_time_text(seconds):
    """A run time as a notebook's first cell states it: 'under 1 min' or 'about N min'."""
    minutes = int(seconds / 60 + 0.5)
    return "under 1 min" if minutes < 1 else f"about {minutes} min"


def stated_run_time(path):
    """The run time a notebook's first cell states ('**Run time:** about 3 min ...'), or None."""
    first = nbformat.read(path, as_version=4).cells[0].source
    found = re.search(r"\*\*Run time:\*\* (under 1 min|about \d+ min)", first)
    return found.group(1) if found else None


def stale_run_times(records, directory=NOTEBOOKS):
    """One line per notebook that ran ok in `records` (a run at the course budget) and whose first cell
    states another run time than this run's."""
    lines = []
    for r in records:
        stated = stated_run_time(Path(directory) / f"{r['notebook']}.ipynb")
        if r["status"] == "ok" and stated and stated != run_time_text(r["seconds"]):
            lines.append(f"{r['notebook']}: states {stated!r}, took {r['seconds']:.0f} s this run "
                         f"({run_time_text(r['seconds'])}; `{TIMES_COMMAND}` records it)")
    return lines


def record_times(records, path=TIMES):
    """Write `path` (data/course_times.json) from a whole course run at the course budget: the command,
    the machine, each notebook's seconds and the text its first cell should state. Returns the path."""
    from .studies.table import machine_info

    cpu = next((ln.split(":", 1)[1].strip() for ln in Path("/proc/cpuinfo").read_text().splitlines()
                if ln.startswith("model name")), "") if Path("/proc/cpuinfo").exists() else ""
    return write_json_atomic(path, {
        "command": TIMES_COMMAND, "budget": "course", "machine": {**machine_info(), "cpu": cpu},
        "date": time.strftime("%Y-%m-%d"), "total_seconds": round(sum(r["seconds"] for r in records), 1),
        "notebooks": {r["notebook"]: {"seconds": r["seconds"], "stated": run_time_text(r["seconds"])}
                      for r in records}})


def run_course(budget="course", only=None, inline_plots=False, directory=NOTEBOOKS, record=False):
    """Execute the notebooks in order; print and save the summary table; return the records.

    `record`: write data/course_times.json from this run (the whole course at the course budget,
    every notebook ok); a ValueError up front for any other run."""
    check(budget)
    if record and (budget != "course" or only or Path(directory).resolve() != NOTEBOOKS.resolve()):
        raise ValueError(f"--record-times: got budget {budget!r}, only {only!r}, dir {str(directory)!r}; expected the "
                         "whole course at the course budget (no --only, no --dir)")
    paths = notebooks(only, directory)
    for path in install_jupyter_settings():
        print(f"Jupyter setting for offline use: {path}")
    records = []
    overall = tqdm(paths, desc=f"course ({budget})", unit="notebook", position=0)
    cells = tqdm(total=0, unit="cell", position=1, leave=False)
    for path in overall:
        overall.set_postfix_str(path.stem)
        rec = run_notebook(path, budget, progress=cells, inline_plots=inline_plots)
        rec["html"] = str(export_html(build_dir("notebooks") / path.name))
        records.append(rec)
        if rec["status"] != "ok":
            tqdm.write(f"{path.stem} failed at {rec['error']}")
    cells.close()
    print()
    table([{k: r[k] for k in ("notebook", "seconds", "status", "headline")} for r in records],
          title=f"fdp-course, budget '{budget}' — executed notebooks in {build_dir('notebooks')}")
    print(f"\nexecuted notebooks as self-contained HTML pages (open in a browser, no server): {build_dir('html')}")
    for r in records:
        if r["error"]:
            print(f"\n{r['notebook']}: {r['error']}")
    (build_dir() / "course_summary.json").write_text(json.dumps({"budget": budget, "notebooks": records}, indent=1))
    print(f"the course's index page: {write_index(records, budget)}")
    if budget == "course":  # this run's times against the ones the notebooks state
        for line in stale_run_times(records, directory):
            print(line)
    if record:
        if all(r["status"] == "ok" for r in records):
            print(f"run times recorded: {record_times(records)}")
        else:
            print(f"run times not recorded ({TIMES} kept): a notebook failed")
    return records


VIEWER_PAGE = """<!doctype html><html><head><meta charset="utf-8"><title>fdp-course plot</title>
<link rel="stylesheet" href="widget.css"><style>body{margin:0;font:14px sans-serif}#v{height:96vh}</style></head>
<body><div id="v"></div><script>/*NO_UPDATE_CHECK*/</script><script type="module">
// rerun's notebook viewer (copied from the rerun_notebook package), driven without a kernel: it opens ?url=<.rrd>
import widget from "./widget.js";
const url = new URLSearchParams(location.search).get("url");
const state = {_width: "auto", _height: Math.round(window.innerHeight * 0.95),
               _url: url ? new URL(url, location.href).href : null,
               _panel_states: null, _fallback_token: null, _theme: null};
const model = {get: (key) => state[key], set() {}, on() {}, off() {}, send() {}, save_changes() {}};
document.title = url ? url.split("/").pop() : "no plot given (?url=...)";
widget.render({model, el: document.getElementById("v")});
</script></body></html>
"""


def write_viewer(out_dir=None):
    """One local copy of rerun's web viewer for the course's pages: build/html/viewer/ holds the
    rerun_notebook package's viewer (JavaScript, wasm, style) and index.html, which shows the .rrd
    named by its `?url=` (pages served from build/, e.g. `python -m http.server -d build`: a browser
    loads no wasm from file://). Returns the folder."""
    import importlib.util
    import shutil

    static = Path(importlib.util.find_spec("rerun_notebook").origin).parent / "static"
    out = (Path(out_dir) if out_dir else build_dir("html")) / "viewer"
    out.mkdir(parents=True, exist_ok=True)
    for name in ("widget.js", "re_viewer_bg.wasm", "widget.css"):
        if (static / name).exists() and not ((out / name).exists()
                                             and (out / name).stat().st_size == (static / name).stat().st_size):
            shutil.copyfile(static / name, out / name)
    from .viz.plots import NO_UPDATE_CHECK_JS  # the viewer asks GitHub for updates unless told not to

    (out / "index.html").write_text(VIEWER_PAGE.replace("/*NO_UPDATE_CHECK*/", NO_UPDATE_CHECK_JS), encoding="utf-8")
    return out


def notebook_outline(path):
    """(title, objectives) of a course notebook: its first heading and its 'Learning objectives' list
    (each item as one line of text; empty when it has none)."""
    first = nbformat.read(path, as_version=4).cells[0].source
    title = next((ln.lstrip("# ").strip() for ln in first.splitlines() if ln.startswith("# ")), Path(path).stem)
    items, inside = [], False
    for ln in first.splitlines():
        item = re.match(r"(\d+)\. (.*)", ln)
        if "Learning objectives" in ln:
            inside = True
        elif inside and item:
            items.append(item.group(2).strip())
        elif inside and items and ln.startswith(" ") and ln.strip():
            items[-1] += " " + ln.strip()
        elif inside and items and not ln.strip():
            break
    return title, items


def write_index(records, budget, out_dir=None):
    """build/html/index.html: the course map, each notebook's title, objectives, this run's time and
    status, linked to its exported page. Returns its path."""
    import html

    out = Path(out_dir) if out_dir else build_dir("html")
    plots_dir = out.parent / "plots"  # the .rrd files a run saved (build/plots beside build/html)
    write_viewer(out)
    rows = []
    for r in records:
        path = NOTEBOOKS / f"{r['notebook']}.ipynb"
        title, goals = notebook_outline(path) if path.exists() else (r["notebook"], [])
        page = Path(r.get("html") or "").name
        link = f'<a href="{html.escape(page)}">{html.escape(title)}</a>' if page else html.escape(title)
        items = "".join("<li>" + re.sub(r"`([^`]+)`", r"<code>\1</code>", html.escape(g)) + "</li>" for g in goals)
        plots = sorted(plots_dir.glob(f"{r['notebook'][:2]}*.rrd")) if plots_dir.exists() else []
        plot_links = " ".join(f'<a href="viewer/index.html?url=../../plots/{html.escape(p.name)}">'
                              f'{html.escape(p.stem[3:] or p.stem)}</a>' for p in plots)
        rows.append(f"<tr><td>{link}</td><td><ol>{items}</ol></td><td>{r['seconds'] / 60:.1f} min</td>"
                    f"<td>{html.escape(r['status'])}</td><td>{plot_links}</td></tr>")
    page = (f"<!doctype html><html><head><meta charset='utf-8'><title>fdp-course</title><style>body{{font:15px "
            f"sans-serif;margin:2em}}td{{vertical-align:top;padding:4px 10px}}ol{{margin:0}}</style></head><body>"
            f"<h1>fdp-course: Factorized Diffusion Policy, from first principles</h1><p>Budget "
            f"<code>{html.escape(budget)}</code>; times measured by this run of <code>python -m fdp_lite course"
            f"</code>. Open the notebooks in order. The plots open in one local copy of rerun's viewer "
            f"(<code>viewer/</code>): serve the build folder, <code>python -m http.server -d build</code>, and open "
            f"<code>http://localhost:8000/html/index.html</code> (a browser loads no wasm from a file).</p><table>"
            f"<tr><th>notebook</th><th>you will</th><th>run time</th><th>status</th><th>plots</th></tr>"
            f"{''.join(rows)}</table></body></html>")
    path = out / "index.html"
    path.write_text(page, encoding="utf-8")
    return path
