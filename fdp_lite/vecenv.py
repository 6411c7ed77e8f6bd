"""Vectors of environments of one task (either suite), stepped in worker processes (`VecEnv`, the
evaluator's physics in parallel) or here, in this process (`LocalVecEnv`), behind one interface.

    vec = vector_env("cube-red", n=40)                 # cached: built once per process, reused
    obs = vec.reset({i: 1000 + i for i in range(40)})  # {i: obs (obs_dim,)}
    out = vec.step_chunks({i: actions_i})              # actions_i (k, Da) -> {i: (obs_list, ok, done, t)}
    vec = LocalVecEnv([suite.make_env(task) for _ in range(40)], hooks=[video_hook])  # the same, in process

`VecEnv(task, n, action_space, workers, suite)` starts `workers` processes (default one per core,
`os.cpu_count()`, never more than n), each owning every workers-th of the n environments
(`suite.make_env(task, action_space=...)`, built once in the worker; `suite`: the task's Suite,
found from the task when not given). `step_chunks` executes each episode's actions one by one and
stops at `done` (`_play`, the same function `LocalVecEnv` steps with), so the observations are the
ones one process would see: same seeds, same code, same float32 arrays. Only the environments run in
the workers: the policy stays in the main process. `LocalVecEnv(envs, hooks)` has the same
`reset` / `step_chunks`, plus what in-process agents need: `envs` (the environment of each id, for
the experts and image policies) and `hooks`, called as hook(i, env) after each reset and after each
executed action (video frames, camera images).

The workers are "spawn" processes talking over Pipes (so this works from Jupyter kernels and with
torch loaded in the main process). Their target is `_worker`, a function of this module: importing
fdp_lite, fdp_lite.vecenv and fdp_lite.envs imports no torch, so the workers run numpy, MuJoCo and the
env only; they do not re-run the main script (`_start_without_main`) and set nothing global that
changes physics results. A worker that raises hands its traceback to the main process
(`WorkerError`, also a ValueError when the worker's error was one); a worker that dies (a crash, a
kill) raises WorkerError too, naming its exit code, instead of hanging.

Why not `gymnasium.vector.AsyncVectorEnv` (installed), which could replace the process handling
here: it runs one process per environment (40 episodes: 40 processes of ~250 MB, where
VecEnv deals them to one worker per core), steps every environment one action per round trip
(VecEnv: a whole chunk of each live episode per worker per round trip), needs gymnasium's Env API
and spaces wrapped around these environments, and reports a worker's error by logging its
traceback and closing that worker (VecEnv keeps the traceback in the error and the pool usable).
Measured on 2 shared cores, 16 cube-red environments, 20 chunks of 8 actions, identical observations:
VecEnv (2 workers) started in 1.1 s and stepped in 0.72 s; AsyncVectorEnv (16 processes) 4.1 s and
1.18 s (1.22 s with max_concurrency=2). Not simpler at equal speed, so VecEnv stays.

`vector_env` caches a VecEnv per (task, action_space, workers), like `evaluate.env_pool`, growing
it when more environments are asked for and keeping at most MAX_POOLS; `close()` stops one,
`close_vector_envs()` all, and all are closed at interpreter exit.
"""
import atexit
import multiprocessing as mp
import os
import sys
import threading
import traceback
import types
from multiprocessing.connection import wait

import numpy as np

from .envs import suite as named_suite
from .envs import suite_of_task

START_SECONDS = 120  # a worker must build its environments within this (they take ~60 ms each)


class WorkerError(RuntimeError):
    """A vector-env worker raised (the message holds its traceback) or died."""

    def __init__(self, message, worker_traceback=None, exc_type=None):
        super().__init__(message)
        self.worker_traceback, self.exc_type = worker_traceback, exc_type


class WorkerValueError(WorkerError, ValueError):
    """A worker's ValueError (e.g. an action of the wrong shape): catchable as ValueError, as in process."""


def check_workers(workers, n):
    """The number of worker processes for n environments: `workers` (an integer >= 1, or None for
    one per core, `os.cpu_count()`), never more than n."""
    if workers is None:
        workers = os.cpu_count() or 1
    elif not isinstance(workers, (int, np.integer)) or isinstance(workers, bool) or workers < 1:
        raise ValueError(f"workers: got {workers!r}, expected None (one per core) or an integer >= 1")
    return max(1, min(int(workers), int(n)))


