"""Helpers for testing skills and trees in a few lines.

- ``FakeRobot``: a deterministic, pure-numpy robot (joints track their targets, the base
  integrates (v, omega)), with scripted faults: ``observe()`` raising, a frozen clock, a slow
  ``observe()``.
- ``make_skill``: a skill from two plain functions.
- ``run_tree_in_sim``: run a tree on a simulated task and seed with the simulated-expert skills.
- ``assert_subtask_order``: the skills that succeeded, in order.
- ``random_observation``: a RoboMatch observation with random joints and camera images.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import py_trees
from pydantic import BaseModel

from hardware.interface import (
    DT,
    ROBOMATCH,
    START_ARM_QPOS,
    Action,
    FloatArray,
    Observation,
    RobotBase,
    RobotSpec,
    SimState,
)
from planners.spec import AnyNode
from robomatch_bt.executive import Executive, RunResult
from skills.base import Arms, Check, NoArgs, Policy, Skill, SkillSpec, SuccessChecker
from skills.library import SkillLibrary

ARM_LOWER = (-3.14158, -1.85005, -1.76278, -3.14158, -1.8675, -3.14158, 0.0)
ARM_UPPER = (3.14158, 1.25664, 1.6057, 3.14158, 2.23402, 3.14158, 1.0)
"""One ViperX-300 arm's joint limits (FACTS.md): six joints, then the gripper normalised to [0, 1]."""
FAKE_SPEC = RobotSpec(joint_lower=ARM_LOWER * ROBOMATCH.n_arms, joint_upper=ARM_UPPER * ROBOMATCH.n_arms, lockstep=True)
"""The RoboMatch layout with the ViperX-300 limits on both arms; stepped in lockstep."""


def start_qpos(spec: RobotSpec) -> FloatArray:
    """Every arm whose group has as many joints as ``START_ARM_QPOS`` at that ViperX start pose
    (six joints, gripper open); every other joint at 0."""
    q = np.zeros(spec.n_joints)
    for arm in spec.arms:
        if len(arm.joints) == len(START_ARM_QPOS):
            q[list(arm.joints)] = START_ARM_QPOS
    return q


class FakeRobot(RobotBase):
    """A deterministic stand-in robot for tests: no physics, no simulator, pure numpy.

    It takes the layout of its ``spec`` (default RoboMatch; a (v, omega) base or none), starting at
    ``qpos`` or ``start_qpos(spec)``. Each ``act`` moves every joint towards its target by at most
    ``joint_speed * dt`` and integrates the base as a unicycle; it then advances time by ``dt`` (lockstep, like
    ``SimRobot``: its spec declares ``lockstep``). Faults: ``fail_observe_at`` (``observe`` raises on that
    step), ``freeze_clock_at`` (timestamps stop advancing from that step), ``observe_delay_s``.
    """

    def __init__(
        self,
        spec: RobotSpec = FAKE_SPEC,
        qpos: Sequence[float] | FloatArray | None = None,
        base_pose: Sequence[float] | FloatArray = (0.0, 0.0, 0.0),
        joint_speed: float = 3.0,
        fail_observe_at: int | None = None,
        freeze_clock_at: int | None = None,
        observe_delay_s: float = 0.0,
        sim: SimState | None = None,
    ) -> None:
        if spec.base_dim not in (0, 2):
            raise ValueError(f"FakeRobot drives a (v, omega) base or none, not a base command {spec.base_command}")
        self._spec = spec
        self.dt = spec.dt
        self.qpos: FloatArray = np.asarray(qpos, dtype=np.float64).copy() if qpos is not None else start_qpos(spec)
        if self.qpos.shape != (spec.n_joints,):
            raise ValueError(f"qpos has shape {self.qpos.shape}; this robot's spec declares {spec.n_joints} joints")
        self.target: FloatArray = self.qpos.copy()
        self.base_pose: FloatArray = np.asarray(base_pose, dtype=np.float64).copy()
        self.base_vel: FloatArray = np.zeros(spec.base_dim)
        self.joint_speed = joint_speed
        self.step_count = 0
        self.t = 0.0
        self.fail_observe_at = fail_observe_at
        self.freeze_clock_at = freeze_clock_at
        self.observe_delay_s = observe_delay_s
        self.sim = sim
        self.actions: list[Action] = []
        self.stop_calls = 0
        self.connected = False
        self._ee_quat = np.tile(np.array([1.0, 0.0, 0.0, 0.0]), (spec.n_arms, 1))

    @property
    def spec(self) -> RobotSpec:
        return self._spec

    def connect(self) -> None:
        self.connected = True

    def disconnect(self) -> None:
        self.connected = False

    def observe(self) -> Observation:
        if self.fail_observe_at is not None and self.step_count >= self.fail_observe_at:
            raise ConnectionError(f"fake robot: observe() failed at step {self.step_count} (scripted fault)")
        if self.observe_delay_s > 0:
            time.sleep(self.observe_delay_s)
        return Observation(
            t=self.t,
            qpos=self.qpos.copy(),
            qvel=np.zeros(self._spec.n_joints),
            effort=np.zeros(self._spec.n_joints),
            ee_quat=self._ee_quat.copy(),
            ee_gyro=np.zeros((self._spec.n_arms, 3)),
            base_vel=self.base_vel.copy(),
            base_pose=self.base_pose.copy(),
            images={},
            sim=self.sim,
        )

    def act(self, action: Action) -> None:
        self.actions.append(action)
        self.target = np.array(action.qpos, dtype=np.float64)
        self.base_vel = np.array(action.base_vel, dtype=np.float64)
        step = self.joint_speed * self.dt
        self.qpos += np.clip(self.target - self.qpos, -step, step)
        if self._spec.has_base:
            v, w = self.base_vel
            theta = self.base_pose[2]
            self.base_pose += self.dt * np.array([v * np.cos(theta), v * np.sin(theta), w])
            self.base_pose[2] = float(np.arctan2(np.sin(self.base_pose[2]), np.cos(self.base_pose[2])))
        self.step_count += 1
        if self.freeze_clock_at is None or self.step_count < self.freeze_clock_at:
            self.t = self.step_count * self.dt

    def stop(self) -> None:
        self.stop_calls += 1
        self.target = self.qpos.copy()
        self.base_vel = np.zeros(self._spec.base_dim)


