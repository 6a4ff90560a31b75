"""``SimRobot``: the MuJoCo RoboMatch behind the ``Robot`` interface, in 50 Hz lockstep.

One ``act`` runs ten physics steps. The arms follow their position actuators; the base is
kinematic: before every physics step its planar joints get the velocity (v cos theta,
v sin theta, omega) and after it their pose is set to the exact solution of the unicycle
equations, so odometry is exact and a command sequence always gives the same path.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from hardware.interface import (
    CAMERA_NAMES,
    DT,
    JOINT_NAMES,
    Action,
    ActionError,
    FloatArray,
    Observation,
    RobotBase,
    RobotSpec,
    SimState,
)
from hardware.sim import model as rm
from hardware.sim.frames import LazyFrames
from hardware.sim.model import Vec
from hardware.sim.tasks import get_task
from hardware.sim.tasks.base import Task

if TYPE_CHECKING:
    import mujoco

    from hardware.sim.render import CameraRenderer

log = logging.getLogger(__name__)


MAX_SPIN = 60.0
"""Fastest a free object may spin (rad/s) at the end of a control step (``SimRobot._limit_spin``)."""


class SimulationDiverged(RuntimeError):
    """The physics blew up (MuJoCo found NaN/huge accelerations and reset its state).

    MuJoCo recovers from a diverged step by resetting the simulation to the model's default
    pose, which would silently teleport robot and objects; ``SimRobot.act`` raises this instead
    so that a run fails loudly (the executive stops and reports it) rather than continuing from
    a state that never happened.
    """


@dataclass(frozen=True)
class SimSnapshot:
    """Everything needed to put a ``SimRobot`` back into one state (``snapshot`` / ``restore``)."""

    physics: FloatArray
    base_pose: FloatArray
    base_cmd: FloatArray
    step_count: int
    seed: int


def wrap_angle(a: float) -> float:
    """An angle in [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


def unicycle_step(pose: Vec, v: float, omega: float, dt: float) -> FloatArray:
    """Exact pose after ``dt`` at constant (v, omega) from ``pose`` (x, y, theta); theta unwrapped."""
    x, y, th = (float(p) for p in pose)
    th1 = th + omega * dt
    if abs(omega) < 1e-9:
        return np.array([x + v * dt * math.cos(th), y + v * dt * math.sin(th), th1])
    r = v / omega
    return np.array([x + r * (math.sin(th1) - math.sin(th)), y - r * (math.cos(th1) - math.cos(th)), th1])


class SimRobot(RobotBase):
    """The simulated RoboMatch running one task (a registered name, or a ``Task`` instance).

    ``cameras`` are the cameras rendered into ``Observation.images`` (any of ``cam_high``,
    ``cam_left_wrist``, ``cam_right_wrist``); ``render=False`` renders none (fast rollouts).
    ``lazy_images=True`` renders each camera only when an observation's image is first read
    (``hardware.sim.frames.LazyFrames``; read it before the next ``act``): a rollout whose
    policy looks once per chunk renders once per chunk.
    The constructor compiles the model and resets to ``seed``.
    """

    def __init__(
        self,
        task: str | Task,
        seed: int = 0,
        cameras: Sequence[str] = ("cam_high",),
        image_size: tuple[int, int] = (240, 320),
        render: bool = True,
        lazy_images: bool = False,
    ) -> None:
        import mujoco

        self._mj = mujoco
        unknown = [c for c in cameras if c not in CAMERA_NAMES]
        if unknown:
            raise ValueError(f"unknown camera(s) {unknown}; valid cameras: {', '.join(CAMERA_NAMES)}")
        if len(image_size) != 2 or min(image_size) <= 0 or image_size[0] > 480 or image_size[1] > 640:
            raise ValueError(
                f"image_size must be (height, width) with 0 < height <= 480, 0 < width <= 640, got {image_size}"
            )
        self.task: Task = get_task(task) if isinstance(task, str) else task
        self.task_name = task if isinstance(task, str) else (task.name or type(task).__name__)
        self.seed = int(seed)
        self.cameras: tuple[str, ...] = tuple(cameras)
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.render_images = bool(render)
        self.lazy_images = bool(lazy_images)
        self._state_epoch = 0
        """Bumped whenever the simulation state changes (physics, reset, restore): a lazy frame
        renders only while its observation's epoch is current."""
        self.model: mujoco.MjModel = rm.build_model(self.task.add_to_scene)
        self.data: mujoco.MjData = mujoco.MjData(self.model)
        self._index_model()
        self._renderer: CameraRenderer | None = None
        self._divergence_warnings = [
            int(w)
            for w in (
                mujoco.mjtWarning.mjWARN_BADQPOS,
                mujoco.mjtWarning.mjWARN_BADQVEL,
                mujoco.mjtWarning.mjWARN_BADQACC,
            )
        ]
        self._warning_counts = self.data.warning.number  # a live view of MjData's warning counters
        self._connected = False
        self.step_count = 0
        self.spin_limited = 0
        """How many times an object's spin was limited to ``MAX_SPIN`` (0 in every expert episode)."""
        self._base_cmd = np.zeros(2)
        self._base_pose = np.zeros(3)
        self._spec = self._make_spec()
        self.reset(self.seed)

    # -- model bookkeeping -------------------------------------------------------------------

    def _index_model(self) -> None:
        m = self.model
        self._arm_qadr: list[int] = []
        self._arm_dadr: list[int] = []
        self._arm_act: list[int] = []
        self._finger_qadr: list[tuple[int, int]] = []
        self._finger_dadr: list[int] = []
        self._finger_act: list[tuple[int, int]] = []
        for side in rm.SIDES:
            for j in rm.ARM_JOINT_NAMES:
                self._arm_qadr.append(int(m.joint(f"{side}_{j}").qposadr[0]))
                self._arm_dadr.append(int(m.joint(f"{side}_{j}").dofadr[0]))
                self._arm_act.append(int(m.actuator(f"{side}_{j}").id))
            lf, rf = m.joint(f"{side}_left_finger"), m.joint(f"{side}_right_finger")
            self._finger_qadr.append((int(lf.qposadr[0]), int(rf.qposadr[0])))
            self._finger_dadr.append(int(lf.dofadr[0]))
            self._finger_act.append(
                (int(m.actuator(f"{side}_left_finger").id), int(m.actuator(f"{side}_right_finger").id))
            )
        self._base_qadr = [int(m.joint(n).qposadr[0]) for n in ("base_x", "base_y", "base_yaw")]
        self._base_dadr = [int(m.joint(n).dofadr[0]) for n in ("base_x", "base_y", "base_yaw")]
        self._q14_arm = np.array([7 * side + k for side in range(2) for k in range(6)])
        self._q14_grip = np.array([6, 13])
        self._arm_act_idx = np.array(self._arm_act)
        self._lfinger_act_idx = np.array([a for a, _ in self._finger_act])
        self._rfinger_act_idx = np.array([b for _, b in self._finger_act])
        self._lfinger_qadr = np.array([a for a, _ in self._finger_qadr])
        # the 14 observed joints in RobotSpec order, one gather each from qpos, qvel, actuator_force
        # (the grippers read the left finger slide; observe() rescales those two entries)
        obs_q = np.empty(14, dtype=int)
        obs_d = np.empty(14, dtype=int)
        obs_f = np.empty(14, dtype=int)
        obs_q[self._q14_arm], obs_q[self._q14_grip] = self._arm_qadr, self._lfinger_qadr
        obs_d[self._q14_arm], obs_d[self._q14_grip] = self._arm_dadr, self._finger_dadr
        obs_f[self._q14_arm], obs_f[self._q14_grip] = self._arm_act_idx, self._lfinger_act_idx
        self._obs_qadr, self._obs_dadr, self._obs_act = obs_q, obs_d, obs_f
        self._base_q0, self._base_v0 = self._base_qadr[0], self._base_dadr[0]
        if self._base_qadr != [self._base_q0 + k for k in range(3)] or self._base_dadr != [
            self._base_v0 + k for k in range(3)
        ]:
            raise RuntimeError("the base joints base_x, base_y, base_yaw must be consecutive in the model")
        self._arm_lo = np.array([m.jnt_range[m.joint(f"{s}_{j}").id][0] for s in rm.SIDES for j in rm.ARM_JOINT_NAMES])
        self._arm_hi = np.array([m.jnt_range[m.joint(f"{s}_{j}").id][1] for s in rm.SIDES for j in rm.ARM_JOINT_NAMES])
        # act(): actuator ids, the command entry each reads, its clip range and affine map
        # (arms: the clipped target; fingers: FINGER_CLOSED + g * span, the right one negated)
        self._finger_span = span = rm.FINGER_OPEN - rm.FINGER_CLOSED
        self._ctrl_idx = np.concatenate([self._arm_act_idx, self._lfinger_act_idx, self._rfinger_act_idx])
        self._ctrl_src = np.concatenate([self._q14_arm, self._q14_grip, self._q14_grip])
        self._ctrl_lo = np.concatenate([self._arm_lo, np.zeros(4)])
        self._ctrl_hi = np.concatenate([self._arm_hi, np.ones(4)])
        self._ctrl_scale = np.concatenate([np.ones(12), [span, span], [-span, -span]])
        self._ctrl_offset = np.concatenate([np.zeros(12), [rm.FINGER_CLOSED] * 2, [-rm.FINGER_CLOSED] * 2])
        self._sensor = {
            (side, kind): (int(m.sensor(f"{side}_imu_{kind}").adr[0]), int(m.sensor(f"{side}_imu_{kind}").dim[0]))
            for side in rm.SIDES
            for kind in ("quat", "gyro", "acc")
        }
        # (side, component) index arrays into sensordata: one fancy-index read per observation
        self._quat_idx = np.array([[self._sensor[(s, "quat")][0] + k for k in range(4)] for s in rm.SIDES])
        self._gyro_idx = np.array([[self._sensor[(s, "gyro")][0] + k for k in range(3)] for s in rm.SIDES])
        self._body_names = [m.body(i).name for i in range(m.nbody)]
        self._pair_names: dict[tuple[int, int], tuple[str, str]] = {}
        """(lower body id, higher body id) -> their names sorted, built as pairs first touch."""
        self._free_bodies: list[tuple[str, int]] = [
            (m.body(int(m.jnt_bodyid[j])).name, int(m.jnt_qposadr[j]))
            for j in range(m.njnt)
            if m.jnt_type[j] == self._mj.mjtJoint.mjJNT_FREE
        ]
        self._grip_site = {side: int(m.site(f"{side}_grip").id) for side in rm.SIDES}
        self._free_spin_dofs = np.array(
            [
                int(m.jnt_dofadr[j]) + k
                for j in range(m.njnt)
                if m.jnt_type[j] == self._mj.mjtJoint.mjJNT_FREE
                for k in (3, 4, 5)
            ],
            dtype=int,
        )

    def _make_spec(self) -> RobotSpec:
        lower: list[float] = []
        upper: list[float] = []
        for side in range(2):
            lower += [*self._arm_lo[6 * side : 6 * side + 6], 0.0]
            upper += [*self._arm_hi[6 * side : 6 * side + 6], 1.0]
        return RobotSpec(
            joint_names=JOINT_NAMES,
            joint_lower=tuple(float(v) for v in lower),
            joint_upper=tuple(float(v) for v in upper),
            camera_names=self.cameras,
            image_shape=self.image_size,
            dt=DT,
            max_base_linear=rm.MAX_BASE_LINEAR,
            max_base_angular=rm.MAX_BASE_ANGULAR,
            lockstep=True,
        )

    @property
    def spec(self) -> RobotSpec:
        return self._spec

    # -- lifecycle ---------------------------------------------------------------------------

    def connect(self) -> None:
        """Ready the renderer (if rendering); the simulation itself is ready from construction."""
        self._connected = True
        if self.render_images and self.cameras:
            self._ensure_renderer()

    def disconnect(self) -> None:
        """Release the renderer; safe to call twice."""
        self._connected = False
        if self._renderer is not None:
            try:
                self._renderer.close()
            except Exception:
                log.warning("renderer close failed", exc_info=True)
            self._renderer = None

    def _ensure_renderer(self) -> CameraRenderer:
        if self._renderer is None:
            from hardware.sim.render import CameraRenderer

            self._renderer = CameraRenderer(self.model, *self.image_size)
        return self._renderer

    def reset(self, seed: int | None = None) -> Observation:
        """Reset to the start pose and the task's layout for ``seed`` (default: the current seed)."""
        if seed is not None:
            self.seed = int(seed)
        m, d = self.model, self.data
        self._mj.mj_resetData(m, d)
        start = rm.start_qpos_arm()
        for side in rm.SIDES:
            for j, q in zip((*rm.ARM_JOINT_NAMES, "left_finger", "right_finger"), start):
                d.qpos[m.joint(f"{side}_{j}").qposadr[0]] = q
                d.ctrl[m.actuator(f"{side}_{j}").id] = q
        self._state_epoch += 1
        rng = np.random.default_rng(self.seed)
        self.task.reset(m, d, rng)
        # (flag name, predicate) of every stage then subtask, read once per episode: sim_state
        # evaluates each distinct predicate once per observation (a stage and its subtask often share one)
        self._flag_predicates: list[tuple[str, Callable[[SimState], bool]]] = [
            *((stage.name, stage.predicate) for stage in self.task.stages()),
            *((sub.name, sub.done) for sub in self.task.subtasks()),
        ]
        self._mj.mj_forward(m, d)
        self._base_pose = np.array([d.qpos[a] for a in self._base_qadr], dtype=np.float64)
        self._base_cmd = np.zeros(2)
        self.step_count = 0
        return self.observe()

    # -- acting ------------------------------------------------------------------------------

    def act(self, action: Action) -> None:
        """Apply one control step: arm targets (clipped to the joint ranges), base (v, omega) clamped."""
        if not isinstance(action, Action):
            raise ActionError(f"SimRobot.act needs a hardware.interface.Action, got {type(action).__name__}")
        # every actuator's target in one pass: arm joints clipped to their ranges, grippers to
        # [0, 1] then mapped onto the finger slides (the right finger mirrors the left)
        lo, hi = self._ctrl_lo, self._ctrl_hi
        target = np.minimum(np.maximum(action.qpos[self._ctrl_src], lo), hi)
        target *= self._ctrl_scale
        target += self._ctrl_offset
        self.data.ctrl[self._ctrl_idx] = target
        v = min(max(float(action.base_vel[0]), -rm.MAX_BASE_LINEAR), rm.MAX_BASE_LINEAR)
        w = min(max(float(action.base_vel[1]), -rm.MAX_BASE_ANGULAR), rm.MAX_BASE_ANGULAR)
        self._base_cmd = np.array([v, w])
        self._physics(rm.SUBSTEPS)
        self.step_count += 1

    def _limit_spin(self) -> None:
        """Slow any free object spinning faster than ``MAX_SPIN`` back to it (direction kept).

        Semi-implicit Euler adds energy to a thin body tumbling without contact: insertion's peg
        or socket, knocked into the air by random actions, spun up about 2x per 5 control steps
        until the step diverged (9 in 50,000 random steps). No task's object comes near this
        speed when handled, so the scripted experts' episodes are unchanged; rotational damping
        or ``implicitfast`` instead change how held objects sit in the fingers (the insertion
        expert fell from 50/50 to 9/50 with damping that stops the spin-up).
        """
        if not len(self._free_spin_dofs):
            return
        w = self.data.qvel[self._free_spin_dofs]
        if float(np.einsum("i,i->", w, w)) <= MAX_SPIN * MAX_SPIN:  # all the spins together are slower than one may be
            return
        w = w.reshape(-1, 3)
        speed2 = np.einsum("ij,ij->i", w, w)  # squared: no square root unless something is too fast
        fast = speed2 > MAX_SPIN * MAX_SPIN
        if fast.any():
            w[fast] *= (MAX_SPIN / np.sqrt(speed2[fast]))[:, None]
            self.data.qvel[self._free_spin_dofs] = w.reshape(-1)
            self.spin_limited += int(fast.sum())

    def _physics(self, n: int) -> None:
        """``n`` physics steps with the base on its exact unicycle path.

        The base's planar joints move along the chord of the exact arc at constant velocity for
        the ``n`` steps (within 3e-5 m of the arc at 0.5 m/s, 1 rad/s), and end exactly on the
        closed-form pose; the arms feel the base's motion through the joint velocities.
        """
        m, d = self.model, self.data
        v, w = float(self._base_cmd[0]), float(self._base_cmd[1])
        q0, v0 = self._base_q0, self._base_v0
        span = n * m.opt.timestep
        end = unicycle_step(self._base_pose, v, w, span)
        chord = (end - self._base_pose) / span
        d.qpos[q0 : q0 + 3] = self._base_pose
        d.qvel[v0 : v0 + 3] = chord
        counts = self._warning_counts
        a, b, c = self._divergence_warnings
        before = (int(counts[a]), int(counts[b]), int(counts[c]))
        self._state_epoch += 1
        self._mj.mj_step(m, d, n)
        self._limit_spin()
        # mj_step checks qpos/qvel before each step only: check the state it ends in too, so that
        # no state beyond MuJoCo's divergence threshold (mjMAXVAL) is ever observed.
        self._mj.mj_checkPos(m, d)
        self._mj.mj_checkVel(m, d)
        after = (int(counts[a]), int(counts[b]), int(counts[c]))
        if after != before:
            w = next(w for w, n0, n1 in zip(self._divergence_warnings, before, after, strict=True) if n1 != n0)
            kind = self._mj.mjtWarning(w).name.removeprefix("mjWARN_BAD").lower()
            raise SimulationDiverged(
                f"the simulation diverged at step {self.step_count} (NaN or huge {kind} at DOF "
                f"{int(d.warning[w].lastinfo)}); MuJoCo reset its state, so this episode cannot go on: reset the robot"
            )
        self._base_pose = end
        d.qpos[q0 : q0 + 3] = end
        d.qvel[v0 : v0 + 3] = chord
        # What an observation reads, for the state just set: poses, contacts and frame sensors
        # (position stage), velocities and gyros (velocity stage), actuator forces. Not the
        # acceleration and constraint solve mj_forward adds: nothing observed needs them, and the
        # next mj_step computes everything again from qpos/qvel/ctrl and the warm start, which
        # only mj_step itself updates, so the trajectory is bitwise the same as with mj_forward.
        mj = self._mj
        mj.mj_fwdPosition(m, d)
        mj.mj_sensorPos(m, d)
        mj.mj_fwdVelocity(m, d)
        mj.mj_sensorVel(m, d)
        mj.mj_fwdActuation(m, d)

    def stop(self) -> None:
        """Hold the arms where they are and zero the base. Idempotent; never raises."""
        try:
            d = self.data
            for k, adr in enumerate(self._arm_qadr):
                d.ctrl[self._arm_act[k]] = float(np.clip(d.qpos[adr], self._arm_lo[k], self._arm_hi[k]))
            for side in range(2):
                la, ra = self._finger_act[side]
                lq, rq = self._finger_qadr[side]
                d.ctrl[la] = float(np.clip(d.qpos[lq], rm.FINGER_CLOSED, rm.FINGER_OPEN))
                d.ctrl[ra] = float(np.clip(d.qpos[rq], -rm.FINGER_OPEN, -rm.FINGER_CLOSED))
            self._base_cmd = np.zeros(2)
        except Exception:
            log.exception("SimRobot.stop failed")

    # -- observing ---------------------------------------------------------------------------

    def gripper_state(self) -> FloatArray:
        """Normalised gripper openings (left, right) from the left finger slides."""
        return rm.finger_to_gripper(self.data.qpos[self._lfinger_qadr])

    def observe(self) -> Observation:
        """The observation now: proprioception, IMUs, odometry, requested images, privileged state."""
        d = self.data
        grip = self._q14_grip
        qpos = d.qpos[self._obs_qadr]  # copies (fancy indexing)
        qpos[grip] -= rm.FINGER_CLOSED  # rm.finger_to_gripper, in place on the two gripper entries
        qpos[grip] /= self._finger_span
        qvel = d.qvel[self._obs_dadr]
        qvel[grip] /= self._finger_span  # rm.finger_speed_to_gripper
        effort = d.actuator_force[self._obs_act]
        sensors = d.sensordata
        ee_quat = sensors[self._quat_idx]  # (2, 4) copies, w first; made unit, with w >= 0 (q and -q are one rotation)
        ee_quat /= np.sqrt(np.einsum("ij,ij->i", ee_quat, ee_quat))[:, None]
        ee_quat[ee_quat[:, 0] < 0] *= -1.0
        ee_gyro = sensors[self._gyro_idx]
        base_pose = np.array([self._base_pose[0], self._base_pose[1], wrap_angle(self._base_pose[2])])
        images: Mapping[str, Any] = {}
        if self.render_images and self.cameras:
            images = self._lazy_frames() if self.lazy_images else self._ensure_renderer().render(d, self.cameras)
        return Observation(
            t=self.step_count * DT,
            qpos=qpos,
            qvel=qvel,
            effort=effort,
            ee_quat=ee_quat,
            ee_gyro=ee_gyro,
            base_vel=self._base_cmd.copy(),
            base_pose=base_pose,
            images=images,
            sim=self.sim_state(),
        )

    def _lazy_frames(self) -> LazyFrames:
        epoch, renderer, data = self._state_epoch, self._ensure_renderer(), self.data

        def render(camera: str) -> NDArray[np.uint8]:
            return renderer.render(data, (camera,))[camera]

        return LazyFrames(self.cameras, render, lambda: self._state_epoch == epoch)

    def sim_state(self) -> SimState:
        """Privileged state: free-object poses, touching body pairs, extras, then every stage/subtask flag."""
        m, d = self.model, self.data
        poses = {name: np.array(d.qpos[adr : adr + 7], dtype=np.float64) for name, adr in self._free_bodies}
        contacts: set[tuple[str, str]] = set()
        if d.ncon:
            con = d.contact
            live = con.exclude == 0  # excluded: inside a geom's gap, fused or without dofs (no force)
            b1 = m.geom_bodyid[con.geom1[live]]
            b2 = m.geom_bodyid[con.geom2[live]]
            for i, j in zip(np.minimum(b1, b2).tolist(), np.maximum(b1, b2).tolist(), strict=True):
                if i != j:
                    pair = self._pair_names.get((i, j))
                    if pair is None:
                        a, b = self._body_names[i], self._body_names[j]
                        pair = self._pair_names[(i, j)] = (a, b) if a < b else (b, a)
                    contacts.add(pair)
        grip = self.gripper_state()
        extras: dict[str, Any] = {
            "step": self.step_count,
            "base_pose": np.array([self._base_pose[0], self._base_pose[1], wrap_angle(self._base_pose[2])]),
            "base_vel": self._base_cmd.copy(),
            "grip_pos": {s: np.array(d.site_xpos[self._grip_site[s]]) for s in rm.SIDES},
            "gripper": {s: float(grip[k]) for k, s in enumerate(rm.SIDES)},
        }
        extras.update(self.task.sim_extras(m, d))
        state = SimState(object_poses=poses, contacts=contacts, extras=extras)
        flags: dict[str, bool] = {}
        values: dict[Callable[[SimState], bool], bool] = {}
        for name, predicate in self._flag_predicates:
            value = values.get(predicate)
            if value is None:
                value = values[predicate] = bool(predicate(state))
            flags[name] = value
        state.stages = flags
        return state

    # -- snapshots -------------------------------------------------------------------------

    def snapshot(self) -> SimSnapshot:
        """The complete simulation state (physics, base odometry and command, step count)."""
        spec = self._mj.mjtState.mjSTATE_INTEGRATION
        state = np.empty(self._mj.mj_stateSize(self.model, spec))
        self._mj.mj_getState(self.model, self.data, state, spec)
        return SimSnapshot(state, self._base_pose.copy(), self._base_cmd.copy(), self.step_count, self.seed)

    def restore(self, snap: SimSnapshot) -> Observation:
        """Return to a state taken by ``snapshot`` (of a robot running the same task); returns the observation."""
        spec = self._mj.mjtState.mjSTATE_INTEGRATION
        self._state_epoch += 1
        if snap.physics.shape[0] != self._mj.mj_stateSize(self.model, spec):
            raise ValueError("snapshot was taken on a different model (another task?)")
        self._mj.mj_setState(self.model, self.data, snap.physics, spec)
        self._mj.mj_forward(self.model, self.data)
        self._base_pose = snap.base_pose.copy()
        self._base_cmd = snap.base_cmd.copy()
        self.step_count = snap.step_count
        self.seed = snap.seed
        return self.observe()
