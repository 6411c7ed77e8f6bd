"""The course's robot world: a Kinova Jaco arm and hand (as dm_control ships them) at a table.

One scene family, one observation and action layout for every task (see `registry.TASKS`):

* Scene: dm_control's manipulation arena, the Jaco arm at (0, 0.4, 0) with its three-finger hand,
  up to two 4 cm bricks (red, blue; free bodies), and the task's target: a flat coloured pad on
  the table (cube-*), a box pedestal 5 or 15 cm high (place-*), a point in the air (reach) or the
  top of the blue brick (stack).  Initial brick / target positions are drawn from the seed.
* Action, in one of two spaces (`action_space`, fixed when the env is built):
    "joint" (7,)  absolute joint-position targets for the 6 arm joints (radians) + 1 gripper
                  command in [-1, 1] (+1 closes, -1 opens) -- the paper's action space.
    "ee"    (5,)  an end-effector target: pinch-site position (3, m, world frame), hand yaw about
                  the world z axis (rad; the hand points down), gripper command.  At every control
                  step a damped-least-squares IK controller turns it into joint targets, starting
                  from the current joints (`IK_ITERS` iterations on a scratch copy of the state).
  Inside `step` a P-controller, run at every physics substep, turns the joint targets into
  commands for dm_control's Jaco joint-velocity actuators (clipped to the actuator limits); the
  gripper command scales the finger velocity actuators.
* Observation (OBS_DIM = 55, float32), layout in `OBS_LAYOUT`.  Every dimension describes
  something a camera sees (no task code): the arm, then one slot per kind of object -- red brick,
  blue brick, pad, pedestal, reach marker -- each with a presence flag (1 present, 0 absent;
  an absent object's other entries are 0):
    arm_qpos 0:6      arm joint angles (rad)
    hand_qpos 6:9     finger joint angles (rad)
    pinch_pos 9:12    pinch-site (tool centre) position (m, world frame)
    hand_yaw 12:13    the hand's yaw about world z (rad; 0 at the home pose)
    red 13:19         present, position (3), yaw as (sin 4θ, cos 4θ): a cube looks the same
                      every 90 degrees, so this has no sign or 90-degree ambiguity
    blue 19:25        the same for the blue brick
    pad 25:32         present, position (3, on the table), colour (r, g, b)
    pedestal 32:36    present, top-surface centre (3): its height tells a low from a high one
    marker 36:40      present, position (3) of the reach marker (a small green sphere)
    rel_* 40:55       red, blue, pad, pedestal, marker position minus the pinch position
                      (0 when absent): the same facts, in the hand's frame of reference
  Which task an episode is, is told by its scene: which objects are there (stack: two bricks and
  nothing else), the pad's colour and the pedestal's height.
* Success is a task predicate checked at every control step (brick resting on its target and
  released, or the pinch site within 2.5 cm of the reach point); an episode ends on success or
  after `max_steps` control steps.
"""
import mujoco
import numpy as np
from dm_control import mjcf
from dm_control.entities.manipulators import kinova
from dm_control.manipulation.shared import arenas
from dm_control.utils.inverse_kinematics import qpos_from_site_pose

from .registry import ACTION_DIM, ACTION_SPACES, OBS_DIM, OBS_LAYOUT, check_task  # noqa: F401

CONTROL_DT = 0.04          # seconds per control step
PHYSICS_DT = 0.004         # physics timestep (10 substeps per control step)
MAX_STEPS = 250            # control steps per episode (10 s)
IK_ITERS = 3               # damped-least-squares iterations per control step ("ee" actions)
IK_DAMPING = 0.05
IK_ROT_WEIGHT = 0.3        # metres per radian of orientation error, in the IK's error vector
ARM_OFFSET = (0.0, 0.4, 0.0)
BRICK_HALF = 0.02          # bricks are 4 cm cubes
SPAWN = ((-0.14, -0.08), (0.14, 0.10))  # where objects start on the table (x, y; m): demonstrations and evaluation
PAD_RADIUS = 0.05
PEDESTAL_HALF = 0.035      # pedestal top is 7 cm square
PEDESTAL_HEIGHT = {"place-low": 0.05, "place-high": 0.15}
KP = 10.0                  # P gain from joint-position error (rad) to joint velocity (rad/s)
FINGER_SPEED = 5.0         # finger velocity at |gripper command| = 1 (the actuators' limit)
ABSENT_POS = np.array([0.0, 0.0, -0.1])

