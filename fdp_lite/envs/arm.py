"""The course's robot world: a Kinova Jaco arm and hand (as dm_control ships them) at a table.

One scene family, one observation and action layout for every task (see `registry.TASKS`):

* Scene: dm_control's manipulation arena, the Jaco arm at (0, 0.4, 0) with its three-finger hand,
  up to two 4 cm bricks (red, blue; free bodies), and the task's target: a flat coloured pad on
  the table (cube-*), a box pedestal 5 or 15 cm high (place-*), a point in the air (reach) or the
  top of the blue brick (stack).  Initial brick / target positions are drawn from the seed.
* Action (7,): absolute joint-position targets for the 6 arm joints (radians) + 1 gripper
  command in [-1, 1] (+1 closes, -1 opens).  Inside `step` a P-controller, run at every physics
  substep, turns the targets into commands for dm_control's Jaco joint-velocity actuators
  (clipped to the actuator limits); the gripper command scales the finger velocity actuators.
* Observation (OBS_DIM = 32, float32), layout in `OBS_LAYOUT`:
    arm_qpos 0:6    arm joint angles (rad)
    hand_qpos 6:9   finger joint angles (rad)
    pinch_pos 9:12  pinch-site (tool centre) position (m, world frame)
    red_pos 12:15, red_quat 15:19    red brick pose (absent: pos (0, 0, -0.1), quat 0)
    blue_pos 19:22, blue_quat 22:26  blue brick pose (absent: same)
    target_pos 26:29  where the task wants things: pad / pedestal top surface centre, reach
                      point, or the blue brick's top face (stack)
    target_rgb 29:32  the target's colour feature: red pad (1,0,0), blue pad (0,0,1), pedestal
                      (1,1,0), reach point (0,1,0), stack (1,0,1)
  Tasks are identified from the observation: bricks present, target colour and target height.
* Success is a task predicate checked at every control step (brick resting on its target and
  released, or the pinch site within 2.5 cm of the reach point); an episode ends on success or
  after `max_steps` control steps.
"""
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from dm_control import mjcf  # noqa: E402
from dm_control.entities.manipulators import kinova  # noqa: E402
from dm_control.manipulation.shared import arenas  # noqa: E402

from .registry import check_task  # noqa: E402

CONTROL_DT = 0.04          # seconds per control step
PHYSICS_DT = 0.004         # physics timestep (10 substeps per control step)
MAX_STEPS = 250            # control steps per episode (10 s)
ACTION_DIM = 7
ARM_OFFSET = (0.0, 0.4, 0.0)
BRICK_HALF = 0.02          # bricks are 4 cm cubes
PAD_RADIUS = 0.05
PEDESTAL_HALF = 0.035      # pedestal top is 7 cm square
PEDESTAL_HEIGHT = {"place-low": 0.05, "place-high": 0.15}
KP = 10.0                  # P gain from joint-position error (rad) to joint velocity (rad/s)
FINGER_SPEED = 5.0         # finger velocity at |gripper command| = 1 (the actuators' limit)
ABSENT_POS = np.array([0.0, 0.0, -0.1])

OBS_LAYOUT = {
    "arm_qpos": slice(0, 6),
    "hand_qpos": slice(6, 9),
    "pinch_pos": slice(9, 12),
    "red_pos": slice(12, 15),
    "red_quat": slice(15, 19),
    "blue_pos": slice(19, 22),
    "blue_quat": slice(22, 26),
    "target_pos": slice(26, 29),
    "target_rgb": slice(29, 32),
}
OBS_DIM = 32

TARGET_RGB = {"cube-red": (1, 0, 0), "cube-blue": (0, 0, 1), "place-low": (1, 1, 0),
              "place-high": (1, 1, 0), "reach": (0, 1, 0), "stack": (1, 0, 1)}
BRICKS = {"cube-red": ("red", "blue"), "cube-blue": ("red", "blue"), "place-low": ("red",),
          "place-high": ("red",), "reach": (), "stack": ("red", "blue")}
