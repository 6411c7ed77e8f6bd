"""The arm-task commands of `python -m fdp_lite`: each takes the parsed arguments and returns an
exit code; a ValueError becomes a usage error naming the bad argument."""


def tasks(args):
    raise NotImplementedError("tasks: written with the arm tasks")


def collect(args):
    raise NotImplementedError("collect: written with fdp_lite.data")


def eval(args):  # noqa: A001 - the command's name
    raise NotImplementedError("eval: written with fdp_lite.evaluate")


def render(args):
    raise NotImplementedError("render: written with the meshcat replay")
