"""Scene parsing of cam_high images: synthetic scenes with known objects, and real MuJoCo renders."""

from __future__ import annotations

import numpy as np
import pytest
from planners_support import TASK_SKILLS, sim_like_library

from planners import OfflinePlanner, PlanError
from planners.scene import parse_scene
from planners.spec import SkillNodeSpec, iter_nodes, skill_names

TAN = (222, 165, 115)


def tabletop(*objects: tuple[tuple[int, int, int], int, int, int]) -> np.ndarray:
    """A grey floor, a tan table, and coloured squares (rgb, row, col, size)."""
    img = np.full((240, 320, 3), 190, dtype=np.uint8)
    img[70:160, 60:260] = TAN
    for rgb, r, c, s in objects:
        img[r : r + s, c : c + s] = rgb
    return img


RED, GREEN, BLUE, YELLOW, DIRT = (200, 30, 30), (40, 160, 40), (40, 60, 200), (240, 215, 40), (107, 70, 40)


def test_objects_their_colours_and_rough_places() -> None:
    scene = parse_scene(tabletop((RED, 100, 80, 10), (BLUE, 100, 220, 10), (YELLOW, 140, 150, 8)))
    assert scene.table is not None
    colours = {b.colour: b for b in scene.blobs}
    assert set(colours) == {"red", "blue", "yellow"}
    assert colours["red"].where.endswith("left") and colours["blue"].where.endswith("right")
    assert colours["yellow"].where.endswith("centre")
    assert [b.colour for b in scene.blobs] == ["red", "yellow", "blue"]  # left to right
    assert scene.has("cube") and scene.has("socket") and scene.has("sponge") and not scene.has("trash")
    assert "a red object" in scene.describe()


def test_a_dirty_patch_on_the_table_is_a_stain() -> None:
    scene = parse_scene(tabletop((DIRT, 95, 120, 16)))
    assert scene.has("stain") and not scene.has("sponge")
    assert not parse_scene(tabletop()).has("stain")


def test_an_empty_table() -> None:
    scene = parse_scene(tabletop())
    assert scene.blobs == [] and scene.table is not None
    assert "no distinct coloured objects" in scene.describe()


def test_a_bad_image_is_a_plan_error() -> None:
    with pytest.raises(PlanError, match="RGB uint8"):
        parse_scene(np.zeros((10, 10), dtype=np.float32))  # type: ignore[arg-type]


LIB = sim_like_library()


def test_the_offline_planner_checks_the_scene() -> None:
    with pytest.raises(PlanError, match="the scene shows no trash"):
        OfflinePlanner().plan("clean up the trash", tabletop((YELLOW, 100, 100, 8)), LIB)
    plan = OfflinePlanner().plan("clean up the trash", tabletop((GREEN, 100, 100, 8)), LIB)
    assert skill_names(plan.tree) == TASK_SKILLS["clean_trash"]
    assert "green object" in plan.reasoning
    # with the check off, the scene is only described
    plan = OfflinePlanner(check_scene=False).plan("clean up the trash", tabletop((YELLOW, 100, 100, 8)), LIB)
    assert skill_names(plan.tree) == TASK_SKILLS["clean_trash"]


def test_sorting_takes_the_colours_from_the_scene_left_to_right() -> None:
    img = tabletop((BLUE, 100, 200, 9), (RED, 100, 90, 9), (GREEN, 130, 150, 9))
    plan = OfflinePlanner().plan("sort the workpieces", img, LIB)
    args = [n.args["colour"] for _, n, _ in iter_nodes(plan.tree) if isinstance(n, SkillNodeSpec)]
    assert args == ["red", "green", "blue"]
    with pytest.raises(PlanError, match="asks for yellow pieces but the scene shows red, green, blue"):
        OfflinePlanner().plan("sort the yellow pieces", img, LIB)


SIM_TASKS = ["clean_trash", "wipe_table", "transfer_cube", "insertion", "sort_workpiece", "deliver_tool"]