def shares(n, workers):
    """The environment ids [0, n) of each worker, dealt in turn (worker w: w, w + workers, ...), so
    that the first k ids, all an evaluation of k episodes uses, are spread evenly too."""
    return [list(range(w, n, workers)) for w in range(workers)]


# -- the worker side: numpy + the env, no torch --------------------------------------------------
def _play(env, actions, after=None):
    """Execute actions (k, Da) one by one, stopping at done, calling after() after each executed
    action: (obs after each executed action, ok, done, t). Workers and LocalVecEnv both step with it."""
    observations, ok, done = [], False, False
    for a in actions:
        obs, ok, done, _ = env.step(a)
        observations.append(obs)
        if after is not None:
            after()
        if done:
            break
    return observations, bool(ok), bool(done), int(env.t)


def _worker(conn, suite_name, task, action_space, ids):
    """A worker's loop (the process target): build the environments `ids` of `task` with
    suite(suite_name).make_env, then answer ("reset", {i: seed}), ("step", {i: actions}),
    ("info", None) and ("close", None) with ("ok", result) or ("error", traceback)."""
    import faulthandler
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the main process's to handle (it closes us)
    faulthandler.enable()  # a crash in C (MuJoCo) prints where, on the inherited stderr
    try:
        envs = {i: named_suite(suite_name).make_env(task, action_space=action_space) for i in ids}
        env = envs[ids[0]]
        conn.send(("ok", {"obs_dim": env.obs_dim, "action_dim": env.action_dim}))
    except BaseException as e:
        conn.send(("error", (type(e).__name__, str(e), isinstance(e, ValueError), traceback.format_exc())))
        return
    while True:
        try:
            cmd, arg = conn.recv()
        except (EOFError, OSError):
            return  # the main process has gone
        if cmd == "close":
            return
        try:
            if cmd == "reset":
                out = {i: envs[i].reset(seed=s) for i, s in arg.items()}
            elif cmd == "step":
                out = {i: _play(envs[i], a) for i, a in arg.items()}
            elif cmd == "info":
                out = {"pid": os.getpid(), "ids": list(ids), "torch_imported": "torch" in sys.modules}
            else:
                raise ValueError(f"command: got {cmd!r}, expected 'reset', 'step', 'info' or 'close'")
        except Exception as e:
            conn.send(("error", (type(e).__name__, str(e), isinstance(e, ValueError), traceback.format_exc())))
            continue
        conn.send(("ok", out))


_START_LOCK = threading.Lock()


def _start_without_main(process):
    """Start a spawn process without it re-running the main script (spawn would, as `__mp_main__`, to
    find objects pickled from it; the workers need none): a script that calls evaluate() at top level,
    without an `if __name__ == "__main__":` guard, works, and no worker re-runs its code or imports."""
    with _START_LOCK:
        main = sys.modules["__main__"]
        sys.modules["__main__"] = types.ModuleType("__main__")  # no __file__, no __spec__: nothing to re-run
        try:
            process.start()
        finally:
            sys.modules["__main__"] = main


