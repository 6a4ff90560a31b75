"""Policy families through the public registry: a toy family registered from outside the package
trains with ``robomatch train --policy`` and loads from its directory like PVE-DP skills do."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import toy_family
from pvedp_support import observation_from, write_demo

from hardware.episodes import EpisodeReader
from robomatch_bt.cli import main
from skills.families import family_names, get_family, register_family, unregister_family
from skills.library import SkillLibrary


@pytest.fixture
def toy() -> Iterator[None]:
    register_family(toy_family.FAMILY)
    yield
    unregister_family(toy_family.FAMILY.name)


def test_a_family_registered_from_outside_trains_through_the_cli_and_loads(
    toy: None, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ep = write_demo(tmp_path / "eps", steps=30, seed=1)
    out = tmp_path / "toy_skill"
    rc = main(["train", "--policy", "toy-linear", "--data", str(ep.parent), "--subtask", "reach", "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["steps"] == 30 and summary["final_loss"] < summary["first_loss"]
    assert json.loads((out / "skill.json").read_text())["kind"] == "toy-linear"
    lib = SkillLibrary.from_directory(tmp_path, device="cpu")
    skill = lib.get("reach")
    assert isinstance(skill.policy, toy_family.ToyPolicy) and skill.meta["options"] == {"device": "cpu"}
    with EpisodeReader(ep) as r:
        action = skill.policy.act(observation_from(r, 0))
    assert action.qpos.shape == (14,) and np.isfinite(action.qpos).all()


def test_unknown_families_presets_and_settings_are_named(
    toy: None, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ep = write_demo(tmp_path / "eps", steps=20, seed=2)
    base = ["train", "--data", str(ep.parent), "--subtask", "reach", "--out", str(tmp_path / "x")]
    assert main([*base, "--policy", "act-v9"]) == 2
    err = capsys.readouterr().err
    assert "unknown policy family 'act-v9'" in err and "pvedp" in err and "toy-linear" in err
    assert main([*base, "--policy", "toy-linear", "--config", "huge"]) == 2
    assert "no preset 'huge'" in capsys.readouterr().err
    assert main([*base, "--policy", "toy-linear", "--no-quat"]) == 2
    assert "takes no settings" in capsys.readouterr().err
    with pytest.raises(ValueError, match="does not take"):
        get_family("pvedp").function("configure")("tiny", {"dropout": 0.1})


def test_pvedp_is_registered_with_its_presets_and_a_clash_is_refused() -> None:
    family = get_family("pvedp")
    assert "pvedp" in family_names() and "cpu-crop" in family.presets
    cfg = family.function("configure")("cpu-crop", {"cameras": ("cam_high",), "shift_px": 3})
    assert cfg.cameras == ("cam_high",) and set(cfg.crops) == {"cam_high"} and cfg.train.shift_px == 3
    with pytest.raises(ValueError, match="already registered"):
        register_family(toy_family.FAMILY.__class__(**{**toy_family.FAMILY.__dict__, "name": "pvedp"}))
