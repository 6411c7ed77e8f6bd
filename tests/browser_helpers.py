"""JupyterLab in a real browser, for tests/test_browser.py.

`LabServer` runs `jupyter lab` on 127.0.0.1 with a random token and its own temporary runtime,
config, settings and workspaces folders, news and update checks off, serving a temporary root;
the JS snippets read a notebook's state from JupyterLab's model (`window.jupyterapp`, exposed by
`--LabApp.expose_app_in_browser`); the image helpers compare screenshots with a blank page and
count the pixels of a colour.
"""
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np

LOCAL_HOSTS = {"127.0.0.1", "localhost", "::1"}
# schemes that never leave the machine: inline data, the page's own blobs, srcdoc frames
LOCAL_SCHEMES = {"data", "blob", "about", "chrome", "chrome-extension", "chrome-error", "devtools"}

# WebGL through SwiftShader (no GPU), and none of Chromium's own background traffic (component
# updates, sync, translate, ...), so that every request recorded is the page's
CHROMIUM_ARGS = ["--no-sandbox", "--enable-unsafe-swiftshader", "--use-angle=swiftshader",
                 "--ignore-gpu-blocklist", "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--disable-default-apps",
                 "--disable-features=Translate,OptimizationHints,MediaRouter,DialMediaRouteProvider"]


def chromium_binary():
    """The system Chromium (`chromium` or `chromium-browser` on PATH), or None."""
    for name in ("chromium", "chromium-browser"):
        path = shutil.which(name)
        if path:
            return path
    return None


def free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def is_local(url):
    """True for a URL that stays on this machine: 127.0.0.1 / localhost, or data:, blob:, about:."""
    parts = urlsplit(url)
    if parts.scheme in LOCAL_SCHEMES:
        return True
    return (parts.hostname or "") in LOCAL_HOSTS


# ------------------------------------------------------------------ the server