# -- the main-process side -----------------------------------------------------------------------
class VecEnv:
    """n environments of `task` in `workers` spawn processes (see the module docstring). `suite`:
    the task's Suite (or its name; None: the suite of the task)."""

    envs = types.MappingProxyType({})  # the environments live in the workers: none here

    def __init__(self, task, n, action_space=None, workers=None, suite=None):
        self.suite = suite_of_task(task, suite)
        self.task = self.suite.check_task(task)
        action_space = self.suite.check_action_space(action_space)
        if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < 1:
            raise ValueError(f"n: got {n!r}, expected an integer >= 1")
        self.action_space, self.n = action_space, int(n)
        self.workers = check_workers(workers, n)
        self.shares = shares(self.n, self.workers)
        self._owner = {i: w for w, ids in enumerate(self.shares) for i in ids}
        self._conns, self._procs, self.closed, self._pid = [], [], False, os.getpid()
        ctx = mp.get_context("spawn")
        try:
            for w, ids in enumerate(self.shares):
                parent, child = ctx.Pipe()
                p = ctx.Process(target=_worker, args=(child, self.suite.name, self.task, action_space, ids),
                                daemon=True, name=f"fdp_lite-vecenv-{self.task}-{w}")
                _start_without_main(p)
                child.close()  # the worker holds its end: EOF here when it dies
                self._conns.append(parent)
                self._procs.append(p)
            ready = self._gather(dict.fromkeys(range(self.workers)), timeout=START_SECONDS)
        except BaseException:
            self.close()
            raise
        self.obs_dim, self.action_dim = ready[0]["obs_dim"], ready[0]["action_dim"]

    def __repr__(self):
        state = "closed" if self.closed else f"pids {self.pids}"
        return f"VecEnv({self.task!r}, n={self.n}, action_space={self.action_space!r}, workers={self.workers}; {state})"

    @property
    def pids(self):
        return [p.pid for p in self._procs]

    # the requests
    def reset(self, ids_and_seeds):
        """Reset environments: {i: seed} (or (i, seed) pairs) -> {i: first observation}."""
        seeds = {self._check_id(i): int(s) for i, s in dict(ids_and_seeds).items()}
        return self._request("reset", seeds)

    def step_chunks(self, actions):
        """Execute each environment's actions, {i: (k, Da)}, one by one, stopping at done ->
        {i: (list of the observations after each executed action, ok, done, t)}."""
        return self._request("step", {self._check_id(i): a for i, a in actions.items()})

    def info(self):
        """Per worker: pid, its environment ids, and whether torch got imported there (it should not)."""
        return [self._gather({w: ("info", None)})[w] for w in range(self.workers)]

    def _check_id(self, i):
        if i not in self._owner:
            raise ValueError(f"environment id: got {i!r}, expected an integer in [0, {self.n})")
        return i

    def _request(self, cmd, per_env):
        by_worker = {}
        for i, x in per_env.items():
            by_worker.setdefault(self._owner[i], {})[i] = x
        replies = self._gather({w: (cmd, part) for w, part in by_worker.items()})
        out = {}
        for w in sorted(replies):
            out.update(replies[w])
        return out

    def _gather(self, messages, timeout=None):
        """Send each worker w its message (None: only wait for its next reply), then collect every
        reply before raising the first worker's error, so all pipes stay in step. A dead worker, a
        timeout or an interruption (Ctrl-C) closes the whole VecEnv."""
        if self.closed or os.getpid() != self._pid:
            raise RuntimeError(f"{self!r}: used after close() (or from a forked process)")
        try:
            for w, msg in messages.items():
                if msg is not None:
                    try:
                        self._conns[w].send(msg)
                    except (BrokenPipeError, ConnectionResetError, EOFError):
                        pass  # dead: _receive says how
            replies, errors = {}, []
            for w in messages:
                status, payload = self._receive(w, timeout)
                if status == "ok":
                    replies[w] = payload
                else:
                    errors.append((w, payload))
        except BaseException:
            self.close()
            raise
        if errors:
            w, (name, text, is_value_error, tb) = errors[0]
            cls = WorkerValueError if is_value_error else WorkerError
            raise cls(f"{name} in worker {w} (pid {self._procs[w].pid}) of {self!r}: {text}\n"
                      f"the worker's traceback:\n{tb}", worker_traceback=tb, exc_type=name)
        return replies

    def _receive(self, w, timeout):
        conn, proc = self._conns[w], self._procs[w]
        ready = wait([conn, proc.sentinel], timeout)
        if conn in ready:
            try:
                return conn.recv()
            except (EOFError, OSError):
                pass
        elif not ready:
            raise WorkerError(f"worker {w} (pid {proc.pid}) of {self!r}: no reply within {timeout} s")
        proc.join(5)
        code = proc.exitcode
        how = f"exit code {code}" if code is None or code >= 0 else f"signal {-code}"
        raise WorkerError(f"worker {w} (pid {proc.pid}) of {self!r} died ({how}) without a reply "
                          f"(anything it printed is on stderr above); the VecEnv is closed")

    def close(self):
        """Stop the workers (idempotent); a cached VecEnv is dropped from the cache."""
        if self.closed:
            return
        self.closed = True
        for key, vec in list(_POOLS.items()):
            if vec is self:
                del _POOLS[key]
        if os.getpid() != self._pid:
            return  # a forked copy: the workers are its parent's
        for conn in self._conns:
            try:
                conn.send(("close", None))
            except (OSError, EOFError, ValueError):
                pass
        for p in self._procs:
            p.join(2)
            if p.is_alive():
                p.terminate()
                p.join(2)
        for conn in self._conns:
            conn.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class LocalVecEnv:
    """VecEnv's interface over environments stepped here, in this process, one after another:
    `envs` (a list: ids 0..; or a dict id -> environment) are environments of one task. Ids may
    share one environment when their episodes are never played at once (evaluate_sequential: every
    id on one environment); a reset or step_chunks naming two ids of one environment is a ValueError.

    Beyond VecEnv: `envs[i]`, the environment of id i (the experts and image policies read it), and
    `hooks`, each called as hook(i, env) after every reset and after every action executed (video
    frames, camera images). The stepping is the workers' code (`_play`), run here."""

    workers = 1

    def __init__(self, envs, hooks=()):
        self.envs = types.MappingProxyType(dict(envs) if isinstance(envs, dict) else dict(enumerate(envs)))
        if not self.envs:
            raise ValueError("envs: got none, expected one or more environments")
        first = next(iter(self.envs.values()))
        self.task, self.action_space = first.name, first.action_space
        self.obs_dim, self.action_dim, self.n = first.obs_dim, first.action_dim, len(self.envs)
        self.hooks, self.closed = tuple(hooks), False

    def __repr__(self):
        shared = len({id(e) for e in self.envs.values()})
        return f"LocalVecEnv({self.task!r}, n={self.n}, action_space={self.action_space!r}; {shared} environments)"

    def reset(self, ids_and_seeds):
        """Reset environments: {i: seed} (or (i, seed) pairs) -> {i: first observation}."""
        seeds = self._check_ids({i: int(s) for i, s in dict(ids_and_seeds).items()})
        out = {}
        for i, s in seeds.items():
            out[i] = self.envs[i].reset(seed=s)
            self._after(i)
        return out

    def step_chunks(self, actions):
        """Execute each environment's actions, {i: (k, Da)}, one by one, stopping at done ->
        {i: (list of the observations after each executed action, ok, done, t)}, in the order given."""
        return {i: _play(self.envs[i], a, (lambda i=i: self._after(i)) if self.hooks else None)
                for i, a in self._check_ids(actions).items()}

    def _after(self, i):
        for hook in self.hooks:
            hook(i, self.envs[i])

    def _check_ids(self, per_env):
        if self.closed:
            raise RuntimeError(f"{self!r}: used after close()")
        for i in per_env:
            if i not in self.envs:
                raise ValueError(f"environment id: got {i!r}, expected {_span(list(self.envs))}")
        if len({id(self.envs[i]) for i in per_env}) < len(per_env):
            raise ValueError(f"environment ids: got {sorted(per_env)}, ids that share one environment, expected "
                             f"ids of distinct environments (play episodes sharing one environment one after another)")
        return per_env

    def close(self):
        """Later requests are errors (nothing to stop: the environments are the caller's, e.g. evaluate.env_pool's)."""
        self.closed = True

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _span(ids):
    return f"an integer in [0, {len(ids)})" if ids == list(range(len(ids))) else f"one of {ids}"