COLOURS = {"red": (0.85, 0.1, 0.1, 1), "blue": (0.1, 0.2, 0.85, 1)}

# the arm's home configuration: pinch site at (0, 0.15, 0.25), pointing down (found by IK once)
HOME_QPOS = None


def _build_model(name):
    """The task's MJCF model (arena + Jaco arm + hand + bricks + target) and handles into it."""
    arena = arenas.Standard()
    arena.mjcf_model.option.timestep = PHYSICS_DT
    arena.mjcf_model.option.noslip_iterations = 3
    arm = kinova.JacoArm()
    hand = kinova.JacoHand(use_pinch_site_as_tcp=True)
    arm.attach(hand)
    arena.attach_offset(arm, offset=ARM_OFFSET)
    wb = arena.mjcf_model.worldbody
    wb.add("camera", name="front", pos=(0.0, -0.75, 0.55), xyaxes=(1, 0, 0, 0, 0.6, 0.8))
    for colour in BRICKS[name]:
        body = wb.add("body", name=f"brick_{colour}", pos=(0, 0, BRICK_HALF))
        body.add("freejoint", name=f"brick_{colour}_joint")
        body.add("geom", name=f"brick_{colour}_geom", type="box", size=[BRICK_HALF] * 3,
                 rgba=COLOURS[colour], mass=0.05, friction=(1.5, 0.01, 0.001),
                 condim=4)
    rgba = tuple(TARGET_RGB[name]) + (0.6,)
    if name.startswith("cube-"):
        body = wb.add("body", name="target", mocap=True, pos=(0, 0, 0))
        body.add("geom", type="cylinder", size=(PAD_RADIUS, 0.001), pos=(0, 0, 0.001),
                 rgba=rgba, contype=0, conaffinity=0)
    elif name.startswith("place-"):
        h = PEDESTAL_HEIGHT[name]
        body = wb.add("body", name="target", mocap=True, pos=(0, 0, 0))
        body.add("geom", type="box", size=(PEDESTAL_HALF, PEDESTAL_HALF, h / 2), pos=(0, 0, h / 2),
                 rgba=(0.6, 0.6, 0.3, 1), friction=(1.5, 0.01, 0.001))
        body.add("geom", type="box", size=(PEDESTAL_HALF, PEDESTAL_HALF, 0.001),
                 pos=(0, 0, h + 0.001), rgba=rgba, contype=0, conaffinity=0)
    elif name == "reach":
        body = wb.add("body", name="target", mocap=True, pos=(0, 0, 0.15))
        body.add("geom", type="sphere", size=(0.02,), rgba=rgba, contype=0, conaffinity=0)
    return arena, arm, hand