class FunctionPolicy(Policy):
    """A policy from a function ``obs -> Action`` (``reset`` remembers the args and counts calls)."""

    def __init__(self, act: Callable[[Observation], Action | None]) -> None:
        self._act = act
        self.args: BaseModel | None = None
        self.resets = 0
        self.calls = 0

    def reset(self, args: BaseModel) -> None:
        self.args = args
        self.resets += 1
        self.calls = 0

    def act(self, obs: Observation) -> Action:
        self.calls += 1
        return self._act(obs)  # type: ignore[return-value]


class FunctionChecker(SuccessChecker):
    """A checker from a function ``obs -> bool | Check``."""

    def __init__(self, check: Callable[[Observation], bool | Check]) -> None:
        self._check = check
        self.resets = 0

    def reset(self, args: BaseModel) -> None:
        self.resets += 1

    def check(self, obs: Observation) -> Check:
        out = self._check(obs)
        if isinstance(out, Check):
            return out
        return Check(done=bool(out), score=1.0 if out else 0.0, reason="done" if out else "not yet")


def hold(obs: Observation) -> Action:
    """An action that keeps the arms where they are and the base still (the RoboMatch layout)."""
    return Action(qpos=obs.qpos.copy())


def make_skill(
    name: str,
    act: Callable[[Observation], Action | None] = hold,
    done: Callable[[Observation], bool | Check] = lambda obs: False,
    arms: Arms = "both",
    timeout_s: float = 30.0,
    args: type[BaseModel] = NoArgs,
    description: str = "",
) -> Skill:
    """A skill from two plain functions: ``act(obs) -> Action`` and ``done(obs) -> bool``."""
    spec = SkillSpec(
        name=name, description=description or f"test skill {name}", args=args, arms=arms, timeout_s=timeout_s
    )
    return Skill(spec=spec, policy=FunctionPolicy(act), checker=FunctionChecker(done))


def after_steps(n: int) -> Callable[[Observation], bool]:
    """A ``done`` function that is true once the observation time reaches ``n`` control steps."""
    return lambda obs: obs.t >= n * DT - 1e-9


def run_tree_in_sim(
    tree: AnyNode | py_trees.behaviour.Behaviour | str | Path,
    task: str,
    seed: int = 0,
    library: SkillLibrary | None = None,
    max_seconds: float | None = None,
    log_dir: str | Path | None = None,
    **robot_kwargs: Any,
) -> RunResult:
    """Run a tree (spec, behaviour or JSON file path) on simulated ``task`` with ``seed``; rendering off.

    The library defaults to the simulated-expert skills of ``task``; ``max_seconds`` defaults to
    the task's ``max_steps`` plus 50 % headroom.
    """
    from hardware.sim.robot import SimRobot
    from robomatch_bt.compose import load_tree
    from skills.sim_experts import sim_expert_library

    if isinstance(tree, str | Path):
        tree = load_tree(tree)
    lib = library if library is not None else sim_expert_library([task])
    robot_kwargs.setdefault("render", False)
    robot = SimRobot(task, seed=seed, **robot_kwargs)
    with robot:
        if max_seconds is None:
            max_steps = int(getattr(getattr(robot, "task", None), "max_steps", 3000))
            max_seconds = 1.5 * max_steps * robot.spec.dt
        return Executive(robot, lib, dt=robot.spec.dt, log_dir=log_dir).run(tree, max_seconds=max_seconds)


def succeeded_skills(result: RunResult) -> list[str]:
    """The skills that reached SUCCESS, in the order they did."""
    return [s.skill for s in result.subtasks if s.status == "SUCCESS"]


def assert_subtask_order(result: RunResult, expected: Sequence[str]) -> None:
    """Assert that exactly ``expected`` succeeded, in this order; the message shows what ran."""
    got = succeeded_skills(result)
    if got != list(expected):
        ran = ", ".join(f"{s.skill}:{s.status}" for s in result.subtasks) or "(nothing)"
        raise AssertionError(
            f"expected subtasks to succeed in order {list(expected)}, got {got} "
            f"(run {result.status}: {result.reason}; all subtasks: {ran})"
        )


def random_observation(
    rng: np.random.Generator, cameras: Sequence[str], image_size: tuple[int, int], t: float = 0.0
) -> Observation:
    """A RoboMatch observation with random joint positions and random uint8 images of ``cameras``
    at ``image_size`` (H, W), everything else at rest: input for a policy's numerics or timing."""
    h, w = image_size
    images = {c: rng.integers(0, 255, (h, w, 3), dtype=np.uint8) for c in cameras}
    return Observation.at_rest(rng.uniform(-1, 1, 14), t=t, images=images)