OBJECT_SLOTS = ("red", "blue", "pad", "pedestal", "marker")

PAD_RGB = {"cube-red": (1, 0, 0), "cube-blue": (0, 0, 1)}
TARGET_RGB = {"cube-red": (1, 0, 0), "cube-blue": (0, 0, 1), "place-low": (1, 1, 0),
              "place-high": (1, 1, 0), "reach": (0, 1, 0)}  # colours drawn in the scene
BRICKS = {"cube-red": ("red", "blue"), "cube-blue": ("red", "blue"), "place-low": ("red",),
          "place-high": ("red",), "reach": (), "stack": ("red", "blue")}
COLOURS = {"red": (0.85, 0.1, 0.1, 1), "blue": (0.1, 0.2, 0.85, 1)}


def down_rotation(yaw):
    """The rotation matrix of a hand pointing down, turned by `yaw` about world z."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])


def yaw_of(xmat):
    """The yaw about world z of a (3, 3) or flat (9,) rotation: the angle of its x axis."""
    r = np.asarray(xmat).reshape(3, 3)
    return float(np.arctan2(r[1, 0], r[0, 0]))


def quat_yaw(quat):
    """The yaw about world z of a (w, x, y, z) quaternion."""
    w, x, y, z = quat
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def cube_yaw_features(quat):
    """(sin 4θ, cos 4θ) of a cube's yaw θ: the same for every face of it that points forward."""
    yaw = quat_yaw(quat)
    return np.sin(4 * yaw), np.cos(4 * yaw)

# the arm's home configuration: pinch site at (0, 0.15, 0.25), pointing down; what
# `ArmEnv.solve_home()` finds by IK (a test checks that it still does)
HOME_QPOS = np.array([-1.8248126891156637, 3.1699082839488195, 0.9212648206520854, 6.003154105262104,
                      1.0439340059059783, -0.5340475642382491])
