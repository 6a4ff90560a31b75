"""The methods each table compares, the tasks it runs on, and the defaults: plain data, light
enough for the command line's parser (``robomatch experiment --help`` imports nothing more)."""

from __future__ import annotations

from dataclasses import dataclass

from robomatch_bt.experiments import paper


@dataclass(frozen=True)
class Method:
    """One row of a table: a policy family, its ``robomatch train`` flags, per subtask or end to end."""

    key: str
    label: str
    policy: str
    flags: tuple[str, ...] = ()
    whole_task: bool = False
    base: str | None = None
    """For an aggregated row (``aggregated``): the key of the behaviour-cloned method it fine-tunes."""


def aggregated(method: Method, rounds: int) -> Method:
    """``method``'s skills after ``rounds`` rounds of data aggregation (``robomatch aggregate``):
    a row of its own beside the behaviour-cloned one, ``<key>+agg<rounds>``. An end-to-end
    policy is aggregated on the whole task (the expert finishes every stage it did not reach)."""
    return Method(
        f"{method.key}+agg{rounds}",
        f"{method.label} + {rounds} agg. rounds",
        method.policy,
        method.flags,
        whole_task=method.whole_task,
        base=method.key,
    )


METHODS: dict[str, tuple[Method, ...]] = {
    "table5": (
        Method("dp", "DP", "pvedp", ("--no-fe-ema", "--no-quat")),
        Method("dp_quat", "DP + quat", "pvedp", ("--no-fe-ema",)),
        Method("dp_fe_ema", "DP + FE-EMA", "pvedp", ("--no-quat",)),
        Method("pvedp", "PVE-DP", "pvedp"),
        Method("act", "ACT", "act"),
    ),
    "table3": (
        Method("amn", "AMN (tree of per-subtask PVE-DP)", "pvedp"),
        Method("act_e2e", "ACT (end to end)", "act", whole_task=True),
        Method("dp_e2e", "DP (end to end)", "pvedp", ("--no-fe-ema", "--no-quat"), whole_task=True),
        Method("pvedp_e2e", "PVE-DP (end to end)", "pvedp", whole_task=True),
    ),
}
"""The methods of each table, in the paper's row order."""

TASKS: dict[str, tuple[str, ...]] = {"table5": tuple(paper.TABLE5), "table3": tuple(paper.TABLE3)}
"""The simulated tasks each table can be run on (those the paper reports)."""

RECIPE_ALL: tuple[str, ...] = ("--shift", "4")
"""Training flags every method gets: random-shift augmentation (the cpu-crop skills' recipe)."""

RECIPE_PVEDP: dict[str, tuple[str, ...]] = {
    "transfer_cube": ("--aux-objects", "cube,cube@right,cube@left"),
    "insertion": ("--aux-objects", "peg,socket,peg@right,socket@left"),
    "clean_trash": ("--aux-objects", "trash,trash@right"),
}
"""Per task, what the DP variants also get (ACT takes no auxiliary targets): the objects'
positions as auxiliary targets, in the world and in the gripper frames, and deterministic DDIM at
run time. The recipe that made trained/handover_cube work; without it the ablation would
measure mostly its absence (the same plain BC hand-over scored 0/20)."""


RECIPE_SUBTASK: dict[str, tuple[str, ...]] = {
    "grasp_cube": ("--hide-state", "grippers"),
    "grasp_peg_and_socket": ("--hide-state", "grippers"),
    "grasp_trash": ("--hide-state", "grippers"),
}
"""Per subtask, what every method's skill for it also gets: the grasps never see the grippers'
measured openings. Behaviour cloning otherwise copies them as its phase signal: a 2,000-step DP
grasp_cube with them visible closed its gripper halfway 10 cm above the cube and stayed there
(0/50 whole transfer_cube); trained/grasp_cube and trained/grasp_peg_and_socket hide them too.
End-to-end policies see them (they have no subtask to hide them in)."""


def recipe_flags(task: str, policy: str, subtask: str | None = None) -> tuple[str, ...]:
    """The ``robomatch train`` flags of the shared recipe for one method's family on ``task``
    (and for its skill of ``subtask``; None: an end-to-end policy)."""
    flags = RECIPE_ALL + RECIPE_SUBTASK.get(subtask or "", ())
    if policy != "pvedp":
        return flags
    return (*flags, *RECIPE_PVEDP.get(task, ()), "--noise-scale", "0")


AGGREGATE_FIRST_SEED = 5000
"""First rollout seed of the aggregation rounds; every method's skills are rolled out on the same
seeds (round k of R x E: E seeds from 5000 + (k - 1) E), never the demonstrations' nor the evaluation's."""

DEFAULT_PRESET = "cpu-crop"
DEFAULT_CAMERAS = ("cam_high", "cam_left_wrist", "cam_right_wrist")
"""Every method's cameras unless ``--cameras`` says otherwise: the paper's three. A bimanual
subtask needs each arm's wrist view: with cpu-crop's two (cam_high, right wrist), DP grasped
insertion's socket with a blind left arm and touched nothing on 14 of 14 seeds."""
DEFAULT_IMAGE_SIZE = (240, 320)
FIRST_EVAL_SEED = 1000
