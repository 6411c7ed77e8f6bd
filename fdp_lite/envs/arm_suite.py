"""The arm suite: six Kinova Jaco tasks built with dm_control (`registry`, `arm`, `experts`), and
the settings the course trains with on them.

Everything the course knows about the suite beyond the environments is here: the recipe and why,
the budget tables of training and of adaptation, the adaptation study's episode counts, and the
replay camera.
"""
import importlib
import os

from ..settings import Recipe
from .registry import ACTION_SPACES, OBS_DIM, OBS_LAYOUT, TASKS
from .suite import Suite

# Why the recipe: chosen on validation seeds (env seeds 50000..) and held-out demonstrations by
# `reproduce arm-recipe` (data/results/arm_recipe.json; DP, one seed, 20 episodes per task). From the
# base row (x0 prediction, relative end-effector targets, 200 demos, 4000 steps of batch 256: 66%),
# undoing x0 prediction cost the most (epsilon: 22%), then absolute actions (absolute joint targets
# 42%, absolute end-effector targets 44%); uniform window sampling (60%, reach 30%) is inside the
# ~±14-point band of a difference between two 80-episode rows, kept for reach's sake; 500 demos did
# not help at that step count (68%), 50 hurt (58%); DDPM-100 instead of DDIM-10 and a binary gripper
# did not help (59%, 65%); training longer helped the most (2000 / 8000 steps: 44 / 86%), relative
# *joint* targets beat relative end-effector ones (79% at 4000 steps; 90% at 8000) and simulate ~2x
# faster (no IK); 8 expert steps past each success helped (82%). At equal compute, 16000 steps of
# batch 128 beat 8000 of batch 256 (98% vs 90%) but exceed the 6-minute budget per policy; 12000
# steps of batch 128 fit it: 95%, and 98% with the 8 steps past success -- the recipe below.
RECIPE = Recipe(prediction="sample", action="joint_rel", obs="all", gripper="raw", balance=True, settle=8)
RECIPE_REASON = ("validation-seed success 97.5% (DP, reproduce arm-recipe row 'relative joint targets, 12000 "
                 "steps of batch 128, 8 steps past success'); x0 prediction, relative actions and more steps "
                 "mattered most (task-balanced windows: 6 points, within noise); see the comment above RECIPE in "
                 "fdp_lite.envs.arm_suite")

# Training and evaluation sizes: demonstrations per task, gradient steps, batch, evaluation episodes
# per task, validation-MSE measurements per run (why the course row: the recipe above).
BUDGET = {
    "fast": dict(demos=3, steps=20, batch=32, eval_episodes=2, val_points=2),
    "course": dict(demos=200, steps=12000, batch=128, eval_episodes=40, val_points=16),
    "full": dict(demos=500, steps=50000, batch=256, eval_episodes=100, val_points=25),
    # notebook 06's live FDP at the course budget: a few minutes on a laptop, not the command's
    # six; the notebook analyses the committed `course` checkpoints beside it
    "course-live": dict(demos=50, steps=1500, batch=128, eval_episodes=10, val_points=16),
}

# Adapting a pretrained policy to new tasks (`python -m fdp_lite adapt`): gradient steps, batch,
# learning rate, validation-MSE measurements. The course row was chosen on validation seeds by
# `reproduce arm-adapt-tuning` (data/results/arm_adapt_tuning.json; FDP new module, FDP full and DP
# full, 10 demos per new task): 1000 steps at lr 1e-3 had the best mean new-task success (0.50;
# 3000 steps at 1e-3: 0.48; at 1e-4: 0.41 and 0.13) and is 3x cheaper. The full row is not tuned.
ADAPT_BUDGET = {
    "fast": dict(steps=20, batch=32, lr=1e-3, val_points=2),
    "course": dict(steps=1000, batch=128, lr=1e-3, val_points=10),
    "full": dict(steps=3000, batch=256, lr=1e-3, val_points=20),
}

