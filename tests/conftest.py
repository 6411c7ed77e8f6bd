import json
import os
from pathlib import Path

import pytest
import torch

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("FDP_INLINE_PLOTS", "0")
# The tests run many tiny tensor ops: on a small (often shared) CPU, thread hand-offs cost more
# than they save, and with another process on a core they can cost 20-50x.
torch.set_num_threads(1)


# the tests' tiny checkpoints (fast budget: 3 demonstrations per task, 20 steps): name -> (tasks, kind)
TRAINED = {"fdp": ("reach,stack", "fdp"), "dp": ("reach,stack", "dp"), "single": ("reach", "fdp"),
           "metaworld_fdp": ("door-open,drawer-open", "fdp")}


def _train(tasks, kind, out):
    """In the training worker: one of TRAINED, one torch thread."""
    torch.set_num_threads(1)
    from fdp_lite.pipeline import train_policy

    return train_policy(tasks, kind, "fast", seed=0, out=out, progress=False)["checkpoint"]


@pytest.fixture(scope="session", autouse=True)
def _training(request, tmp_path_factory):
    """TRAINED, trained in a worker process from the session's start when a collected test reads them
    (the first ones that do come a few files in): name -> its future."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    if not any("trained" in item.fixturenames for item in request.session.items):
        yield {}
        return
    root = tmp_path_factory.mktemp("trained")
    pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"))
    yield {name: pool.submit(_train, tasks, kind, root / f"{name}.pt") for name, (tasks, kind) in TRAINED.items()}
    pool.shutdown(cancel_futures=True)


@pytest.fixture(scope="session")
def trained(_training):
    """The tests' tiny checkpoints (TRAINED): a multitask FDP and DP on the arm tasks reach + stack, a
    single-task FDP on reach, and a multitask FDP on two MetaWorld tasks. Tests read them and write
    elsewhere."""
    return {name: Path(future.result()) for name, future in _training.items()}


# ------------------------------------------------------------------ notebook runs in the background

def pytest_configure(config):
    config.addinivalue_line("markers", "notebook_run(stem): the test reads that notebook's graded runs "
                                       "(the notebook_runs fixture)")
    config.addinivalue_line("markers", "last: runs after every other test")
    config.addinivalue_line("markers", "background(group=0): a long test run in a pytest of its own (one per "
                                       "group) beside the session (in_background)")


def pytest_collection_modifyitems(items):
    """The tests that read notebook runs go last (browser tests before them): the runs, started with the
    session, go on meanwhile on the core the other tests leave free."""
    def rank(item):
        if item.get_closest_marker("last"):
            return 3
        return 1 if item.path.name == "test_browser.py" else 2 if (
            item.get_closest_marker("notebook_run") or in_background(item)) else 0
    items.sort(key=rank)  # stable: the order within each group is kept


# modules whose tests use both cores and time what they see (a browser): no notebook run starts
# in the background meanwhile
BUSY_MODULES = {"test_browser.py"}


@pytest.fixture(scope="module", autouse=True)
def _pause_notebook_runs(request, notebook_runs):
    if request.path.name in BUSY_MODULES:
        with notebook_runs.paused_while():
            yield
    else:
        yield


@pytest.fixture(scope="session", autouse=True)
def notebook_runs(request, tmp_path_factory):
    """The graded runs of every notebook a collected test reads (tests/notebook_runs.py), started now."""
    from notebook_runs import NotebookRuns

    stems = list(dict.fromkeys(m.args[0] for item in request.session.items
                               for m in item.iter_markers("notebook_run")))
    background = {}
    for item in request.session.items:
        if in_background(item):
            background.setdefault(item.get_closest_marker("background").kwargs.get("group", 0), []).append(item.nodeid)
    runs = NotebookRuns(stems, tmp_path_factory.mktemp("notebooks"), background)
    request.config.stash[RUNS] = runs
    yield runs
    runs.close()


RUNS = pytest.StashKey()


def pytest_terminal_summary(terminalreporter, config):
    """The background runs' timeline, to see which of them set the session's length."""
    runs = config.stash.get(RUNS, None)
    if runs is not None and runs.timeline():
        terminalreporter.write_sep("-", "background runs: the notebooks, then the background tests' groups")
        for line in runs.timeline():
            terminalreporter.write_line(line)


# ------------------------------------------------------------------ tests run beside the session

IN_BACKGROUND = os.environ.get("FDP_IN_BACKGROUND") == "1"


def in_background(item):
    """A long test marked `background`, in the main session: it runs in a pytest of its own started once
    the notebook runs are done (NotebookRuns), on the core they leave free; here it reports that outcome."""
    return not IN_BACKGROUND and item.get_closest_marker("background") is not None


@pytest.hookimpl(tryfirst=True)
def pytest_pyfunc_call(pyfuncitem):
    if not in_background(pyfuncitem):
        return None
    r = pyfuncitem.config.stash[RUNS].background_result(pyfuncitem.nodeid)
    if r["outcome"] == "skipped":
        pytest.skip(r["longrepr"])
    if r["outcome"] != "passed":
        pytest.fail(f"in the background pytest (FDP_IN_BACKGROUND=1 pytest {pyfuncitem.nodeid}):\n"
                    f"{r['longrepr']}", pytrace=False)
    return True


def pytest_runtest_logreport(report):
    """In the background pytest: each phase's outcome, for the main session to report."""
    path = os.environ.get("FDP_BACKGROUND_REPORT")
    if IN_BACKGROUND and path:
        longrepr = report.longrepr[2] if report.skipped and isinstance(report.longrepr, tuple) else str(
            report.longrepr or "")
        with open(path, "a") as f:
            f.write(json.dumps({"nodeid": report.nodeid, "when": report.when, "outcome": report.outcome,
                                "longrepr": longrepr}) + "\n")


def data_files():
    """{path: (size, mtime)} of every file under data/ (the committed tables and checkpoints)."""
    root = Path(__file__).resolve().parent.parent / "data"
    return {str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns) for p in root.rglob("*") if p.is_file()}


@pytest.fixture(scope="session", autouse=True)
def data_at_start():
    """data/ as the session found it (tests/test_data_untouched.py compares it at the end)."""
    return data_files()
