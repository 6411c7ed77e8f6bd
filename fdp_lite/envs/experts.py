"""Scripted experts for the arm tasks: inverse kinematics at a few waypoints + a state machine.

Each expert plans a short list of stages.  A *move* stage solves IK once, on entry, for the pinch
site at a Cartesian waypoint with the hand pointing down (dm_control's
`inverse_kinematics.qpos_from_site_pose`, started from the arm's current configuration), then
commands a joint-space ramp from the current targets to that solution at a bounded joint speed;
it ends once the arm has arrived (or after a timeout).  A *grip* stage holds the arm and closes or
opens the fingers for a few steps.  The action is always absolute joint targets + a gripper
command, exactly what a learned policy outputs.

Multimodal demonstrations (`expert.mode`, drawn from the expert's seed per episode):
  cube-red, cube-blue  carry the brick around the left (0) or the right (1) of the straight line
                       to the pad, through an intermediate waypoint;
  place-low, place-high  grasp the brick across one pair of faces (0) or the other (1): the hand
                       turned by 90 degrees;
  reach                approach the target via a waypoint to its left (0) or right (1).
  stack                unimodal (mode 0).

`expert.phase` names the part of the task the current step belongs to (PHASES): approach (to the
brick, or reach's target), grasp (closing the fingers), carry (lift, carry, over the target),
place (down, release, retreat, hold), hold (reach's last stage).
"""
import numpy as np
from dm_control.utils.inverse_kinematics import qpos_from_site_pose

from .arm import BRICK_HALF, quat_yaw
from .registry import check_task

DOWN = np.array([0.0, 1.0, 0.0, 0.0])      # pinch site pointing down (world frame)
JOINT_SPEED = 0.6                          # rad/s of the commanded ramp (the actuator limit ~0.63)
HOVER = 0.10                               # approach height above a grasp / place point
GRASP_DZ = 0.008                           # pinch site this far above the brick centre to grasp
MULTIMODAL = ("cube-red", "cube-blue", "place-low", "place-high", "reach")
PHASES = ("approach", "grasp", "carry", "place", "hold")


def _quat_mul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def down_quat(yaw):
    """Pointing down, turned by `yaw` about the world z axis."""
    return _quat_mul(np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]), DOWN)


def brick_yaw(quat):
    """The brick's yaw about z, folded into [-pi/4, pi/4) (a cube looks the same every 90 deg)."""
    return (quat_yaw(quat) + np.pi / 4) % (np.pi / 2) - np.pi / 4