class ArmEnv:
    """One arm task.  See the module docstring for the scene, observation and action."""

    obs_dim = OBS_DIM
    action_dim = ACTION_DIM
    control_dt = CONTROL_DT
    max_steps = MAX_STEPS
    OBS_LAYOUT = OBS_LAYOUT

    def __init__(self, name, seed=None, image=False):
        self.name = check_task(name)
        self.image = bool(image)
        self._arena, self._arm, self._hand = _build_model(name)
        self.physics = mjcf.Physics.from_mjcf_model(self._arena.mjcf_model)
        self._m, self._d = self.physics.model.ptr, self.physics.data.ptr
        p = self.physics
        self.arm_joint_names = [j.full_identifier for j in self._arm.joints]
        self.pinch_site_name = self._hand.pinch_site.full_identifier
        self._arm_q = np.array(p.bind(self._arm.joints).qposadr)
        self._arm_v = np.array(p.bind(self._arm.joints).dofadr)
        self._arm_act = np.array(p.bind(self._arm.actuators).element_id)
        self._hand_q = np.array(p.bind(self._hand.joints).qposadr)
        self._hand_act = np.array(p.bind(self._hand.actuators).element_id)
        self._vmax = self._m.actuator_ctrlrange[self._arm_act, 1].copy()
        self._pinch = p.bind(self._hand.pinch_site).element_id
        self._brick_q = {}
        for c in BRICKS[name]:
            self._brick_q[c] = self._m.jnt_qposadr[self._m.joint(f"brick_{c}_joint").id]
        self._target_mocap = None
        if name != "stack":
            bid = self._m.body("target").id
            self._target_mocap = self._m.body_mocapid[bid]
        self._n_sub = int(round(CONTROL_DT / PHYSICS_DT))
        self._rng = np.random.default_rng(seed)
        self._q_target = np.zeros(6)
        self._grip = -1.0
        self.target_pos = np.zeros(3)
        self.t = 0
        self.success = False
        self.seed = seed
        global HOME_QPOS
        if HOME_QPOS is None:
            HOME_QPOS = self._solve_home()
        self.reset(seed)

    # ---- helpers -------------------------------------------------------------------------
    def _solve_home(self):
        from dm_control.utils.inverse_kinematics import qpos_from_site_pose
        # a bent, elbow-up start so IK lands on a sensible branch
        q0 = np.array([0.0, 3.6, 1.0, 4.2, 1.4, 0.0])
        self._d.qpos[self._arm_q] = q0
        mujoco.mj_forward(self._m, self._d)
        r = qpos_from_site_pose(self.physics, self.pinch_site_name, target_pos=(0.0, 0.15, 0.25),
                                target_quat=(0, 1, 0, 0), joint_names=self.arm_joint_names,
                                max_steps=300)
        return np.array(r.qpos[self._arm_q])

    def _brick_pos(self, colour):
        a = self._brick_q.get(colour)
        return None if a is None else self._d.qpos[a:a + 3]

    def ee_pos(self):
        """The pinch-site (tool centre) position, (3,)."""
        return self._d.site_xpos[self._pinch].copy()

    def arm_qpos(self):
        return self._d.qpos[self._arm_q].copy()

    def hand_qpos(self):
        return self._d.qpos[self._hand_q].copy()

    # ---- episode -------------------------------------------------------------------------
    def reset(self, seed=None):
        """Start an episode; `seed` fixes it (same seed -> same episode), else the env's stream."""
        rng = np.random.default_rng(seed) if seed is not None else self._rng
        m, d = self._m, self._d
        mujoco.mj_resetData(m, d)
        q = HOME_QPOS + rng.uniform(-0.05, 0.05, 6)
        d.qpos[self._arm_q] = q
        self._q_target = q.copy()
        self._grip = -1.0
        # object positions: bricks and the target apart from each other
        n = len(BRICKS[self.name]) + (1 if self.name in ("cube-red", "cube-blue", "place-low",
                                                           "place-high") else 0)
        # (the open hand spans ~12 cm: keep a pedestal well away from the brick it must grasp)
        gap = 0.15 if self.name.startswith("place-") else 0.11
        pts = []
        while len(pts) < n:
            p = rng.uniform((-0.14, -0.08), (0.14, 0.10))
            if all(np.linalg.norm(p - o) > gap for o in pts):
                pts.append(p)
        for i, c in enumerate(BRICKS[self.name]):
            a = self._brick_q[c]
            yaw = rng.uniform(-0.3, 0.3)
            d.qpos[a:a + 3] = (pts[i][0], pts[i][1], BRICK_HALF)
            d.qpos[a + 3:a + 7] = (np.cos(yaw / 2), 0, 0, np.sin(yaw / 2))
        if self.name.startswith("cube-"):
            self.target_pos = np.array([pts[-1][0], pts[-1][1], 0.0])
        elif self.name.startswith("place-"):
            self.target_pos = np.array([pts[-1][0], pts[-1][1], PEDESTAL_HEIGHT[self.name]])
        elif self.name == "reach":
            self.target_pos = rng.uniform((-0.14, -0.08, 0.06), (0.14, 0.10, 0.25))
        if self._target_mocap is not None:
            # the pad / pedestal body stands on the table; the reach marker sits at the target
            d.mocap_pos[self._target_mocap] = (self.target_pos if self.name == "reach"
                                               else self.target_pos * (1, 1, 0))
        mujoco.mj_forward(m, d)
        self.t = 0
        self.success = False
        return self._obs()

    def _obs(self):
        d = self._d
        o = np.zeros(OBS_DIM)
        o[0:6] = d.qpos[self._arm_q]
        o[6:9] = d.qpos[self._hand_q]
        o[9:12] = d.site_xpos[self._pinch]
        for c, ps, qs in (("red", 12, 15), ("blue", 19, 22)):
            a = self._brick_q.get(c)
            if a is None:
                o[ps:ps + 3] = ABSENT_POS
            else:
                o[ps:ps + 3] = d.qpos[a:a + 3]
                o[qs:qs + 4] = d.qpos[a + 3:a + 7]
        if self.name == "stack":
            self.target_pos = self._brick_pos("blue") + (0, 0, BRICK_HALF)
        o[26:29] = self.target_pos
        o[29:32] = TARGET_RGB[self.name]
        return o.astype(np.float32)

    def _check_action(self, action):
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (ACTION_DIM,):
            raise ValueError(f"action: got shape {a.shape}, expected ({ACTION_DIM},) "
                             "(6 arm joint-position targets + 1 gripper command)")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action: got non-finite values {a.tolist()}, expected finite numbers")
        return a

    def step(self, action):
        """Track the action for one control step; returns (obs, success, done, info)."""
        a = self._check_action(action)
        m, d = self._m, self._d
        self._q_target = a[:6]
        self._grip = float(np.clip(a[6], -1.0, 1.0))
        d.ctrl[self._hand_act] = self._grip * FINGER_SPEED
        qa, act, vmax, tgt = self._arm_q, self._arm_act, self._vmax, self._q_target
        for _ in range(self._n_sub):
            d.ctrl[act] = np.clip(KP * (tgt - d.qpos[qa]), -vmax, vmax)
            mujoco.mj_step(m, d)
        mujoco.mj_kinematics(m, d)  # positions of sites/geoms for the new qpos (mj_step leaves them one substep behind)
        self.t += 1
        obs = self._obs()
        self.success = bool(self._check_success())
        done = self.success or self.t >= MAX_STEPS
        return obs, self.success, done, {"t": self.t, "task": self.name}

    def _released_on(self, brick, spot):
        b = self._brick_pos(brick)
        ee = self._d.site_xpos[self._pinch]
        return (np.linalg.norm(b[:2] - spot[:2]) < 0.04
                and abs(b[2] - (spot[2] + BRICK_HALF)) < 0.012
                and np.linalg.norm(ee - b) > 0.05)

    def _check_success(self):
        n = self.name
        if n == "reach":
            return np.linalg.norm(self._d.site_xpos[self._pinch] - self.target_pos) < 0.025
        if n == "cube-red":
            return self._released_on("red", self.target_pos)
        if n == "cube-blue":
            return self._released_on("blue", self.target_pos)
        if n.startswith("place-"):
            return self._released_on("red", self.target_pos)
        if n == "stack":
            return self._released_on("red", self.target_pos)
        return False

    # ---- images --------------------------------------------------------------------------
    def render(self, height=84, width=84, camera=None):
        """An RGB image (H, W, 3) uint8 from `camera` (name or id; default the 'front' camera)."""
        cam = "front" if camera is None else camera
        return self.physics.render(height=height, width=width, camera_id=cam)

    def image_obs(self):
        """The 84x84 camera image as (3, 84, 84) uint8 (for image=True envs)."""
        return np.ascontiguousarray(self.render(84, 84).transpose(2, 0, 1))


def make_env(name, seed=None, image=False):
    """Build the arm task `name` (see registry.TASKS); `seed` seeds its episode stream."""
    return ArmEnv(name, seed=seed, image=image)
