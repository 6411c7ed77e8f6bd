"""A suite of tasks as one object, registered by name.

    from fdp_lite.envs import resolve, suite, suite_of_task
    arm = suite("arm")                                  # by name
    mw, names = resolve("door-open,hammer")             # from the tasks a command is given (one suite)
    suite_of_task("cube-red")                           # the arm suite
    env = mw.make_env("door-open"); expert = mw.make_expert("door-open", seed=0)

A `Suite` holds everything the course knows about one benchmark: its tasks and splits, the
observation size, the action spaces its environments read, how to build an environment and a
scripted expert, the recipe and budget tables the course trains with, the adaptation study's
episode counts and the camera a replay starts from. A command resolves the suite once, from its
tasks, and passes it down. A third suite is one module defining a `Suite` plus one line in
REGISTRY.
"""
import importlib
from dataclasses import dataclass

from ..budget import row
from ..settings import Recipe, TrainSettings

# suite name -> "module:attribute" of its Suite (imported when first asked for)
REGISTRY = {"arm": "fdp_lite.envs.arm_suite:ARM", "metaworld": "fdp_lite.envs.metaworld_suite:METAWORLD"}
_LOADED = {}


@dataclass(frozen=True, eq=False)
class Suite:
    """One benchmark (see the module docstring). Subclasses build environments and experts."""
    name: str
    title: str                      # how messages name it: "arm", "MetaWorld"
    tasks: dict                     # task name -> split ("pretrain", "adapt"); registry order
    obs_dim: int
    action_spaces: dict             # action space -> action dim; the first is the suite's default
    recipe: Recipe                  # the course's recipe on this suite
    recipe_reason: str              # why (where the study that chose it is)
    recipe_actions: tuple           # the Recipe.action values the suite's environments can execute
    recipe_obs: tuple               # the Recipe.obs values the suite's observations have
    budget: dict                    # budget row -> demos, steps, batch, eval_episodes, val_points
    adapt_budget: dict              # budget row -> steps, batch, lr, val_points (adapting to new tasks)
    adaptation: dict                # budget -> demos per new task (tuple), episodes per new task, per old task
    multitask: str                  # what the multitask comparison trains
    camera: tuple = ((1.2, -1.2, 0.9), (0.0, 0.0, 0.0))  # a replay's camera position and the point it looks at
    adapt_own: dict = None          # budget -> {"<kind>/<strategy>": steps, lr}: a strategy's own adaptation setting
    retention: dict = None          # strategy -> its retention weight λ, as the suite's retention tuning chose
    collect_until: bool = False     # collect: try until `episodes` successes (else exactly `episodes` tries)
    videos: bool = True             # whether the evaluator can record its episodes as videos (env.render)
    # the version of the suite's demonstrations: cached files are named by it, and what was trained or
    # scored on older ones is not reused (studies); v2: the arm's 55-dim observation and ee actions
    demos_version: int = 2

    # -- tasks ------------------------------------------------------------------------------------
    def task_names(self, split=None):
        """The task names (registry order), all of them or those of one split."""
        splits = sorted(set(self.tasks.values()))
        if split is not None and split not in splits:
            raise ValueError(f"split: got {split!r}, expected one of: {', '.join(splits)}")
        return [t for t, s in self.tasks.items() if split is None or s == split]

    def check_task(self, task):
        """`task` if it is one of this suite's tasks, else a ValueError listing them."""
        if task not in self.tasks:
            raise ValueError(f"task: got {task!r}, expected {_article(self.title)} {self.title} task: "
                             f"{', '.join(self.tasks)}")
        return task

    def split_of(self, task):
        return self.tasks[self.check_task(task)]

    def check_action_space(self, action_space=None):
        """`action_space` (None: the suite's default) if the suite's environments read it, else a ValueError."""
        if action_space is None:
            return next(iter(self.action_spaces))
        if action_space not in self.action_spaces:
            raise ValueError(f"action_space: got {action_space!r} for the {self.title} suite, expected one of "
                             f"{', '.join(self.action_spaces)}")
        return action_space

    # -- settings ---------------------------------------------------------------------------------
    def train_settings(self, budget, **changes):
        """The TrainSettings of budget row `budget` of the suite's table, with `changes` applied."""
        b = row(self.budget, budget)
        return TrainSettings(**{"demos": b["demos"], "steps": b["steps"], "batch": b["batch"],
                                "val_points": b["val_points"], **changes})

    def adapt_settings(self, budget, demos, kind=None, strategy=None, **changes):
        """The TrainSettings of adapting with `demos` demonstrations per new task, budget row `budget`;
        a (kind, strategy) with a setting of its own at that budget (`adapt_own`) gets its steps and lr."""
        b = row(self.adapt_budget, budget)
        own = (self.adapt_own or {}).get(budget, {}).get(f"{kind}/{strategy}", {})
        return TrainSettings(**{"demos": demos, "steps": b["steps"], "batch": b["batch"], "lr": b["lr"],
                                "val_points": b["val_points"], **own, **changes})

    def retention_of(self, strategy, default=None):
        """The retention weight λ `strategy` adapts with on this suite (its `retention` row), else `default`."""
        return (self.retention or {}).get(strategy, default)

    def eval_episodes(self, budget):
        return row(self.budget, budget)["eval_episodes"]

    def policy_fields(self, recipe, obs_dim):
        """The PolicyConfig fields a recipe sets (action space, relative dims, obs dims, target)."""
        raise NotImplementedError

    def check_recipe(self, recipe):
        for name, allowed in (("action", self.recipe_actions), ("obs", self.recipe_obs)):
            if getattr(recipe, name) not in allowed:
                raise ValueError(f"recipe {name}: got {getattr(recipe, name)!r} for the {self.title} suite, expected "
                                 f"one of {', '.join(allowed)}")
        return recipe

    # -- environments -----------------------------------------------------------------------------
    def make_env(self, task, action_space=None, seed=None):
        raise NotImplementedError

    def make_expert(self, task, seed=None, mode=None):
        """The scripted expert of `task`; `seed` draws its per-episode choices, `mode` fixes the
        way it does the task where it has several (None: drawn per episode)."""
        raise NotImplementedError

    def demo_metadata(self):
        """What a demonstration file of this suite records about it (beside what every file records)."""
        return {}

    def __repr__(self):
        return f"Suite({self.name!r}: {len(self.tasks)} tasks)"

    def __reduce__(self):  # pickled by name: worker processes look the suite up again
        return (suite, (self.name,))


