"""gymnasium's own env checker passes on every task's env, wrapped (``gym.make``) and unwrapped.

Before: ``check_env`` raised on every task (``info["sim"]`` held a ``SimState``, which cannot be
compared), and six warnings said the observation bounds were infinite. Two warnings remain by
design: the action space is in physical units (joint radians, base m/s and rad/s, see
``hardware.sim.gym``), and checking a wrapped env always warns that it is wrapped.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")
pytest.importorskip("mujoco")

from gymnasium.utils.env_checker import check_env  # noqa: E402

import hardware.sim.gym as rgym  # noqa: E402
from hardware.sim.tasks import available_task_names  # noqa: E402

PHYSICAL_ACTIONS = "For Box action spaces, we recommend using a symmetric and normalized space"
WRAPPED = "is different from the unwrapped version"


def _checked(env: Any, **kwargs: bool) -> list[str]:
    """Run ``check_env``; the messages of every warning it gave."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, **kwargs)
    return [str(w.message) for w in caught]


def _unexpected(messages: list[str], wrapped: bool) -> list[str]:
    allowed = (PHYSICAL_ACTIONS, WRAPPED) if wrapped else (PHYSICAL_ACTIONS,)
    return [m for m in messages if not any(a in m for a in allowed)]


@pytest.mark.parametrize("task", available_task_names())
@pytest.mark.parametrize("wrapped", [True, False], ids=["wrapped", "unwrapped"])
def test_check_env_passes_on_every_task(task: str, wrapped: bool) -> None:
    env = gym.make(rgym.env_id(task), cameras=(), max_steps=50)
    try:
        target = env if wrapped else env.unwrapped
        # The render check makes an rgb_array env from the spec and renders cam_high.
        messages = _checked(target)
    finally:
        env.close()
    assert _unexpected(messages, wrapped) == [], messages
    assert any(PHYSICAL_ACTIONS in m for m in messages)


def test_check_env_passes_with_cameras_in_the_observation() -> None:
    env = gym.make(rgym.env_id("transfer_cube"), cameras=("cam_high", "cam_left_wrist"), image_size=(24, 32))
    try:
        messages = _checked(env.unwrapped, skip_render_check=True)
    finally:
        env.close()
    assert _unexpected(messages, wrapped=False) == [], messages


def test_infos_of_the_same_state_compare_equal_and_share_nothing() -> None:
    from gymnasium.utils.env_checker import data_equivalence
    from gymnasium.utils.passive_env_checker import data_shares_objects

    env = rgym.RoboMatchEnv("wipe_table", cameras=())
    try:
        env.action_space.seed(4)
        action = env.action_space.sample()
        runs = []
        for _ in range(2):
            env.reset(seed=4)
            runs.append(env.step(action))
        (obs_a, _, _, _, info_a), (obs_b, _, _, _, info_b) = runs
        assert data_equivalence(info_a, info_b, exact=True)
        assert data_equivalence(obs_a, obs_b, exact=True)
        assert not data_shares_objects(info_a, info_b)
        assert not data_shares_objects(obs_a, obs_b)
        assert "sim" not in info_a
        assert isinstance(info_a["extras"]["cleaned_cells"], np.ndarray)
    finally:
        env.close()