class LabServer:
    """`jupyter lab` serving `root`, everything it writes kept under `state` (a temporary folder).

    News and update checks are off on both sides, whatever the installed Jupyter config says:
    the server's traitlets (`LabApp.news_url=None`, which also marks the news disabled in the
    page config, and `LabApp.check_for_updates_class=NeverCheckForUpdate`) and a user-settings
    file for `@jupyterlab/apputils-extension:notification` (fetchNews "false", checkForUpdates
    false), the front end's switches in JupyterLab 4.
    """

    def __init__(self, root, state, env=None, startup_timeout=60.0):
        self.root, self.state = Path(root), Path(state)
        self.port, self.token = free_port(), secrets.token_hex(24)
        self.url = f"http://127.0.0.1:{self.port}"
        self.log_path = self.state / "jupyter-lab.log"
        self.proc = None
        self.started_pids = {}  # pid -> command line of every process seen below the server
        self._start(env or {}, startup_timeout)

    def _start(self, extra_env, timeout):
        dirs = {k: self.state / k for k in ("runtime", "config", "settings", "workspaces")}
        for d in dirs.values():
            d.mkdir(parents=True, exist_ok=True)
        notification = dirs["settings"] / "@jupyterlab" / "apputils-extension" / "notification.jupyterlab-settings"
        notification.parent.mkdir(parents=True)
        notification.write_text(json.dumps({"fetchNews": "false", "checkForUpdates": False}))
        # the copies under test are never written back, not even by JupyterLab's autosave
        docmanager = dirs["settings"] / "@jupyterlab" / "docmanager-extension" / "plugin.jupyterlab-settings"
        docmanager.parent.mkdir(parents=True)
        docmanager.write_text(json.dumps({"autosave": False}))
        env = dict(os.environ)
        env.update({
            "JUPYTER_RUNTIME_DIR": str(dirs["runtime"]),
            "JUPYTER_CONFIG_DIR": str(dirs["config"]),  # not the ~/.jupyter of whoever runs the test
            "JUPYTERLAB_SETTINGS_DIR": str(dirs["settings"]),
            "JUPYTERLAB_WORKSPACES_DIR": str(dirs["workspaces"]),
            "PYTHONUNBUFFERED": "1",
        })
        env.update(extra_env)
        env = {k: v for k, v in env.items() if v is not None}  # None: unset it
        cmd = [sys.executable, "-m", "jupyter", "lab", "--no-browser", "--ip=127.0.0.1", f"--port={self.port}",
               "--port-retries=0", f"--IdentityProvider.token={self.token}", f"--ServerApp.root_dir={self.root}",
               "--LabApp.expose_app_in_browser=True",
               "--LabApp.news_url=None",
               "--LabApp.check_for_updates_class=jupyterlab.handlers.announcements.NeverCheckForUpdate",
               "--LabApp.extension_manager=readonly",  # no PyPI look-ups from the extension panel
               "--ServerApp.shutdown_no_activity_timeout=900"]  # a safety net should teardown never run
        if hasattr(os, "geteuid") and os.geteuid() == 0:  # containers and CI often run as root
            cmd.append("--allow-root")
        self._log = open(self.log_path, "w")
        self.proc = subprocess.Popen(cmd, cwd=self.root, env=env, stdout=self._log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, start_new_session=True)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"jupyter lab exited with {self.proc.returncode}:\n{self.log_tail()}")
            try:
                self.api("GET", "/api/status", timeout=2)
                return
            except (OSError, urllib.error.URLError):
                time.sleep(0.2)
        self.stop()
        raise RuntimeError(f"jupyter lab did not answer within {timeout:.0f} s:\n{self.log_tail()}")

    def log_tail(self, n=3000):
        try:
            return self.log_path.read_text(errors="replace")[-n:]
        except OSError:
            return ""

    def api(self, method, path, body=None, timeout=10):
        req = urllib.request.Request(self.url + path, method=method,
                                     data=None if body is None else json.dumps(body).encode(),
                                     headers={"Authorization": f"token {self.token}",
                                              "Content-Type": "application/json"})
        with urllib.request.urlopen(req, timeout=timeout) as resp:
            text = resp.read().decode()
        return json.loads(text) if text.strip() else None

    def lab_url(self, path, workspace):
        """The page that opens `path` in a workspace of its own (a fresh layout: no tab of an
        earlier page is restored, and no kernel started for one)."""
        return f"{self.url}/lab/workspaces/{workspace}/tree/{path}?token={self.token}"

    def note_children(self):
        """Remember every live process below the server (kernels and what they started)."""
        for pid, cmd in descendants(self.proc.pid).items():
            self.started_pids.setdefault(pid, cmd)
        return self.started_pids

    def kernels(self):
        """(kernel ids, pid -> command line of the server's own child processes): taken before and
        after a notebook opens, the difference is its kernel (two notebooks may run at once)."""
        self.note_children()
        ids = {k["id"] for k in self.api("GET", "/api/kernels") or []}
        return ids, {pid: cmd for pid, (ppid, cmd, zombie) in process_table().items()
                     if ppid == self.proc.pid and not zombie}

    def shutdown_kernel(self, kernel_id, pid, timeout=30):
        """DELETE one kernel through the REST API; return 'pid command' of the processes of its tree (the
        kernel, `pid`, and every process below it) still alive 10 s later."""
        table = process_table()
        tree = {pid: table[pid][1], **descendants(pid)} if pid in table else {}
        self.note_children()
        try:
            self.api("DELETE", f"/api/kernels/{kernel_id}", timeout=timeout)
        except urllib.error.HTTPError as exc:
            if exc.code != 404:
                raise
        return alive(tree, wait=10.0)

    def shutdown_kernels(self, timeout=30):
        """DELETE every kernel through the REST API; return the ids shut down."""
        self.note_children()
        ids = [k["id"] for k in self.api("GET", "/api/kernels") or []]
        for kid in ids:
            try:
                self.api("DELETE", f"/api/kernels/{kid}", timeout=timeout)
            except urllib.error.HTTPError as exc:
                if exc.code != 404:
                    raise
        return ids

    def stop(self, timeout=30.0):
        """Shut the kernels and then the server down through the REST API (POST /api/shutdown);
        kill the server's process group only if that fails. Idempotent.

        Returns (clean, leftovers): whether the server exited on its own, and 'pid command' of
        the processes it had started that were still alive afterwards (killed by then)."""
        clean = self.proc.returncode == 0
        if self.proc.poll() is None:
            try:
                self.shutdown_kernels()
                self.api("POST", "/api/shutdown", timeout=10)
            except (OSError, urllib.error.URLError):
                pass
            try:
                clean = self.proc.wait(timeout=timeout) == 0
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=10)
        leftovers = alive(self.started_pids, wait=5.0, kill=True)
        if not self._log.closed:
            self._log.close()
        return clean, leftovers