def _article(word):
    return "an" if word[0].lower() in "aeiou" else "a"


def suite(name):
    """The Suite registered as `name` (a Suite is returned as it is), else a ValueError naming the suites."""
    if isinstance(name, Suite):
        return name
    if name not in REGISTRY:
        raise ValueError(f"suite: got {name!r}, expected one of {', '.join(REGISTRY)}")
    if name not in _LOADED:
        module, attribute = REGISTRY[name].split(":")
        _LOADED[name] = getattr(importlib.import_module(module), attribute)
    return _LOADED[name]


def suites():
    """Every registered Suite, in registry order."""
    return [suite(n) for n in REGISTRY]


def suite_of_task(task, given=None):
    """The Suite a task name belongs to, else a ValueError listing every suite's tasks. `given`: the
    Suite (or its name) a caller has already resolved, returned as it is (the task is not looked up again)."""
    if given is not None:
        return suite(given)
    for s in suites():
        if task in s.tasks:
            return s
    raise ValueError(f"task: got {task!r}, expected " + " or ".join(
        f"{_article(s.title)} {s.title} task ({', '.join(s.tasks)})" for s in suites()))


def resolve(tasks):
    """(the Suite, the task names) of comma-separated or listed task names, all of one suite;
    a ValueError for an unknown task, none, or tasks of two suites."""
    names = [t.strip() for t in (tasks.split(",") if isinstance(tasks, str) else tasks) if t.strip()]
    if not names:
        raise ValueError(f"tasks: got {tasks!r}, expected one or more task names")
    found = {suite_of_task(t).name for t in names}
    if len(found) > 1:
        titles = [suite(n).title for n in REGISTRY if n in found]
        raise ValueError(f"tasks: got {names}, tasks of the {' and '.join(titles)} suites, expected tasks of one suite")
    return suite(found.pop()), names
