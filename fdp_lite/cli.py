"""Command line: python -m fdp_lite {course, grade, bench, tasks, collect, eval, render, train, adapt, reproduce}.

The face of the library: every subcommand's arguments are parsed and typed here, and each
command calls the library function that does the work, then prints its result (a table, or
JSON with --json). A ValueError from the library becomes a usage error (exit code 2) naming the
bad argument. Commands that need torch, the environments (dm_control, MetaWorld) or the pictures
(rerun, meshcat) import them when they run, so `--help` and the light commands start fast.
"""
import argparse
import json
import shlex
import sys

from .budget import BUDGETS, DEFAULT
from .envs import REGISTRY as SUITES
from .paths import check_writable
from .report import table
from .settings import MAX_EPISODES, TRAIN_MODES
from .studies import EXPERIMENTS, RESULTS

POLICY_KINDS = ("dp", "fdp", "sdp", "mode")
# fdp_lite.adapt.STRATEGIES (checked by a test; the CLI does not import torch to list them)
STRATEGIES = ("full", "router", "router_encoder", "new_module", "new_module_paper", "new_module_anchored",
              "new_module_gated", "full_distill", "full_replay")
COPIES = ("most_used", "least_used", "all")  # fdp_lite.pipeline.COPIES (checked by the same test)


# -- argument types: a bad value is a usage error naming the flag ---------------------------------
def at_least(low, high=None):
    """An argparse type: an integer >= low, and <= high if given ("--flag: got 0, expected >= 1")."""
    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"got {text!r}, expected an integer >= {low}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"got {value}, expected >= {low}")
        if high is not None and value > high:
            raise argparse.ArgumentTypeError(f"got {value}, expected at most {high}")
        return value
    return parse


def task_list(text):
    """An argparse type: comma-separated task names, each a task of a suite (arm, MetaWorld)."""
    from .envs import suite_of_task

    names = [t.strip() for t in str(text).split(",") if t.strip()]
    if not names:
        raise argparse.ArgumentTypeError(f"got {text!r}, expected comma-separated task names")
    try:
        for t in names:
            suite_of_task(t)  # an unknown task: the suites' message
        return names
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def add_train_mode(p):
    p.add_argument("--train-mode", choices=TRAIN_MODES, default="auto",
                   help="how each step is computed (fdp_lite.train); auto: compiled bf16 on a CPU with native "
                        "bf16 for long runs, else bf16 or fused float32")


def add_threads(p):
    p.add_argument("--threads", type=at_least(1), default=1,
                   help="torch CPU threads (small networks: 1 is fastest and steady)")