# The retaining strategies' own steps and learning rate (the course row above for every other one),
# chosen on validation seeds by `reproduce arm-adapt-tuning` (`choice_by_strategy` in
# data/results/arm_adapt_tuning.json: the best mean of new-task and old-task success among 1000 steps
# at lr 1e-3 or 3e-3 and 2000 steps at 1e-3, training at most 2 minutes)
ADAPT_OWN = {"course": {"fdp/new_module_anchored": dict(steps=1000, lr=1e-3),
                        "fdp/new_module_gated": dict(steps=1000, lr=3e-3),
                        "fdp/full_distill": dict(steps=1000, lr=3e-3), "dp/full_distill": dict(steps=2000, lr=1e-3),
                        "fdp/full_replay": dict(steps=1000, lr=3e-3), "dp/full_replay": dict(steps=1000, lr=1e-3)}}

# The retention weight λ of FDP's retaining new modules (fdp_lite.adapt), chosen on validation seeds
# by `reproduce arm-retention-tuning` (data/results/arm_retention_tuning.json): anchored λ = 1 (new
# 0.525, old 0.975; λ 0.1 and 10 lower on the new tasks, λ 0 loses the old ones: 0.375); gated λ = 0.1
# (old 1.00 at each of 0.1, 1, 10; new 0.45, 0.45, 0.425: the smaller of the tied two)
RETENTION = {"new_module_anchored": 1.0, "new_module_gated": 0.1}

# The adaptation study (`reproduce arm-adaptation`): demonstrations per new task, in the order they
# run (10 and 100 first: the retaining modules are measured against full fine-tuning there, so a run
# cut short has those whole), evaluation episodes per new task and per old task (the old tasks'
# forgetting, beyond the paper); at 100 demonstrations per new task only the rows the conclusions
# rest on (`repeated_only`: the study's REPEATED rows)
ADAPTATION = {"fast": dict(demos=(3,), episodes=2, old_episodes=2),
              "course": dict(demos=(10, 100, 50), repeated_only=(100,), episodes=40, old_episodes=40),
              "full": dict(demos=(10, 100, 50), repeated_only=(100,), episodes=100, old_episodes=100)}


def load(module):
    """fdp_lite.envs.<module> ("arm" or "experts", which import dm_control). dm_control picks its
    rendering backend when first imported: MuJoCo's headless EGL, unless MUJOCO_GL names another."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    return importlib.import_module(f"{__package__}.{module}")


class ArmSuite(Suite):
    def make_env(self, task, action_space=None, seed=None):
        space = self.check_action_space(action_space)
        return load("arm").make_env(self.check_task(task), seed=seed, action_space=space)

    def make_expert(self, task, seed=None, mode=None):
        return load("experts").make_expert(self.check_task(task), seed=seed, mode=mode)

    def policy_fields(self, recipe, obs_dim):
        r = self.check_recipe(recipe)
        space = "ee" if r.action.startswith("ee") else "joint"
        if r.action == "joint_rel":
            rel = tuple(range(OBS_LAYOUT["arm_qpos"].start, OBS_LAYOUT["arm_qpos"].stop)) + (-1,)
        elif r.action == "ee_rel":
            rel = (tuple(range(OBS_LAYOUT["pinch_pos"].start, OBS_LAYOUT["pinch_pos"].stop))
                   + (OBS_LAYOUT["hand_yaw"].start, -1))
        else:
            rel = ()
        obs_indices = () if r.obs == "all" else tuple(range(min(obs_dim, OBS_LAYOUT["rel_red"].start)))
        return dict(prediction=r.prediction, action_space=space, action_relative_to=rel,
                    binary_action_dims=(ACTION_SPACES[space] - 1,) if r.gripper == "binary" else (),
                    obs_indices=obs_indices)

    def demo_metadata(self):
        return {"obs_layout": {k: [v.start, v.stop] for k, v in OBS_LAYOUT.items()}}


ARM = ArmSuite(
    name="arm", title="arm", tasks={name: spec.split for name, spec in TASKS.items()}, obs_dim=OBS_DIM,
    action_spaces=dict(ACTION_SPACES), recipe=RECIPE, recipe_reason=RECIPE_REASON,
    recipe_actions=("joint_abs", "joint_rel", "ee_abs", "ee_rel"), recipe_obs=("all", "absolute"), budget=BUDGET,
    adapt_budget=ADAPT_BUDGET, adaptation=ADAPTATION, retention=RETENTION, adapt_own=ADAPT_OWN,
    multitask="one policy for the 4 pretraining arm tasks, no task id",
    camera=((0.75, -0.85, 0.6), (0.0, 0.0, 0.0)))