def process_table():
    """pid -> (parent pid, command line, zombie?) of every process: psutil, else `ps`."""
    try:
        import psutil
    except ImportError:
        psutil = None
    table = {}
    if psutil is not None:
        for p in psutil.process_iter(["pid", "ppid", "cmdline", "status"]):
            info = p.info
            table[info["pid"]] = (info["ppid"], " ".join(info["cmdline"] or [])[:160],
                                  info["status"] == psutil.STATUS_ZOMBIE)
        return table
    out = subprocess.run(["ps", "-eo", "pid=,ppid=,stat=,args="], capture_output=True, text=True, check=True).stdout
    for line in out.splitlines():
        pid, ppid, stat, *args = line.split(None, 3)
        table[int(pid)] = (int(ppid), (args[0] if args else "")[:160], stat.startswith("Z"))
    return table


def descendants(pid):
    """pid -> command line of every live process below `pid`."""
    table, found, todo = process_table(), {}, [pid]
    while todo:
        parent = todo.pop()
        for child, (ppid, cmd, zombie) in table.items():
            if ppid == parent and child not in found:
                todo.append(child)
                if not zombie:
                    found[child] = cmd
    return found


def alive(pids, wait=0.0, kill=False):
    """'pid command' for each of `pids` (pid -> command line) still running after up to `wait`
    seconds (a pid now running another command does not count); with kill=True they are killed."""
    deadline = time.monotonic() + wait
    while True:
        table = process_table()
        left = {pid: cmd for pid, cmd in pids.items() if pid in table and not table[pid][2] and table[pid][1] == cmd}
        if not left or time.monotonic() > deadline:
            break
        time.sleep(0.2)
    if kill:
        for pid in left:
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass
    return [f"{pid} {cmd}" for pid, cmd in sorted(left.items())]


# ------------------------------------------------------------------ the notebook, read from JupyterLab

# the current notebook panel: session, kernel, and per code cell its execution count, whether
# its prompt shows [*], and (with outputs=true) its outputs, cut short (type, error name and
# value, mime types, the start of the text)
JS_STATE = """(withOutputs) => {
  const app = window.jupyterapp;
  const panel = app && app.shell.currentWidget;
  if (!panel || !panel.content || !panel.content.model || !panel.sessionContext) return null;
  const s = panel.sessionContext, kernel = s.session && s.session.kernel;
  const model = panel.content.model, cells = [];
  for (let i = 0; i < model.cells.length; i++) {
    const c = model.cells.get(i);
    if (c.type !== 'code') continue;
    const w = panel.content.widgets[i];
    const prompt = w && w.node.querySelector('.jp-InputPrompt');
    const cell = {index: i, execution_count: c.executionCount, n_outputs: c.outputs.length,
                  running: !!(prompt && prompt.textContent.includes('*')),
                  source: c.sharedModel.getSource().slice(0, 80)};
    if (withOutputs) {
      cell.outputs = [];
      for (let j = 0; j < c.outputs.length; j++) {
        const o = c.outputs.get(j).toJSON();
        let text = o.text || (o.data && o.data['text/plain']) || '';
        if (Array.isArray(text)) text = text.join('');
        cell.outputs.push({output_type: o.output_type, ename: o.ename, evalue: o.evalue,
                           traceback: (o.traceback || []).join('\\n').slice(-1500),
                           mime: o.data ? Object.keys(o.data) : [], text: String(text).slice(0, 300)});
      }
    }
    cells.push(cell);
  }
  return {path: panel.context.path, ready: s.isReady, kernel: kernel ? kernel.status : null,
          kernel_id: kernel ? kernel.id : null, cells: cells};
}"""