HOME_PINCH_POS = (0.0, 0.15, 0.25)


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
    rgba = tuple(TARGET_RGB.get(name, (1, 1, 1))) + (0.6,)
    if name.startswith("cube-"):
        rgba = tuple(PAD_RGB[name]) + (0.6,)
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
    control_dt = CONTROL_DT
    max_steps = MAX_STEPS
    OBS_LAYOUT = OBS_LAYOUT
    suite = "arm"

    @property
    def model(self):
        """The MuJoCo model (mujoco.MjModel), for drawing the scene (fdp_lite.viz)."""
        return self._m

    @property
    def data(self):
        """The MuJoCo state (mujoco.MjData)."""
        return self._d

    def __init__(self, name, seed=None, action_space="joint"):
        self.name = check_task(name)
        if action_space not in ACTION_SPACES:
            raise ValueError(f"action_space: got {action_space!r}, expected one of {sorted(ACTION_SPACES)}")
        self.action_space = action_space
        self.action_dim = ACTION_SPACES[action_space]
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
        self._scratch = mujoco.MjData(self._m)  # forward kinematics / IK without touching the state
        self._jacp, self._jacr = np.zeros((3, self._m.nv)), np.zeros((3, self._m.nv))
        self._rng = np.random.default_rng(seed)
        # objects (and the reach target) start in the SPAWN box; a margin > 0 (m) starts each of them
        # outside it instead, at most that far beyond its edges (a robustness check, not a training range)
        self.spawn_margin = 0.0
        self._q_target = np.zeros(6)
        self._grip = -1.0
        self.target_pos = np.zeros(3)
        self.t = 0
        self.success = False
        self.seed = seed
        self.reset(seed)

    # ---- helpers -------------------------------------------------------------------------
    def solve_home(self):
        """The arm joints (6,) that put the pinch site at HOME_PINCH_POS pointing down, by IK from a
        bent, elbow-up start (so IK lands on a sensible branch); HOME_QPOS holds the result.
        Changes the state: reset() afterwards."""
        self._d.qpos[self._arm_q] = np.array([0.0, 3.6, 1.0, 4.2, 1.4, 0.0])
        mujoco.mj_forward(self._m, self._d)
        r = qpos_from_site_pose(self.physics, self.pinch_site_name, target_pos=HOME_PINCH_POS,
                                target_quat=(0, 1, 0, 0), joint_names=self.arm_joint_names,
                                max_steps=300)
        return self.arm_joints_of(r.qpos)

    def _brick_pos(self, colour):
        a = self._brick_q.get(colour)
        return None if a is None else self._d.qpos[a:a + 3]

    def brick_pos(self, colour):
        """The position (3,) of the brick of this colour, or None when the task has none."""
        p = self._brick_pos(colour)
        return None if p is None else p.copy()

    def brick_quat(self, colour):
        """The orientation quaternion (4,) of the brick of this colour, or None when the task has none."""
        a = self._brick_q.get(colour)
        return None if a is None else self._d.qpos[a + 3:a + 7].copy()

    def arm_joints_of(self, qpos):
        """The arm's six joint angles within a full qpos vector (e.g. an IK solution's)."""
        return np.array(np.asarray(qpos)[self._arm_q])

    def finger_speeds(self):
        """The hand's finger joint speeds (one per hand actuator), e.g. to see a grasp settle."""
        return np.abs(self._d.qvel[self._m.jnt_dofadr[self._m.actuator_trnid[self._hand_act, 0]]])

    def ee_pos(self):
        """The pinch-site (tool centre) position, (3,)."""
        return self._d.site_xpos[self._pinch].copy()

    def arm_qpos(self):
        return self._d.qpos[self._arm_q].copy()

    def observation(self):
        """The current observation (OBS_DIM,), as reset() and step() return it."""
        return self._obs()

    def hand_yaw(self):
        """The hand's yaw about world z (rad)."""
        return yaw_of(self._d.site_xmat[self._pinch])

    def hand_pose(self, arm_q):
        """Forward kinematics: (pinch position (3,), hand yaw) for arm joint angles `arm_q` (6,)."""
        d = self._scratch
        d.qpos[:] = self._d.qpos
        d.qpos[self._arm_q] = arm_q
        mujoco.mj_kinematics(self._m, d)
        return d.site_xpos[self._pinch].copy(), yaw_of(d.site_xmat[self._pinch])

    def ee_action(self, action):
        """A joint-space action (7,) as the end-effector target it puts the hand at (5,): pinch
        position and hand yaw (forward kinematics of the joint targets), gripper command."""
        pos, yaw = self.hand_pose(np.asarray(action)[:6])
        return np.r_[pos, yaw, np.asarray(action)[6]].astype(np.float32)

    def hand_path(self, actions):
        """The pinch-site positions (T, 3) that a sequence of actions (T, action_dim) asks for:
        forward kinematics of joint targets, or the end-effector targets themselves."""
        a = np.asarray(actions, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] != self.action_dim:
            raise ValueError(f"actions: got shape {a.shape}, expected (T, {self.action_dim}) for the "
                             f"{self.action_space!r} action space")
        if self.action_space == "ee":
            return a[:, :3].copy()
        return np.stack([self.hand_pose(q)[0] for q in a[:, :6]])

    def ik(self, pos, yaw, iters=IK_ITERS):
        """Joint targets (6,) that put the pinch site at `pos` with the hand pointing down at
        `yaw`: damped least squares from the current joints, on a scratch copy of the state."""
        m, d = self._m, self._scratch
        d.qpos[:] = self._d.qpos
        rt = down_rotation(yaw)
        lam2 = IK_DAMPING ** 2 * np.eye(6)
        for _ in range(iters):
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            r = d.site_xmat[self._pinch].reshape(3, 3)
            err = np.r_[pos - d.site_xpos[self._pinch],
                        IK_ROT_WEIGHT * 0.5 * sum(np.cross(r[:, i], rt[:, i]) for i in range(3))]
            mujoco.mj_jacSite(m, d, self._jacp, self._jacr, self._pinch)
            jac = np.vstack([self._jacp[:, self._arm_v], IK_ROT_WEIGHT * self._jacr[:, self._arm_v]])
            d.qpos[self._arm_q] += jac.T @ np.linalg.solve(jac @ jac.T + lam2, err)
        return d.qpos[self._arm_q].copy()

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
            p = self._spawn(rng, SPAWN)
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
            self.target_pos = self._spawn(rng, (SPAWN[0] + (0.06,), SPAWN[1] + (0.25,)))
        if self._target_mocap is not None:
            # the pad / pedestal body stands on the table; the reach marker sits at the target
            d.mocap_pos[self._target_mocap] = (self.target_pos if self.name == "reach"
                                               else self.target_pos * (1, 1, 0))
        mujoco.mj_forward(m, d)
        self.t = 0
        self.success = False
        return self._obs()

    def _spawn(self, rng, box):
        """A point of `box` ((low), (high)), or with `spawn_margin` one outside it in x or y, within the
        margin of its edges (the height, if any, as in the box)."""
        lo, hi = np.asarray(box[0], float), np.asarray(box[1], float)
        if not self.spawn_margin:
            return rng.uniform(lo, hi)
        grow = np.array([self.spawn_margin] * 2 + [0.0] * (len(lo) - 2))
        while True:
            p = rng.uniform(lo - grow, hi + grow)
            if (p[:2] < lo[:2]).any() or (p[:2] > hi[:2]).any():
                return p

    def _obs(self):
        d = self._d
        o = np.zeros(OBS_DIM)
        L = OBS_LAYOUT
        pinch = d.site_xpos[self._pinch]
        o[L["arm_qpos"]] = d.qpos[self._arm_q]
        o[L["hand_qpos"]] = d.qpos[self._hand_q]
        o[L["pinch_pos"]] = pinch
        o[L["hand_yaw"]] = yaw_of(d.site_xmat[self._pinch])
        if self.name == "stack":
            self.target_pos = self._brick_pos("blue") + (0, 0, BRICK_HALF)
        positions = {}
        for c in ("red", "blue"):
            a = self._brick_q.get(c)
            if a is not None:
                positions[c] = d.qpos[a:a + 3]
                o[L[c]] = (1.0, *positions[c], *cube_yaw_features(d.qpos[a + 3:a + 7]))
        if self.name.startswith("cube-"):
            positions["pad"] = self.target_pos
            o[L["pad"]] = (1.0, *self.target_pos, *PAD_RGB[self.name])
        elif self.name.startswith("place-"):
            positions["pedestal"] = self.target_pos
            o[L["pedestal"]] = (1.0, *self.target_pos)
        elif self.name == "reach":
            positions["marker"] = self.target_pos
            o[L["marker"]] = (1.0, *self.target_pos)
        for k, p in positions.items():
            o[L["rel_" + k]] = p - pinch
        return o.astype(np.float32)

    def _check_action(self, action):
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (self.action_dim,):
            what = ("6 arm joint-position targets + 1 gripper command" if self.action_space == "joint"
                    else "pinch-site position (3) + hand yaw + 1 gripper command")
            raise ValueError(f"action: got shape {a.shape}, expected ({self.action_dim},) ({what})")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action: got non-finite values {a.tolist()}, expected finite numbers")
        return a

    def step(self, action):
        """Track the action for one control step; returns (obs, success, done, info)."""
        a = self._check_action(action)
        m, d = self._m, self._d
        self._q_target = a[:6] if self.action_space == "joint" else self.ik(a[:3], a[3])
        self._grip = float(np.clip(a[-1], -1.0, 1.0))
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
        """The 84x84 camera image as (3, 84, 84) uint8 (what a policy with image observations sees)."""
        return np.ascontiguousarray(self.render(84, 84).transpose(2, 0, 1))


def make_env(name, seed=None, action_space="joint"):
    """Build the arm task `name` (see registry.TASKS); `seed` seeds its episode stream;
    `action_space` "joint" or "ee" (see the module docstring)."""
    return ArmEnv(name, seed=seed, action_space=action_space)