class Expert:
    """A scripted expert for one task; `reset(env)` at each episode, then `act(env)` per step.
    `mode` fixes every episode's mode (0 or 1 on a multimodal task, 0 on stack); None draws it."""

    def __init__(self, name, seed=None, mode=None):
        self.name = check_task(name)
        modes = (0, 1) if self.name in MULTIMODAL else (0,)
        if mode is not None and mode not in modes:
            raise ValueError(f"mode: got {mode!r} for {self.name!r}, expected None or one of {modes}")
        self.seed, self.fixed_mode = seed, mode
        self._rng = np.random.default_rng(seed)
        self.mode = 0
        self.stages = []
        self.stage = 0
        self.ik_calls = 0

    # ---- planning ------------------------------------------------------------------------
    def reset(self, env):
        """Plan the episode from the env's current (just reset) state; draws this episode's mode."""
        if env.name != self.name:
            raise ValueError(f"env: got task {env.name!r}, expected {self.name!r}")
        self.mode = int(self._rng.integers(2)) if self.name in MULTIMODAL else 0
        if self.fixed_mode is not None:  # drawn all the same: the rest of the episode's draws stay as they were
            self.mode = self.fixed_mode
        self._q_cmd = env.arm_qpos()
        self._q_goal = self._q_cmd.copy()
        self._grip = -1.0
        self.stage, self._k, self.ik_calls = -1, 0, 0
        self._place_from = None  # the stage index where placing starts (set when the place stage is planned)
        self.stages = self._plan(env)
        self._next_stage(env)

    def _plan(self, env):
        n = self.name
        if n == "reach":
            tgt = env.target_pos.copy()
            start = env.ee_pos()
            mid = 0.5 * (start + tgt)
            side = -1.0 if self.mode == 0 else 1.0
            via = mid + np.array([side * 0.09, 0.0, 0.04])
            return [("move", via, 0.0, 25), ("move", tgt, 0.0, 40), ("hold", 30)]
        brick = "blue" if n == "cube-blue" else "red"
        yaw_extra = (np.pi / 2 if self.mode == 1 else 0.0) if n.startswith("place-") else 0.0
        st = [("approach", brick, yaw_extra)]
        if n.startswith("cube-"):
            st.append(("via", brick))
        st.append(("place", None))
        return st

    def _expand(self, env, stage):
        """Turn a high-level stage into low-level ones, using the env's state at that moment."""
        kind = stage[0]
        if kind == "approach":
            _, brick, yaw_extra = stage
            b = env.brick_pos(brick)
            yaw = brick_yaw(env.brick_quat(brick)) + yaw_extra
            self._yaw = yaw
            g = b + (0, 0, GRASP_DZ)
            # carry height: clear of the target (a pedestal may be 15 cm high) and other bricks
            self._carry_z = max(g[2] + HOVER, env.target_pos[2] + BRICK_HALF + 0.09)
            return [("move", g + (0, 0, HOVER), -1.0, 40, yaw), ("move", g + (0, 0, 0.03), -1.0, 20, yaw),
                    ("move", g, -1.0, 10, yaw), ("grip", 1.0, 32),
                    ("move", g + (0, 0, 0.04), 1.0, 10, yaw),
                    ("move", np.r_[g[:2], self._carry_z], 1.0, 30, yaw)]
        if kind == "via":
            b = env.ee_pos()
            t = env.target_pos
            mid = 0.5 * (b[:2] + t[:2])
            d = t[:2] - b[:2]
            perp = np.array([-d[1], d[0]]) / (np.linalg.norm(d) + 1e-9)
            side = 1.0 if self.mode == 0 else -1.0
            via = np.r_[mid + side * 0.08 * perp, b[2]]
            return [("move", via, 1.0, 30, self._yaw)]
        if kind == "place":
            self._place_from = self.stage + 1  # after the move over the target: down, release, retreat, hold
            t = env.target_pos.copy()
            p = t + (0, 0, BRICK_HALF + GRASP_DZ + 0.004)
            return [("move", np.r_[p[:2], self._carry_z], 1.0, 40, self._yaw),
                    ("move", p + (0, 0, 0.03), 1.0, 25, self._yaw), ("move", p, 1.0, 10, self._yaw),
                    ("grip", -1.0, 6), ("move", p + (0, 0, 0.08), -1.0, 30, self._yaw), ("hold", 30)]
        return [stage]

    def _next_stage(self, env):
        self.stage += 1
        while self.stage < len(self.stages):
            s = self.stages[self.stage]
            if s[0] in ("approach", "via", "place"):
                self.stages[self.stage:self.stage + 1] = self._expand(env, s)
                continue
            break
        self._k = 0
        if self.stage >= len(self.stages):
            return
        s = self.stages[self.stage]
        if s[0] == "move":
            pos, grip, _ = s[1], s[2], s[3]
            yaw = s[4] if len(s) > 4 else 0.0
            self._q_goal = self._ik(env, pos, yaw)
            self._grip = grip if grip != 0.0 else self._grip
        elif s[0] == "grip":
            self._grip = s[1]

    def _ik(self, env, pos, yaw):
        self.ik_calls += 1
        r = qpos_from_site_pose(env.physics, env.pinch_site_name, target_pos=pos,
                                target_quat=down_quat(yaw), joint_names=env.arm_joint_names,
                                max_steps=100)
        return env.arm_joints_of(r.qpos)

    @property
    def phase(self):
        """The phase (one of PHASES) of the step `act` is about to take."""
        s = self.stages[min(self.stage, len(self.stages) - 1)]
        if self.name == "reach":
            return "hold" if s[0] == "hold" else "approach"
        if self._place_from is not None and self.stage >= self._place_from:
            return "place"
        if s[0] == "grip" and s[1] > 0:
            return "grasp"
        return "carry" if self._grip > 0 else "approach"

    # ---- acting --------------------------------------------------------------------------
    def act(self, env):
        """The action (7,) for this control step: arm joint targets + gripper command."""
        if self.stage < len(self.stages):
            s = self.stages[self.stage]
            self._k += 1
            if s[0] == "move":
                step = JOINT_SPEED * env.control_dt
                self._q_cmd = self._q_cmd + np.clip(self._q_goal - self._q_cmd, -step, step)
                arrived = (np.max(np.abs(self._q_cmd - self._q_goal)) < 1e-9
                           and (np.max(np.abs(env.arm_qpos() - self._q_goal)) < 0.02
                                or np.linalg.norm(env.ee_pos() - s[1]) < 0.006))
                if arrived or self._k >= s[3]:
                    self._next_stage(env)
            elif s[0] == "grip" and s[1] > 0:
                # closing: done once the fingers have stopped (holding the brick)
                if (self._k >= 6 and np.max(env.finger_speeds()) < 0.05) or self._k >= s[2]:
                    self._next_stage(env)
            elif s[0] in ("grip", "hold"):
                if self._k >= s[-1]:
                    self._next_stage(env)
        return np.r_[self._q_cmd, self._grip].astype(np.float64)


def make_expert(name, seed=None, mode=None):
    """The scripted expert of task `name`; `seed` draws its per-episode modes (`mode`: one for every episode)."""
    return Expert(name, seed=seed, mode=mode)