JS_RUN_ALL = """() => {
  window.__fdpRunAll = 'pending';
  window.jupyterapp.commands.execute('notebook:run-all-cells').then(
    r => { window.__fdpRunAll = 'done ' + r; }, e => { window.__fdpRunAll = 'failed ' + e; });
}"""

# each element `sel` inside the notebook's output areas: its cell, box, and a DOM path
JS_OUTPUT_ELEMENTS = """(sel) => {
  const panel = window.jupyterapp.shell.currentWidget;
  const out = [];
  panel.content.widgets.forEach((w, i) => {
    w.node.querySelectorAll('.jp-OutputArea ' + sel).forEach(e => {
      const r = e.getBoundingClientRect();
      out.push({cell: i, width: r.width, height: r.height, src: e.getAttribute('src'),
                srcdoc: e.hasAttribute('srcdoc')});
    });
  });
  return out;
}"""


def error_outputs(state):
    """'cell <i> (<source>): <ename>: <evalue>' for every error output in a notebook state."""
    errs = []
    for c in state["cells"]:
        for o in c.get("outputs", []):
            if o.get("output_type") == "error":
                errs.append(f"cell {c['index']} ({c['source'][:50]!r}): {o.get('ename')}: {o.get('evalue')}\n"
                            f"{o.get('traceback', '')[-800:]}")
    return errs


# ------------------------------------------------------------------ images


def decode_png(png):
    """An (H, W, 3) int RGB array from PNG bytes."""
    import cv2

    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError("could not decode the screenshot")
    return img[..., ::-1].astype(int)


def changed_share(img, threshold=40):
    """Share of pixels that differ from a blank page: from white (JupyterLab's light theme) and
    from the image's own most common colour (a flat fill), whichever share is smaller."""
    flat = img.reshape(-1, 3)
    # the most common colour, each pixel packed into one integer (np.unique over rows took 0.5 s per viewer
    # shot; ties go to the same colour, the smallest in r, g, b order)
    values, counts = np.unique((flat[:, 0] << 16) | (flat[:, 1] << 8) | flat[:, 2], return_counts=True)
    packed = int(values[counts.argmax()])
    common = np.array([packed >> 16, (packed >> 8) & 255, packed & 255])
    from_white = (np.abs(img - 255).max(-1) > threshold).mean()
    from_common = (np.abs(img - common).max(-1) > threshold).mean()
    return float(min(from_white, from_common))


def colour_pixels(img, rgb, tol=30):
    """Pixels within `tol` per channel of colour `rgb` (a plotted series, drawn flat)."""
    return int((np.abs(img - np.asarray(rgb)).max(-1) <= tol).sum())


def shaded_pixels(img, rgb, hue_tol=14, min_sat=0.3, min_val=0.15):
    """Pixels with the hue of `rgb` (within hue_tol degrees), some saturation and not black:
    the colour of a lit 3D object, in light or in shade."""
    import cv2

    def hsv(a):
        a = np.clip(np.asarray(a), 0, 255).astype(np.uint8).reshape(-1, 1, 3)
        return cv2.cvtColor(a, cv2.COLOR_RGB2HSV_FULL).reshape(-1, 3).astype(float)

    h, s, v = hsv(img.reshape(-1, 3)).T
    h0 = hsv([rgb])[0, 0]
    dh = np.abs(((h - h0 + 128) % 256) - 128) * 360 / 256
    return int(((dh <= hue_tol) & (s >= min_sat * 255) & (v >= min_val * 255)).sum())


def save_png(png, path):
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(png)
    return path
