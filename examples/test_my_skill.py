"""How to unit-test a skill and its transitions in simulation with pytest.

    pytest examples/test_my_skill.py

Three patterns: a library skill on its own, a tree's subtask order, and a skill you write
yourself (here a tiny "nudge the base forward" skill) checked for its transitions.
"""

from __future__ import annotations

import numpy as np

from hardware.interface import Action, Observation
from robomatch_bt import sequence, skill
from robomatch_bt.testing import assert_subtask_order, make_skill, run_tree_in_sim
from skills.sim_experts import sim_expert_library


def test_grasp_trash_alone_succeeds() -> None:
    result = run_tree_in_sim(skill("grasp_trash"), task="clean_trash", seed=4)
    assert result.status == "SUCCESS", result.reason


def test_clean_trash_subtasks_run_in_order() -> None:
    tree = sequence(skill("grasp_trash"), skill("move_to_bin"), skill("throw_trash"), skill("return_to_start"))
    result = run_tree_in_sim(tree, task="clean_trash", seed=5)
    assert_subtask_order(result, ["grasp_trash", "move_to_bin", "throw_trash", "return_to_start"])


def test_my_own_skill_and_its_transitions() -> None:
    def forward(obs: Observation) -> Action:
        return Action(qpos=obs.qpos.copy(), base_vel=np.array([0.2, 0.0]))

    nudge = make_skill("nudge_forward", act=forward, done=lambda obs: obs.base_pose[0] > 0.3, arms="base")
    library = sim_expert_library(["clean_trash"])
    library.add(nudge)
    result = run_tree_in_sim(skill("nudge_forward"), task="clean_trash", library=library)
    assert result.status == "SUCCESS"
    changes = [(e.from_status, e.to_status) for e in result.transitions if e.skill == "nudge_forward"]
    assert changes == [("INVALID", "RUNNING"), ("RUNNING", "SUCCESS")]
