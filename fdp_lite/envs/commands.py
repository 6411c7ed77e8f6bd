"""The arm-task commands of `python -m fdp_lite`: each takes the parsed arguments and returns an
exit code; a ValueError becomes a usage error naming the bad argument. The work lives with the
module it belongs to."""


def tasks(args):
    from .registry import tasks_command
    return tasks_command(args)


def collect(args):
    from ..data import collect_command
    return collect_command(args)


def eval(args):  # noqa: A001 - the command's name
    from ..evaluate import eval_command
    return eval_command(args)


def render(args):
    from ..viz.replay import render_command
    return render_command(args)
