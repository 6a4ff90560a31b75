"""The committed trained skills (``trained/``): they load, carry their reports, and run
transfer_cube from a sentence with no scripted expert anywhere in the loop (whether the task
succeeds is measured in their eval reports, not asserted here)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from safetensors import safe_open

from robomatch_bt.cli import main
from skills.learned_checker import LearnedChecker
from skills.library import SkillLibrary
from skills.pvedp.policy import PVEDPPolicy

ROOT = Path(__file__).resolve().parents[1]
TRAINED = ROOT / "trained"
TRANSFER_CUBE = ("grasp_cube", "handover_cube")
ALL = tuple(sorted(f.parent.name for f in TRAINED.glob("*/skill.json")))

os.environ.setdefault("MUJOCO_GL", "egl")


def test_every_subtask_with_a_trained_skill_is_listed() -> None:
    assert set(TRANSFER_CUBE) <= set(ALL) and {"grasp_peg_and_socket", "insert_peg"} <= set(ALL)


@pytest.mark.parametrize("name", ALL)
def test_each_trained_skill_is_complete(name: str) -> None:
    d = TRAINED / name
    meta = json.loads((d / "skill.json").read_text())
    assert meta["kind"] == "pvedp" and meta["subtask"] == name and meta["checker"] == "learned"
    with safe_open(str(d / "model.safetensors"), "pt") as f:
        dtypes = {str(f.get_slice(k).get_dtype()) for k in f.keys()}  # noqa: SIM118 - safe_open has no iterator
    assert dtypes <= {"F16", "I64"}, dtypes
    report = json.loads((d / "eval.json").read_text())
    assert report["evaluated"] >= 50 and report["stop_on"] == "checker"
    assert (d / "loss.png").stat().st_size > 0 and (d / "TRAINING.md").is_file()
    checker = json.loads((d / "checker" / "checker.json").read_text())
    assert checker["report"]["heldout_false_done"] == 0


def test_the_library_loads_learned_policies_with_learned_checkers() -> None:
    lib = SkillLibrary.from_directory(TRAINED)
    for name in ALL:
        skill = lib.get(name)
        assert isinstance(skill.policy, PVEDPPolicy) and isinstance(skill.checker, LearnedChecker)


def test_on_the_real_robot_learned_policies_never_block_a_control_step() -> None:
    """``robomatch run --robot`` runs on the wall clock: its library's PVE-DP policies compute chunks
    in the background and hold the last command when none is ready (``never_wait``); a simulated
    run in lockstep keeps them blocking, so its outcomes do not depend on the machine's speed."""
    import argparse

    from robomatch_bt.cli._skill_flags import library_from_args

    def loaded(robot: str | None) -> PVEDPPolicy:
        args = argparse.Namespace(skills=str(TRAINED), robot=robot, backend=None, plugin=[], sim_checkers=False)
        policy = library_from_args(args, None).get("grasp_cube").policy
        assert isinstance(policy, PVEDPPolicy)
        return policy

    real = loaded("examples/real_robot.yaml")
    assert real.never_wait and real.background
    simulated = loaded(None)
    assert not simulated.never_wait and not simulated.background


def test_a_library_of_links_to_trained_skills_loads_them_and_names_what_stays_scripted(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """A library assembled from symlinks (to training runs, to trained/) loads the linked skills;
    a subtask left to the scripted expert is named in a warning, and a link cycle ends."""
    import logging

    from robomatch_bt.factories import load_library
    from skills.library import skill_files

    lib_dir = tmp_path / "lib"
    lib_dir.mkdir()
    (lib_dir / "grasp_cube").symlink_to(TRAINED / "grasp_cube", target_is_directory=True)
    (lib_dir / "loop").symlink_to(lib_dir, target_is_directory=True)
    assert [f.parent.name for f in skill_files(lib_dir)] == ["grasp_cube"]
    with caplog.at_level(logging.WARNING, logger="robomatch_bt.factories"):
        lib = load_library(str(lib_dir), task="transfer_cube")
    assert isinstance(lib.get("grasp_cube").policy, PVEDPPolicy)
    assert isinstance(lib.get("grasp_cube").checker, LearnedChecker)
    assert not isinstance(lib.get("handover_cube").policy, PVEDPPolicy)
    assert "handover_cube" in caplog.text and "grasp_cube" not in caplog.text


def test_transfer_cube_from_a_sentence_on_learned_skills_only(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(ROOT)  # ``--skills trained`` is the repository's folder
    rc = main(
        ["run", "hand the cube over to the other arm", "--task", "transfer_cube", "--seed", "1234"]
        + ["--skills", "trained", "--json", "--log-dir", str(tmp_path), "--max-replans", "0"]
    )
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == (0 if out["status"] == "SUCCESS" else 1)
    ran = {(s["skill"], s["policy"], s["checker"]) for s in out["subtasks"]}
    assert ("grasp_cube", "PVEDPPolicy", "LearnedChecker") in ran
    assert all(p == "PVEDPPolicy" and c == "LearnedChecker" for _, p, c in ran), ran
    assert all(s["source"].endswith(s["skill"]) for s in out["subtasks"])


@pytest.mark.parametrize(
    ("skill_json", "message"),
    [
        ('{"kind": "pvedp", "name": ', "not a readable skill file"),
        ("[1, 2]", "a JSON object is expected"),
        ('{"kind": "forest", "format_version": 1, "name": "x"}', "unknown skill kind 'forest'; registered"),
    ],
)
def test_a_broken_skill_json_is_an_error_that_names_the_file(tmp_path: Path, skill_json: str, message: str) -> None:
    from skills.library import load_skill_dir

    d = tmp_path / "grasp_cube"
    d.mkdir()
    (d / "skill.json").write_text(skill_json)
    with pytest.raises(ValueError, match=message) as err:
        load_skill_dir(d)
    assert str(d / "skill.json") in str(err.value)


def test_a_family_loader_refuses_another_familys_or_another_formats_skill(tmp_path: Path) -> None:
    from skills.act.skill import load_skill as load_act_skill
    from skills.pvedp.skill import load_skill as load_pvedp_skill

    with pytest.raises(ValueError, match="kind 'pvedp' is not 'act'"):
        load_act_skill(TRAINED / "grasp_cube")
    d = tmp_path / "grasp_cube"
    d.mkdir()
    meta = json.loads((TRAINED / "grasp_cube" / "skill.json").read_text())
    (d / "skill.json").write_text(json.dumps({**meta, "format_version": 99}))
    with pytest.raises(ValueError, match="format_version 99, expected 1"):
        load_pvedp_skill(d)
