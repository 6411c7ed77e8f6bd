"""Command line: python -m fdp_lite {course, bench, tasks, collect, eval, render, train, reproduce}."""
import argparse
import json
import sys

from .budget import BUDGETS, DEFAULT


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m fdp_lite", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("course", help="execute every notebook in order into build/notebooks/")
    p.add_argument("--budget", choices=BUDGETS, default=DEFAULT)
    p.add_argument("--only", help="notebook prefixes, comma-separated (e.g. 02 or 01,03)")
    p.add_argument("--dir", default=None, help="folder of notebooks (default: the course's notebooks/)")
    p.add_argument("--inline-plots", action="store_true",
                   help="embed rerun viewers in the executed notebooks (~23 MB each); default: .rrd files only")
    p = sub.add_parser("bench", help="performance figures, measured side by side")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.add_argument("--repeats", type=int, default=30)
    p.add_argument("--width", type=int, default=None, help="component width (default 256)")
    p.add_argument("--no-arm", action="store_true", help="skip the arm-task evaluation entry (about 20 s)")
    # the arm tasks (dm_control): each command's work lives in fdp_lite.envs.commands
    p = sub.add_parser("tasks", help="list the arm tasks with their split and sizes")
    p.add_argument("--json", action="store_true")
    p = sub.add_parser("collect", help="record scripted-expert demonstrations of one task")
    p.add_argument("--task", required=True)
    p.add_argument("--episodes", type=int, required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="demonstration file to write (.npz)")
    p.add_argument("--json", action="store_true")
    p = sub.add_parser("eval", help="success rates of a checkpoint (or 'expert') on arm tasks, batched")
    p.add_argument("--checkpoint", required=True, help="a policy checkpoint, or 'expert' for the scripted experts")
    p.add_argument("--tasks", required=True, help="comma-separated task names")
    p.add_argument("--episodes", type=int, default=40)
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--video", default=None, help="write an mp4 of the first episodes to this folder")
    p.add_argument("--json", action="store_true")
    p = sub.add_parser("render", help="a meshcat replay of one expert episode (or, with --checkpoint and "
                       "--components, of each FDP component), as offline HTML")
    p.add_argument("--task", required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="the .html file to write (under build/)")
    p.add_argument("--checkpoint", default=None, help="an FDP checkpoint (with --components)")
    p.add_argument("--components", action="store_true",
                   help="each component's sampled chunk (<out>) and rollout (<out stem>_rollouts.html), and the "
                   "composition's; needs --checkpoint")
    p = sub.add_parser("train", help="train one policy on arm-task demonstrations")
    p.add_argument("--suite", default="arm")
    p.add_argument("--tasks", required=True, help="comma-separated task names")
    p.add_argument("--policy", required=True, choices=("dp", "fdp", "sdp", "mode"))
    p.add_argument("--budget", choices=BUDGETS, default=DEFAULT)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="checkpoint path (default build/checkpoints/arm_<policy>_s<seed>.pt)")
    p.add_argument("--demos", default=None, help="folder of <task>.npz demonstrations (default: collect into build/demos)")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (small networks: 1 is fastest and steady)")
    p = sub.add_parser("reproduce", help="reproduce one of the paper's experiments")
    p.add_argument("experiment", choices=("arm-multitask", "arm-recipe"))
    p.add_argument("--budget", choices=BUDGETS, default=DEFAULT)
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--out", default=None, help="the results JSON (default data/results/arm_multitask.json, "
                                                 "or data/results/arm_recipe.json for arm-recipe)")
    p.add_argument("--jobs", type=int, default=2, help="(policy, seed) jobs run at once, one CPU thread each")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (small networks: 1 is fastest and steady)")
    args = parser.parse_args(argv)

    if args.command in ("train", "reproduce"):
        import torch

        from . import experiments

        if args.threads < 1:
            parser.error(f"--threads: got {args.threads}, expected >= 1")
        torch.set_num_threads(args.threads)

        try:
            return getattr(experiments, f"{args.command}_command")(args)
        except (ValueError, FileNotFoundError) as e:
            parser.error(str(e))

    if args.command in ("tasks", "collect", "eval", "render"):
        from .envs import commands

        try:
            return getattr(commands, args.command)(args)
        except ValueError as e:
            parser.error(str(e))

    if args.command == "course":
        from .course import NOTEBOOKS, run_course

        try:
            records = run_course(args.budget, args.only, args.inline_plots, args.dir or NOTEBOOKS)
        except ValueError as e:
            parser.error(str(e))
        return 0 if all(r["status"] == "ok" for r in records) else 1
    if args.command == "bench":
        from . import bench

        if args.repeats < 1:
            parser.error(f"--repeats: got {args.repeats}, expected >= 1")
        if args.width is not None and args.width < 8:
            parser.error(f"--width: got {args.width}, expected >= 8")
        result = bench.run(repeats=args.repeats, width=args.width, arm=not args.no_arm)
        if args.json:
            print(json.dumps(result, indent=2))
        else:
            for section in ("inference_ms_per_chunk", "denoiser_call_us_batch_1", "train_step_ms_batch_256", "ratios",
                            "targets"):
                print(f"{section}: {json.dumps(result[section])}")
        return 0


if __name__ == "__main__":
    sys.exit(main())
