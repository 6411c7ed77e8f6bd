"""Running a study's jobs: on this machine with `concurrent.futures` (a pool of spawn processes, one
torch thread each; one job, or one at a time, runs in this process, no pool), or on a Ray cluster
(`executor="ray"`: `ray.init(address)`; no address starts a local Ray instance on this machine).

The demonstrations every job needs are collected first (in parallel, one task per process), so
no two jobs collect the same file. Each result reaches `on_result(key, result)` in this process as
its job finishes, in the order they finish; the caller records it and writes its table.

Ctrl-C (KeyboardInterrupt) stops at once: the queued jobs are cancelled and the running ones killed
(the pool's workers ignore SIGINT, so only this process decides), and the interrupt goes up to the
caller, which has recorded every job that finished. The workers die with this process even when it is
killed (Linux: PR_SET_PDEATHSIG).
"""
import ctypes
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor, as_completed

from ..pipeline import demo_file, demo_paths
from .jobs import run_job

EXECUTORS = ("local", "ray")


def _collect(needed):
    task, episodes, settle, mode = needed
    import torch

    torch.set_num_threads(1)
    demo_paths([task], episodes, progress=False, settle=settle, mode=mode)
    return task, episodes


def _worker_init(parent):
    """A pool worker: Ctrl-C is the parent's to handle, and the worker goes when the parent (pid
    `parent`) goes: killed by the kernel when it dies from now on, and gone at once if it died while
    this worker was starting. Its progress bars lock with a thread lock: tqdm's default, a
    process-shared semaphore, would be left behind (and warned about at exit) by a worker killed
    mid-job."""
    from tqdm.std import tqdm

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    tqdm.set_lock(threading.RLock())
    if sys.platform.startswith("linux"):
        PR_SET_PDEATHSIG = 1
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != parent:
        os._exit(1)


def run_jobs(jobs, on_result, jobs_at_once=2, progress=True, executor="local", address=None):
    """Run `jobs` ({key: job}) `jobs_at_once` at a time and hand each result to `on_result`."""
    if executor not in EXECUTORS:
        raise ValueError(f"executor: got {executor!r}, expected one of {', '.join(EXECUTORS)}")
    if not jobs:
        return
    # (task, episodes, settle, expert mode): None (every mode mixed) sorts first
    needed = sorted(set().union(*(job.demos() for job in jobs.values())), key=lambda n: (*n[:3], -1 if n[3] is None
                                                                                        else n[3]))
    missing = [n for n in needed if not demo_file(*n).exists()]

    def done(key, result, what="done"):
        on_result(key, result)
        if progress:
            print(f"[{time.strftime('%H:%M:%S')}] {what} {_name(key)}", flush=True)

    if executor == "ray":
        return _run_ray(jobs, missing, done, jobs_at_once, progress, address)
    if len(jobs) == 1 or jobs_at_once == 1:  # one at a time: in this process, no pool to start
        for n in missing:
            _report_collected(_collect(n), progress)
        for key, job in jobs.items():
            done(key, run_job(job))
        return
    pool = ProcessPoolExecutor(max_workers=min(jobs_at_once, len(jobs)), mp_context=mp.get_context("spawn"),
                               initializer=_worker_init, initargs=(os.getpid(),))
    try:
        for collected in pool.map(_collect, missing):
            _report_collected(collected, progress)
        futures = {pool.submit(run_job, job): key for key, job in jobs.items()}
        for f in as_completed(futures):
            done(futures[f], f.result())
    except BaseException:  # Ctrl-C, or a job's error: nothing more to wait for
        for process in list((pool._processes or {}).values()):  # no public way to stop running jobs (3.11)
            process.kill()
        pool.shutdown(cancel_futures=True)  # quick now: its manager finds the workers gone and cleans up
        raise
    pool.shutdown()


def _run_ray(jobs, missing, done, jobs_at_once, progress, address):
    try:
        import ray
    except ImportError as e:
        raise ValueError("executor: got 'ray', but Ray is not installed: pip install 'ray==2.60.0' (see the README, "
                         "Running the studies on a Ray cluster)") from e
    started = not ray.is_initialized()
    if started:
        ray.init(address=address, num_cpus=None if address else jobs_at_once, include_dashboard=False,
                 log_to_driver=progress, configure_logging=False)
    try:
        collect, run = ray.remote(num_cpus=1)(_collect), ray.remote(num_cpus=1)(run_job)
        for collected in ray.get([collect.remote(n) for n in missing]):
            _report_collected(collected, progress)
        pending = {run.remote(job): key for key, job in jobs.items()}
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            done(pending.pop(ready[0]), ray.get(ready[0]))
    finally:
        if started:
            ray.shutdown()


def _report_collected(collected, progress):
    if progress:
        task, episodes = collected
        print(f"[{time.strftime('%H:%M:%S')}] collected {episodes} demonstrations of {task}", flush=True)


def _name(key):
    return key if isinstance(key, str) else " ".join(map(str, key))