def build_parser():
    parser = argparse.ArgumentParser(prog="python -m fdp_lite", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("course", help="execute every notebook in order into build/notebooks/")
    p.add_argument("--budget", choices=BUDGETS, default=DEFAULT)
    p.add_argument("--only", help="notebook prefixes, comma-separated (e.g. 02 or 01,03)")
    p.add_argument("--dir", default=None, help="folder of notebooks (default: the course's notebooks/)")
    p.add_argument("--inline-plots", action="store_true",
                   help="embed rerun viewers in the executed notebooks (~23 MB each); default: .rrd files only")
    p.add_argument("--record-times", action="store_true",
                   help="for the course's authors: write data/course_times.json (each notebook's run time, as its "
                        "first cell states it) from this run; the whole course at the course budget only")
    p = sub.add_parser("grade", help="execute a learner's notebook and grade its exercises (exit 0: all passed)")
    p.add_argument("notebook", nargs="?", help="the notebook, e.g. notebooks/01_ddpm_from_scratch_2d.ipynb")
    p.add_argument("--budget", choices=BUDGETS, default="fast",
                   help="the budget the notebook runs at (default fast: the checks do not depend on it)")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.add_argument("--list", action="store_true", help="list every exercise of the course and what its check tries")
    p.add_argument("--check-references", action="store_true",
                   help="for the course's authors: also grade the reference answer at each check (a column)")
    p = sub.add_parser("bench", help="performance figures, measured side by side")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.add_argument("--repeats", type=at_least(1), default=30)
    p.add_argument("--width", type=at_least(8), default=None, help="component width (default 256)")
    p.add_argument("--no-arm", action="store_true", help="skip the arm-task evaluation entry (about 40 s)")
    p.add_argument("--train-modes", action="store_true",
                   help="also time the compiled training mode (compiles each policy first: about a minute)")
    p.add_argument("--adapt", choices=SUITES, default=None,
                   help="instead: the training seconds of one adaptation run at each of that suite's own course "
                        "settings and its longest shared ones, one at a time (minutes; --threads 1 for one core)")
    add_threads(p)
    p = sub.add_parser("tasks", help="list the arm tasks with their split and sizes")
    p.add_argument("--json", action="store_true")
    p = sub.add_parser("collect", help="record scripted-expert demonstrations of one task (arm or MetaWorld)")
    p.add_argument("--task", required=True)
    p.add_argument("--episodes", type=at_least(1), required=True)
    p.add_argument("--seed", type=at_least(0), default=0)
    p.add_argument("--out", required=True, help="demonstration file to write (.npz)")
    p.add_argument("--json", action="store_true")
    p = sub.add_parser("eval", help="success rates of a checkpoint (or 'expert') on arm or MetaWorld tasks, batched")
    p.add_argument("--checkpoint", required=True, help="a policy checkpoint, or 'expert' for the scripted experts")
    p.add_argument("--tasks", required=True, type=task_list,
                   help="comma-separated task names (arm tasks or MetaWorld tasks, e.g. door-open)")
    p.add_argument("--episodes", type=at_least(1, MAX_EPISODES), default=40,
                   help=f"episodes per task, at most {MAX_EPISODES} (each plays in an environment of its own, all "
                        f"in lockstep)")
    p.add_argument("--seed", type=at_least(0), default=1000)
    p.add_argument("--video", default=None, help="write an mp4 of the first episodes to this folder")
    p.add_argument("--json", action="store_true")
    p = sub.add_parser("render", help="a meshcat replay of one expert episode (or, with --checkpoint and "
                       "--components, of each FDP component), as offline HTML")
    p.add_argument("--task", required=True)
    p.add_argument("--seed", type=at_least(0), default=0)
    p.add_argument("--out", required=True, help="the .html file to write")
    p.add_argument("--checkpoint", default=None, help="an FDP checkpoint (with --components)")
    p.add_argument("--components", action="store_true",
                   help="each component's sampled chunk (<out>) and rollout (<out stem>_rollouts.html), and the "
                   "composition's; needs --checkpoint")
    p = sub.add_parser("train", help="train one policy on arm-task or MetaWorld demonstrations")
    p.add_argument("--suite", default="arm", choices=SUITES, help="the suite the tasks are of (default arm)")
    p.add_argument("--tasks", required=True, type=task_list,
                   help="comma-separated task names of the suite (e.g. cube-red,place-low or door-open,hammer)")
    p.add_argument("--policy", required=True, choices=POLICY_KINDS)
    p.add_argument("--budget", choices=BUDGETS, default=DEFAULT)
    p.add_argument("--seed", type=at_least(0), default=0)
    p.add_argument("--out", default=None,
                   help="checkpoint path (default build/checkpoints/<suite>_<policy>_s<seed>.pt)")
    p.add_argument("--demos", default=None,
                   help="folder of <task>.npz demonstrations (default: collect into build/demos)")
    add_train_mode(p)
    add_threads(p)
    p = sub.add_parser("adapt", help="adapt a pretrained multitask policy (arm or MetaWorld) to new tasks")
    p.add_argument("--suite", default="arm", choices=SUITES, help="the suite the checkpoint and tasks are of")
    p.add_argument("--checkpoint", required=True, help="a pretrained multitask checkpoint (python -m fdp_lite train)")
    p.add_argument("--strategy", required=True, choices=STRATEGIES)
    p.add_argument("--tasks", type=task_list, default=None,
                   help="comma-separated task names (default: the suite's held-out split; arm: cube-blue,place-high)")
    p.add_argument("--demos", type=at_least(1), default=10, help="demonstrations per task")
    p.add_argument("--old-demos", type=at_least(1), default=None,
                   help="new_module_anchored, new_module_gated, full_distill, full_replay: demonstrations per "
                        "pretraining task the retention term reads (observations only, but for full_replay; default "
                        "fdp_lite.pipeline.OLD_DEMOS)")
    p.add_argument("--retention", type=float, default=None,
                   help="new_module_anchored, new_module_gated, full_distill, full_replay: the retention term's "
                        "weight λ (default fdp_lite.pipeline.RETENTION)")
    p.add_argument("--copy", choices=COPIES, default="most_used",
                   help="an FDP new module: the component it copies (by router weight on the new tasks; all: every "
                        "one, new_module_gated only)")
    p.add_argument("--new-width", type=at_least(1), default=None,
                   help="an FDP new module: its width (default the components'; another width is drawn anew)")
    p.add_argument("--budget", choices=BUDGETS, default=DEFAULT)
    p.add_argument("--seed", type=at_least(0), default=0)
    p.add_argument("--out", default=None,
                   help="checkpoint path (default build/checkpoints/adapt_<policy>_<strategy>_s<seed>.pt)")
    add_train_mode(p)
    add_threads(p)
    p = sub.add_parser("reproduce", help="reproduce one of the paper's experiments")
    p.add_argument("experiment", choices=EXPERIMENTS)
    p.add_argument("--budget", choices=BUDGETS, default=DEFAULT)
    p.add_argument("--seeds", type=at_least(1), default=None,
                   help="training seeds (default the study's: 3; arm-regimes and metaworld-regimes 5)")
    p.add_argument("--regimes", default=None, help="arm-regimes, metaworld-regimes: the regimes to run, comma-"
                                                   "separated (default every one, in the declared order); "
                                                   "arm-regime-components, arm-regime-roles: the one regime "
                                                   "(default the one where FDP and DP separate most)")
    p.add_argument("--out", default=None, help="the results JSON (default, dashes as underscores: at the course "
                                                 "budget the committed data/results/<experiment>.json, at the "
                                                 "others build/results/<experiment>.json); a file there from "
                                                 "other settings is not overwritten")
    p.add_argument("--overwrite", action="store_true",
                   help="start a new table at --out even when the file there holds other results (they are lost)")
    p.add_argument("--pretrained", default=None, help="arm-adaptation, arm-adapt-tuning, arm-components, arm-demos, "
                                                      "metaworld-adaptation: the multitask results they start from "
                                                      "or reuse (default data/results/<suite>_multitask.json); "
                                                      "arm-regime-components, arm-regime-roles: the regimes "
                                                      "results (default data/results/arm_regimes.json)")
    p.add_argument("--jobs", type=at_least(1), default=2, help="(policy, seed) jobs run at once, one CPU thread each")
    p.add_argument("--executor", choices=("local", "ray"), default="local",
                   help="where the jobs run: local processes (default), or a Ray cluster (an optional install: "
                        "pip install ray)")
    p.add_argument("--address", default=None, help="with --executor ray: the cluster's address (default: start a "
                                                    "local Ray instance)")
    add_threads(p)
    return parser


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except KeyboardInterrupt as e:  # Ctrl-C: what was kept (a study says), no traceback
        print(f"{parser.prog} {args.command}: interrupted" + (f": {e}" if str(e) else ""), file=sys.stderr)
        return 130
    except (ValueError, OSError) as e:  # bad input, a broken file, a path that cannot be written: one line
        parser.error(str(e) if not isinstance(e, OSError) or not e.filename else
                     f"{e.filename}: {e.strerror or e}")


# -- the commands: each takes the parsed arguments and returns an exit code -----------------------
def course_command(args):
    from .course import NOTEBOOKS, run_course  # nbclient, nbformat: only for this command

    records = run_course(args.budget, args.only, args.inline_plots, args.dir or NOTEBOOKS, args.record_times)
    return 0 if all(r["status"] == "ok" for r in records) else 1


def grade_command(args):
    from .grade import catalogue, grade  # nbclient, nbformat: only for this command

    if args.list:
        rows = catalogue()
        if args.json:
            print(json.dumps(rows, indent=1, ensure_ascii=False))
        else:
            table(rows, title=f"{len(rows)} exercises")
        return 0
    if not args.notebook:
        raise ValueError("notebook: got none, expected a notebook path (or --list)")
    result = grade(args.notebook, args.budget, check_references=args.check_references)
    if args.json:
        print(json.dumps(result, indent=1, ensure_ascii=False))
    else:
        table([{**{k: r[k] for k in ("exercise", "status", "message")},
                **({"reference": r["reference"]["status"]} if "reference" in r else {})} for r in result["exercises"]],
              title=f"{result['notebook']}: {sum(r['status'] == 'passed' for r in result['exercises'])} of "
                    f"{len(result['exercises'])} exercises passed")
        if result["status"] != "ok":
            print(f"the notebook failed at {result['error']}")
    return 0 if result["passed"] else 1


def bench_command(args):
    import torch

    from . import bench

    torch.set_num_threads(args.threads)
    if args.adapt:
        from .studies.adapt_bench import adapt_training

        result = adapt_training(args.adapt)
        print(json.dumps(result, indent=2 if args.json else None))
        return 0
    result = bench.run(repeats=args.repeats, width=args.width, arm=not args.no_arm, train_modes=args.train_modes)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        for section in ("inference_ms_per_chunk", "denoiser_call_us_batch_1", "train_step_ms_batch_256", "ratios"):
            print(f"{section}: {json.dumps(result[section])}")
        for section in ("inference_ms_per_chunk", "train_step_ms_batch_256", "ratios"):
            print(f"arm recipe {section}: {json.dumps(result['arm_recipe'][section])}")
        for name, met in result["targets"].items():
            print(f"[{'met' if met else 'NOT met'}] {name}")
    return 0


def tasks_command(args):
    """Each arm task with its split and sizes."""
    from .envs import ACTION_DIM, OBS_DIM, OBS_LAYOUT, TASKS, arm, registry  # dm_control

    rows = [dict(name=t.name, split=t.split, description=t.description, obs_dim=OBS_DIM, action_dim=ACTION_DIM)
            for t in TASKS.values()]
    if args.json:
        print(json.dumps(dict(tasks=rows, splits={s: registry.task_names(s) for s in registry.SPLITS},
                              obs_layout={k: [v.start, v.stop] for k, v in OBS_LAYOUT.items()},
                              control_dt=arm.CONTROL_DT, max_steps=arm.MAX_STEPS), indent=2))
    else:
        for r in rows:
            print(f"{r['name']:<12} {r['split']:<9} obs {r['obs_dim']:>3}  action {r['action_dim']}  "
                  f"{r['description']}")
    return 0


def collect_command(args):
    """Record expert demonstrations of one task (arm or MetaWorld) into a .npz file."""
    from .data import collect

    try:
        summary = collect(args.task, args.episodes, args.seed, args.out, progress=not args.json)
    except RuntimeError as e:  # the expert never succeeded: nothing written
        print(f"error: {e}", file=sys.stderr)
        return 1
    summary.pop("demos")
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        table([{"task": summary["task"], "tried": summary["episodes_tried"], "successes": summary["successes"],
                "expert success": f"{summary['expert_success_rate']:.1%}", "transitions": summary["transitions"],
                "modes": " ".join(f"{k}:{v}" for k, v in summary["modes"].items()), "seconds": summary["seconds"]}],
              title=f"demonstrations written to {summary['out']}")
    return 0


def eval_command(args):
    """Success rates of a checkpoint (or the experts) on arm or MetaWorld tasks, with 95% intervals."""
    import numpy as np

    from .envs import resolve
    from .evaluate import evaluate, load_agent  # torch

    suite, tasks = resolve(args.tasks)  # tasks of one suite, checked before any episode
    if args.video:
        check_writable(args.video, "--video", folder=True)
    agent = load_agent(args.checkpoint)
    results = [evaluate(agent, t, args.episodes, args.seed, video_dir=args.video, progress=not args.json, suite=suite)
               for t in tasks]
    if args.json:
        print(json.dumps({"checkpoint": args.checkpoint, "seed": args.seed,
                          "results": [{k: r[k] for k in ("task", "episodes", "successes", "success_rate", "ci95",
                                                         "episode_lengths", "seconds", "videos")} for r in results]},
                         indent=2))
        return 0
    table([{"task": r["task"], "episodes": r["episodes"], "successes": r["successes"],
            "success": f"{r['success_rate']:.1%}", "95% CI": f"[{r['ci95'][0]:.1%}, {r['ci95'][1]:.1%}]",
            "mean length": round(float(np.mean(r["episode_lengths"])), 1), "seconds": r["seconds"]}
           for r in results],
          title=f"success of {args.checkpoint} (seeds {args.seed}..{args.seed + args.episodes - 1})")
    for r in results:
        for v in r["videos"]:
            print(f"video: {v}")
    return 0


def render_command(args):
    """The components pages with `--checkpoint PATH --components`, else one expert episode;
    either flag without the other is an error."""
    if args.components and args.checkpoint is None:
        raise ValueError("--components: got no --checkpoint, expected --checkpoint PATH (an FDP checkpoint) "
                         "with --components")
    if args.checkpoint is not None and not args.components:
        raise ValueError(f"--checkpoint: got {args.checkpoint!r} without --components, expected --components "
                         "with it (render without --checkpoint replays the scripted expert)")
    return render_components(args) if args.components else render_expert(args)


def render_expert(args):
    """One scripted-expert episode as a meshcat page."""
    from .envs import suite_of_task
    from .viz.replay import check_out, record_expert, replay_html  # meshcat, mujoco

    suite = suite_of_task(args.task)
    out = check_out(args.out, "--out")
    rec = record_expert(args.task, args.seed, suite)
    page = replay_html(rec, out)
    legend = ", ".join(f"{k}: rgb{tuple(round(c, 2) for c in v)}" for k, v in page.colors.items())
    print(f"{page.path}: {page.frames} frames at {page.fps} fps, {page.path.stat().st_size / 1e6:.1f} MB "
          f"(task {args.task}, seed {args.seed}, success {rec.success}, expert mode {rec.mode}; paths {legend})")
    return 0


def render_components(args):
    """The two pages of viz.components.components_html, and each rollout's success."""
    from .checkpoint import load_checkpoint  # torch
    from .envs import suite_of_task
    from .viz.components import components_html  # meshcat, mujoco
    from .viz.replay import check_out

    suite = suite_of_task(args.task)
    out = check_out(args.out, "--out")
    try:
        policy = load_checkpoint(args.checkpoint)
    except FileNotFoundError as e:
        raise ValueError(f"--checkpoint: got {args.checkpoint!r}, expected an existing checkpoint file") from e
    info = components_html(policy, args.task, args.seed, out, suite=suite)
    chunks_page, rollouts_page = info["files"]
    print(f"{chunks_page}: one sampled chunk's hand path per label ({len(info['labels'])} labels; task {args.task}, "
          f"seed {args.seed}), {chunks_page.stat().st_size / 1e6:.1f} MB")
    print(f"{rollouts_page}: the {len(info['labels'])} rollouts one after the other, {info['frames']} frames at "
          f"{info['fps']} fps, {rollouts_page.stat().st_size / 1e6:.1f} MB")
    for label in info["labels"]:
        rgb = tuple(round(c, 2) for c in info["colors"][label])
        print(f"{label}: success {info['success'][label]}, {info['steps'][label]} steps, path rgb{rgb}")
    return 0


def check_suite(name, tasks):
    """The Suite `name` if every task is of it, else a ValueError naming the ones that are not."""
    from .envs import suite, suite_of_task

    other = [t for t in tasks if suite_of_task(t).name != name]
    if other:
        raise ValueError(f"--tasks: got {', '.join(other)}, not tasks of the --suite {name!r} (pass --suite "
                         f"{suite_of_task(other[0]).name} for them)")
    return suite(name)


def train_command(args):
    """Train one policy on a suite's demonstrations; prints its log's summary as JSON."""
    import numpy as np
    import torch

    from .pipeline import train_policy

    torch.set_num_threads(args.threads)
    suite = check_suite(args.suite, args.tasks)
    log = train_policy(args.tasks, args.policy, args.budget, args.seed, args.out, args.demos,
                       settings=suite.train_settings(args.budget, mode=args.train_mode))
    last = log["val_mse"][-1]["mse"] if log["val_mse"] else None
    print(json.dumps({k: log[k] for k in ("policy", "tasks", "params", "steps", "train_seconds", "train_mode",
                                          "checkpoint")}
                     | {"final_loss": float(np.mean(log["loss"][-50:])), "final_val_mse": last}, indent=1))
    return 0


def adapt_command(args):
    """Adapt a pretrained multitask policy to new tasks; prints its log's summary as JSON."""
    import numpy as np
    import torch

    from .envs import suite
    from .pipeline import adapt_policy

    torch.set_num_threads(args.threads)
    s = check_suite(args.suite, args.tasks) if args.tasks else suite(args.suite)
    log = adapt_policy(args.checkpoint, args.strategy, args.tasks or s.task_names("adapt"), args.budget, args.seed,
                       args.out, demos=args.demos, mode=args.train_mode, copy=args.copy, new_width=args.new_width,
                       **{k: v for k, v in (("old_demos", args.old_demos), ("retention", args.retention))
                          if v is not None})
    last = log["val_mse"][-1]["mse"] if log["val_mse"] else None
    keys = ("policy", "strategy", "tasks", "pretrain_tasks", "params", "trainable_params", "steps", "train_seconds",
            "train_mode", "checkpoint")
    print(json.dumps({k: log[k] for k in keys} | {"final_loss": float(np.mean(log["loss"][-50:])),
                                                  "final_val_mse": last}, indent=1))
    return 0


def reproduce_command(args):
    """One of the paper's experiments (fdp_lite.studies), resumable; prints the table's summary."""
    import torch

    from . import studies

    torch.set_num_threads(args.threads)
    command = "python -m fdp_lite " + shlex.join(sys.argv[1:]) if sys.argv[1:2] == ["reproduce"] else None
    out = args.out or (RESULTS[args.experiment] if args.budget == "course" else None)  # None: build/results/
    options = {"seeds": args.seeds} if args.seeds is not None else {}
    if args.regimes is not None:
        from .studies.regimes import REGIMES, split_regimes

        options["regimes"] = split_regimes(args.regimes, REGIMES[EXPERIMENTS[args.experiment][1] or "arm"])
    result = studies.reproduce(args.experiment, budget=args.budget, out=out, pretrained=args.pretrained,
                               jobs_at_once=args.jobs, command=command, executor=args.executor,
                               address=args.address, overwrite=args.overwrite, **options)
    for line in studies.study(args.experiment).lines(result):
        print(line)
    return 0


COMMANDS = {"course": course_command, "grade": grade_command, "bench": bench_command, "tasks": tasks_command,
            "collect": collect_command,
            "eval": eval_command, "render": render_command, "train": train_command, "adapt": adapt_command,
            "reproduce": reproduce_command}