_POOLS = {}  # (task, action_space, workers) -> VecEnv, the most recently used last
MAX_POOLS = 2  # VecEnvs kept at once (each worker holds ~250 MB): the least recently used one is closed


def vector_env(task, n, action_space=None, workers=None, suite=None):
    """A VecEnv of at least n environments of `task` in `workers` processes, built once per process
    and reused (every episode starts with reset(seed), which sets the whole state): an evaluation of
    k episodes uses its first k. At most MAX_POOLS are kept. `suite`: as for VecEnv."""
    suite = suite_of_task(task, suite)
    key = (suite.check_task(task), suite.check_action_space(action_space), check_workers(workers, n))
    vec = _POOLS.pop(key, None)
    if vec is not None and (vec._pid != os.getpid() or vec.closed or vec.n < n):
        if vec._pid == os.getpid():
            vec.close()
        vec = None  # closed, too small, or inherited through a fork (those workers are the parent's)
    if vec is None:
        while len(_POOLS) >= MAX_POOLS:
            _POOLS.pop(next(iter(_POOLS))).close()
        vec = VecEnv(task, n, key[1], key[2], suite=suite)
    _POOLS[key] = vec
    return vec


def close_vector_envs():
    """Stop every cached VecEnv's workers (they are also stopped at interpreter exit)."""
    for vec in list(_POOLS.values()):
        vec.close()


atexit.register(close_vector_envs)
