"""What a simulated task is: a seeded layout, ordered subtasks with predicates, a final success,
and a scripted expert made of one controller per subtask.

A new task is one file in this folder that subclasses ``Task`` plus one ``register_task`` call
(see ``hardware/sim/tasks/__init__.py``).
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from hardware.interface import Action, Observation, SimState

if TYPE_CHECKING:
    import mujoco


@dataclass(frozen=True)
class Stage:
    """A reported progress stage of a task (the paper's / ALOHA's reward stages)."""

    name: str
    predicate: Callable[[SimState], bool]
    subtask: str | None = None
    """The subtask whose goal this stage marks, where there is one (shown beside the stage)."""


@dataclass(frozen=True)
class Subtask:
    """One segment of a task, trained and run as one skill (the name is the skill name)."""

    name: str
    description: str
    done: Callable[[SimState], bool]
    """True when this subtask's goal holds (the skill's success checker)."""
    arms: str = "both"  # left | right | both | base | all (both arms and the base)
    timeout_s: float = 30.0


class SubtaskController(abc.ABC):
    """A scripted controller for one subtask, acting on observations only.

    It plans from whatever state it finds at its first ``act`` after ``reset`` (reading the
    privileged ``obs.sim``), so it runs equally as one step of the full expert and on its own
    as a skill. It may keep its own MuJoCo model copy for kinematics, never the robot's.
    """

    def reset(self) -> None:  # noqa: B027 - optional hook
        """Forget any plan; the next ``act`` plans afresh from the observation it gets."""

    @abc.abstractmethod
    def act(self, obs: Observation) -> Action: ...

    @property
    def settled(self) -> bool:
        """True when the controller has no motion under way that its subtask still needs.

        The expert hands over to the next subtask once the predicate holds *and* its controller
        has settled, so a demonstration shows the whole motion (a grasp lifts its object clear
        and holds it still) instead of stopping at the first step the predicate flickers true.
        Controllers without a notion of a plan are always settled."""
        return True


class Task(abc.ABC):
    """A simulated task. Subclasses set the class attributes and implement the methods."""

    name: str = ""
    description: str = ""
    instruction: str = ""
    """A natural sentence asking for the whole task."""
    max_steps: int = 1500
    """Expert rollouts end after this many control steps."""

    @abc.abstractmethod
    def stages(self) -> list[Stage]:
        """Reported progress stages, in order (``SimRobot`` reads them once per reset)."""

    @abc.abstractmethod
    def subtasks(self) -> list[Subtask]:
        """Skill segments, in order; their names are skill names (read once per reset)."""

    @abc.abstractmethod
    def add_to_scene(self, spec: Any) -> None:
        """Add this task's objects (tables, bins, props) to the robot's model being built.

        ``spec`` is a ``hardware.sim.model.Scene``: MJCF fragments plus helpers (``add_table``,
        ``add_free_box``, ``add_static_box``, raw ``add``), in world coordinates; the robot
        starts at the world origin facing +x.
        """

    @abc.abstractmethod
    def reset(self, model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator) -> None:
        """Place objects and the robot for a seeded random layout."""

    @abc.abstractmethod
    def controllers(self) -> dict[str, SubtaskController]:
        """One fresh scripted controller per subtask name."""

    def sim_extras(self, model: mujoco.MjModel, data: mujoco.MjData) -> dict[str, Any]:
        """Task-specific privileged values added to ``SimState.extras`` (bin position, start pose, ...)."""
        return {}

    def success(self, state: SimState) -> bool:
        """Final success: by default the last stage's predicate."""
        return self.stages()[-1].predicate(state)
