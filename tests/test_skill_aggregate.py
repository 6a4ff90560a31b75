"""Data aggregation with the expert in the loop, checkers trained from rollouts, per-camera crops.

Real parts throughout: expert demonstrations recorded from the MuJoCo transfer_cube, a tiny PVE-DP
trained on them by the CLI, its rollouts corrected by the scripted expert and written as episode
files, and a learned checker recorded from those rollouts.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from hardware.episodes import STEP_SOURCES, EpisodeReader, list_episodes
from robomatch_bt.cli import main
from skills.aggregate import wilson_interval
from skills.data import crop_frame, load_segments, prepare_frame
from skills.learned_checker import LearnedChecker, ambiguous, calibrate_threshold, held_labels
from skills.library import load_skill_dir
from skills.pvedp.config import PVEDPConfig, preset

os.environ.setdefault("MUJOCO_GL", "egl")
torch.set_num_threads(1)


@pytest.fixture(scope="module")
def tiny_grasp(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """Two real transfer_cube demonstrations (cam_high 48x64) and a tiny grasp_cube skill trained on them."""
    d = tmp_path_factory.mktemp("agg")
    demos = d / "demos"
    rc = main(
        ["collect", "--task", "transfer_cube", "--episodes", "2", "--out", str(demos)]
        + ["--cameras", "cam_high", "--image-size", "48x64"]
    )
    assert rc == 0
    skill = d / "grasp_cube"
    rc = main(
        ["train", "--data", str(demos), "--subtask", "grasp_cube", "--config", "tiny", "--out", str(skill)]
        + ["--steps", "3", "--no-progress"]
    )
    assert rc == 0
    return demos, skill


def test_an_aggregation_round_records_corrections_and_fine_tunes(tiny_grasp: tuple[Path, Path], tmp_path: Path) -> None:
    demos, skill = tiny_grasp
    out = tmp_path / "agg"
    rc = main(
        ["aggregate", "--skill", str(skill), "--data", str(demos), "--task", "transfer_cube", "--out", str(out)]
        + ["--rounds", "1", "--episodes", "2", "--steps", "2", "--timeout", "0.3", "--no-progress", "--json"]
    )
    assert rc == 0
    report = json.loads((out / "aggregate.json").read_text())
    first, final = report["rounds"]
    assert first["rollouts"] == 2 and first["successes"] == 0  # 15 steps of a 3-step policy grasp nothing
    assert first["corrections_kept"] == 2  # the expert finished both from where the policy left off
    assert final["round"] == 1 and final["rollouts"] == 2
    assert (out / "aggregate.png").stat().st_size > 0
    episodes = list_episodes(out / "round_1" / "episodes")
    assert len(episodes) == 2
    for path in episodes:
        with EpisodeReader(path) as r:
            sources = [STEP_SOURCES[i] for i in r.step_source]
            assert sources[0] == "demo" or "policy" in sources  # grasp_cube is first: no prefix
            assert "correction" in sources
            # the subtask's trainable part is exactly the correction
            ((name, start, end),) = r.segments(trainable=True)
            assert name == "grasp_cube" and set(sources[start:end]) == {"correction"}
            assert end == len(r)
            assert r.meta["version"] == 2
    # fine-tuned from the starting weights, on demonstrations + corrections
    ckpt = json.loads((out / "round_1" / "skill" / "checkpoint.json").read_text())
    assert ckpt["extra"]["episodes"] == 4
    assert json.loads((out / "round_1" / "skill" / "skill.json").read_text())["name"] == "grasp_cube"


def test_a_resumed_aggregation_keeps_finished_rounds_and_copies_the_final_skill(
    tiny_grasp: tuple[Path, Path], tmp_path: Path
) -> None:
    """An experiment's aggregation step runs with --resume: what finished is not done again."""
    demos, skill = tiny_grasp
    out, final = tmp_path / "agg", tmp_path / "library" / "grasp_cube"
    base = ["aggregate", "--skill", str(skill), "--data", str(demos), "--task", "transfer_cube", "--out", str(out)]
    base += ["--episodes", "1", "--steps", "2", "--timeout", "0.3", "--no-progress", "--no-final-eval", "--resume"]
    assert main([*base, "--rounds", "1"]) == 0
    first_rollouts = (out / "round_1" / "rollouts.json").stat().st_mtime_ns
    first_weights = (out / "round_1" / "skill" / "model.safetensors").stat().st_mtime_ns
    assert main([*base, "--rounds", "2", "--final", str(final)]) == 0
    assert (out / "round_1" / "rollouts.json").stat().st_mtime_ns == first_rollouts  # not rolled out again
    assert (out / "round_1" / "skill" / "model.safetensors").stat().st_mtime_ns == first_weights  # not retrained
    report = json.loads((out / "aggregate.json").read_text())
    assert [r["round"] for r in report["rounds"]] == [0, 1]  # both rounds' rows, the first from its record
    assert report["settings"] == {
        "rounds": 2,
        "episodes": 1,
        "steps": 2,
        "seeds_from": 5000,
        "keep": "last",
        "prefix_skills": None,
    }
    assert report["kept_round"] == 2
    assert report["rounds"][1]["seeds"] == [5001, 5001]  # round 2 rolled out the next seed
    assert (final / "skill.json").is_file() and not list(final.glob("train_state.*"))
    assert load_skill_dir(final).name == "grasp_cube"
    assert load_skill_dir(str(final)).name == "grasp_cube"  # a path as text, as a user types it
    round2 = (out / "round_2" / "skill" / "model.safetensors").read_bytes()
    assert (final / "model.safetensors").read_bytes() == round2


def _steps_of(episode: Path) -> tuple[list[list[float]], list[int], list[tuple[str, int]]]:
    """An episode's actions, step sources and subtask marks (what training reads of it)."""
    with EpisodeReader(episode) as r:
        return np.round(r.action, 6).tolist(), r.step_source.tolist(), r.marks


def test_a_round_stopped_part_way_goes_on_after_its_last_recorded_rollout(
    tiny_grasp: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A session can end mid-round: --resume keeps the rollouts recorded so far (and their
    episodes), drops the half-written one, and rolls out only the seeds left, each as it would
    have come out in one go. Interrupted final rollouts go on the same way."""
    demos, skill = tiny_grasp
    out = tmp_path / "agg"
    base = ["aggregate", "--skill", str(skill), "--data", str(demos), "--task", "transfer_cube", "--out", str(out)]
    base += ["--rounds", "1", "--episodes", "2", "--steps", "2", "--timeout", "0.3", "--no-progress", "--resume"]
    assert main(base) == 0
    round_dir = out / "round_1"
    assert not (round_dir / "rollouts.partial.json").exists()  # the finished round has its record
    assert "round 1 rollout 2/2: seed 5001" in capsys.readouterr().err  # a log says how far a round is
    whole = json.loads((round_dir / "rollouts.json").read_text())
    first, second = list_episodes(round_dir / "episodes")
    first_bytes, second_steps = first.read_bytes(), _steps_of(second)
    outcomes = json.loads((out / "aggregate.json").read_text())["rounds"]
    # the state a stop after the first rollout leaves: its record, its episode, a half-written one
    (round_dir / "rollouts.json").unlink()
    shutil.rmtree(round_dir / "skill")
    (out / "aggregate.json").unlink()
    second.unlink()
    half_written = round_dir / "episodes" / f".{second.name}.tmp"
    half_written.write_bytes(b"half an episode")
    recorded = {"seed": 5000, "policy_success": False, "policy_steps": 15, "takeover_step": 3}
    recorded |= {"corrected": True, "episode": str(first), "prefix_ok": True}
    partial = {"seeds": [5000, 5001], "seconds": 2.0, "outcomes": [recorded]}
    (round_dir / "rollouts.partial.json").write_text(json.dumps(partial))
    # and one final rollout recorded (said to succeed, which a rerun of it would not)
    final_journal = out / "final_rollouts.partial.json"
    said = {"seed": 5002, "success": True, "steps": 15}
    assert main(base[:-1] + ["--no-final-eval", "--resume"]) == 0  # round 1 goes on and fine-tunes
    assert "1 of 2 rollouts already done" in capsys.readouterr().err
    final_journal.write_text(json.dumps({"skill": str(round_dir / "skill"), "outcomes": [said]}))
    (out / "aggregate.json").unlink()
    assert main(base) == 0
    again = json.loads((round_dir / "rollouts.json").read_text())
    assert again["corrections_kept"] == whole["corrections_kept"] == 2
    assert list_episodes(round_dir / "episodes") == [first, second]
    assert first.read_bytes() == first_bytes  # the recorded rollout was not rolled out again
    assert not half_written.exists()
    assert _steps_of(second) == second_steps  # the seed left came out as it did in one go
    final = json.loads((out / "aggregate.json").read_text())["rounds"][-1]
    assert final["seeds"] == [5002, 5003] and final["rollouts"] == 2
    assert outcomes[-1]["successes"] == 0  # a 3-step policy grasps nothing in 15 steps...
    assert final["successes"] == 1  # ...so the success is the journal's seed 5002, not rolled out again
    assert not final_journal.exists()


def test_keep_best_keeps_the_round_whose_rollouts_succeeded_most(tiny_grasp: tuple[Path, Path], tmp_path: Path) -> None:
    """A later round can be worse than an earlier one: ``--keep best`` makes the best measured round the result."""
    demos, skill = tiny_grasp
    out, final = tmp_path / "agg", tmp_path / "library" / "grasp_cube"
    base = ["aggregate", "--skill", str(skill), "--data", str(demos), "--task", "transfer_cube", "--out", str(out)]
    base += ["--episodes", "1", "--steps", "2", "--timeout", "0.3", "--no-progress", "--resume", "--rounds", "2"]
    assert main([*base, "--keep", "best", "--no-final-eval"]) == 2  # nothing to compare the last round with
    assert main([*base, "--keep", "best", "--final", str(final)]) == 0
    report = json.loads((out / "aggregate.json").read_text())
    assert [(r["round"], r["successes"]) for r in report["rounds"]] == [(0, 0), (1, 0), (2, 0)]
    assert report["kept_round"] == 2 and report["settings"]["keep"] == "best"  # a tie keeps the later round
    assert (final / "model.safetensors").read_bytes() == (out / "round_2" / "skill" / "model.safetensors").read_bytes()
    copied = (final / "skill.json").stat().st_mtime_ns
    # round 2's rollouts are round 1's policy at work: say it succeeded there, as a better round would
    record = out / "round_2" / "rollouts.json"
    row = json.loads(record.read_text())
    record.write_text(json.dumps({**row, "successes": 1, "success_rate": 1.0, "ci95": list(wilson_interval(1, 1))}))
    report["rounds"][2]["from_the_first_run"] = True
    (out / "aggregate.json").write_text(json.dumps(report))
    assert main([*base, "--keep", "best", "--final", str(final)]) == 0
    report = json.loads((out / "aggregate.json").read_text())
    assert report["kept_round"] == 1 and report["final_skill"] == str(out / "round_1" / "skill")
    assert report["rounds"][2]["from_the_first_run"]  # the final rollouts were not run again
    assert (final / "model.safetensors").read_bytes() == (out / "round_1" / "skill" / "model.safetensors").read_bytes()
    assert (final / "skill.json").stat().st_mtime_ns > copied  # evaluations of the earlier copy read as older


def test_policy_steps_are_never_trained_on(tmp_path: Path) -> None:
    from hardware.episodes import EpisodeWriter
    from hardware.interface import Action, Observation

    w = EpisodeWriter(tmp_path, task="synthetic", durable=False)
    for t in range(10):
        obs = Observation.at_rest(np.full(14, t / 10), t=t * 0.02)
        w.add(obs, Action(qpos=np.full(14, t / 10)), source="demo" if t < 3 else "policy" if t < 6 else "correction")
        if t in (2, 9):
            w.mark_subtask_end("a" if t == 2 else "b")
    with pytest.raises(ValueError, match="step source"):
        w.add(obs, Action(qpos=np.zeros(14)), source="guess")
    path = w.close()
    with EpisodeReader(path) as r:
        assert r.segments() == [("a", 0, 3), ("b", 3, 10)]
        assert r.segments(trainable=True) == [("a", 0, 3), ("b", 6, 10)]
    segs = load_segments([path], (), (8, 8), subtask="b")
    assert len(segs) == 1 and (segs[0].start, segs[0].end) == (6, 10)
    assert segs[0].state[0, 0] == pytest.approx(0.6)


def test_calibration_keeps_every_held_out_failure_from_saying_done() -> None:
    # group 0: a failure with a 3-frame stretch at 0.8 (a confident false "done")
    # group 1: a success whose done frames score 0.9
    scores = np.array([0.1, 0.8, 0.8, 0.8, 0.2, 0.1, 0.2, 0.3, 0.9, 0.9, 0.9])
    labels = np.array([0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1], dtype=np.float32)
    groups = np.array([0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1])
    th, false_done, recall = calibrate_threshold(scores, labels, groups, consecutive=3)
    assert 0.8 < th < 0.9 and false_done == 0 and recall == 1.0
    # with one frame enough, a single 0.95 spike in a failure pushes the threshold past the success
    spiky = scores.copy()
    spiky[2] = 0.95
    th1, _, recall1 = calibrate_threshold(spiky, labels, groups, consecutive=1)
    assert th1 > 0.95 and recall1 == 0.0
    # never below the floor, even when everything separates
    th2, _, _ = calibrate_threshold(np.array([0.0, 0.01, 0.02]), np.array([0, 0, 1.0]), np.zeros(3, int), 1)
    assert th2 == 0.5
    # not-done frames just before or after the goal are ambiguous, one long before is not; a done
    # stretch shorter than the gap is a flicker of the predicate and ambiguous too
    labels = np.array([0, 0, 0, 0, 1, 1, 1, 0, 0, 0, 1, 0], dtype=np.float32)
    amb = ambiguous(labels, np.zeros(12, int), gap=2, min_run=2)
    assert amb.tolist() == [False, False, True, True, False, False, False, True, True, True, True, True]


def test_hold_frames_make_done_mean_the_goal_has_held_that_long_per_rollout() -> None:
    """With ``hold_frames`` a frame is done only after the ground truth held that many frames in a
    row; runs restart after a flicker and never carry over from one rollout to the next."""
    labels = np.array([0, 1, 1, 1, 1, 0, 1, 1, 1, 1, 1], dtype=np.float32)
    groups = np.array([0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1])
    held = held_labels(labels, groups, hold=3)
    assert held.tolist() == [0, 0, 0, 1, 1, 0, 0, 0, 0, 1, 1]
    assert held_labels(labels, groups, hold=0) is labels


def test_checker_cli_trains_on_rollouts_and_eval_reports_agreement(
    tiny_grasp: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import shutil

    _, trained = tiny_grasp
    skill = tmp_path / "grasp_cube"
    shutil.copytree(trained, skill)
    rc = main(
        ["checker", "--skill", str(skill), "--task", "transfer_cube", "--seeds", "20-21", "--expert-seeds", "22-23"]
        + ["--timeout", "0.3", "--steps", "20", "--image-size", "24x32", "--json"]
        + ["--camera", "cam_high,cam_right_wrist"]  # the wrist sees the cube between the fingers
    )
    assert rc == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    loaded = LearnedChecker.load(skill / "checker")
    assert loaded.cfg.camera == "cam_high" and loaded.cfg.other_cameras == ("cam_right_wrist",)
    assert "cam_right_wrist" in load_skill_dir(skill).cameras()  # rendered wherever the skill runs
    data = out["data"]
    assert data["policy_rollouts"] == 2 and data["expert_rollouts"] == 2
    assert data["positive_frames"] >= 2 * 25  # each expert success runs 25 steps past the goal
    assert out["checker"]["threshold"] >= 0.5
    assert json.loads((skill / "skill.json").read_text())["checker"] == "learned"
    assert isinstance(LearnedChecker.load(skill / "checker"), LearnedChecker)
    rc = main(
        ["eval", "--skill", str(skill), "--task", "transfer_cube", "--seeds", "30"]
        + ["--timeout", "0.2", "--json", "--report", str(tmp_path / "r.json")]
    )
    assert rc == 0
    res = json.loads((tmp_path / "r.json").read_text())
    assert res["stop_on"] == "checker" and res["checker_kind"] == "learned"
    assert set(res["checker"]) == {"on_successes", "on_failures", "false_successes"}
    assert len(res["success_ci95"]) == 2


def test_checker_cli_adds_frames_recorded_from_another_policy_and_refuses_another_view(
    tiny_grasp: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import shutil

    _, trained = tiny_grasp
    weak, skill = tmp_path / "weak", tmp_path / "grasp_cube"
    shutil.copytree(trained, weak)
    shutil.copytree(trained, skill)
    common = ["--task", "transfer_cube", "--timeout", "0.3", "--steps", "20", "--image-size", "24x32", "--json"]
    weak_args = ["--seeds", "40-41", "--expert-seeds", "44-45", "--frames", str(tmp_path / "weak.npz")]
    assert main(["checker", "--skill", str(weak), *weak_args, *common]) == 0
    capsys.readouterr()
    args = ["checker", "--skill", str(skill), "--seeds", "42-43", "--extra-frames", str(tmp_path / "weak.npz"), *common]
    assert main(args) == 0
    data = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["data"]
    assert data["policy_rollouts"] == 2
    extra = data["extra_frames"][str(tmp_path / "weak.npz")]
    assert extra["rollouts"] == 4 and extra["positive"] >= 25  # the weak run's policy and expert rollouts
    # frames of another camera would teach the checker a view it never sees: refused, with the fix
    meta = json.loads((tmp_path / "weak.json").read_text())
    (tmp_path / "weak.json").write_text(json.dumps({**meta, "view": {"camera": "cam_left_wrist", "crop": None}}))
    assert main(args) == 2
    assert "record them again" in capsys.readouterr().err
    assert main([*args[: -len(common)], "--extra-frames", str(tmp_path / "missing.npz"), *common]) == 2
    assert main([*args, "--camera", ","]) == 2
    assert "names no camera" in capsys.readouterr().err


def test_crops_are_fractions_applied_before_resizing() -> None:
    img = np.zeros((240, 320, 3), dtype=np.uint8)
    img[120:, 160:] = 255  # bottom-right quadrant white
    assert crop_frame(img, (0.5, 0.5, 1.0, 1.0)).shape == (120, 160, 3)
    assert prepare_frame(img, (12, 16), (0.5, 0.5, 1.0, 1.0)).min() == 255
    small = img[::2, ::2]  # the same crop at another resolution sees the same region
    assert prepare_frame(small, (12, 16), (0.5, 0.5, 1.0, 1.0)).min() == 255
    cfg = preset("cpu-crop")
    assert cfg.crops["cam_high"] and "cam_high" in cfg.cameras
    with pytest.raises(ValueError, match="not one of the policy's cameras"):
        PVEDPConfig.model_validate({**cfg.model_dump(), "crops": {"cam_left_wrist": (0, 0, 1, 1)}})
    with pytest.raises(ValueError, match="top < bottom"):
        PVEDPConfig.model_validate({**cfg.model_dump(), "crops": {"cam_high": (0.6, 0, 0.5, 1)}})


def test_a_takeover_past_saving_retries_from_earlier_in_the_rollout(tmp_path: Path) -> None:
    """A hand-over policy that holds still for 60 steps and then lets the cube drop: from a step
    after the drop the expert cannot finish (nothing to hand over), so the correction starts at an
    earlier step of the policy's own rollout, and the kept episode says which steps were whose."""
    from hardware.interface import Action, Observation
    from hardware.sim.tasks.expert import CLOSED, OPEN
    from robomatch_bt.testing import FunctionChecker
    from skills.aggregate import TAKEOVER_TRIES, collect_corrections
    from skills.base import NoArgs, Policy, Skill, SkillSpec

    class StillThenDrop(Policy):
        def reset(self, args: NoArgs) -> None:
            self.steps, self.start = 0, None

        def act(self, obs: Observation) -> Action:
            if self.start is None:
                self.start = obs.qpos.copy()
            self.steps += 1
            q = self.start.copy()
            q[13] = OPEN if self.steps > 60 else CLOSED  # at step 61 the cube falls to the table
            return Action(qpos=q, base_vel=np.zeros(2))

    spec = SkillSpec("handover_cube", "hand the cube over", arms="both", subtask="handover_cube")
    skill = Skill(spec=spec, policy=StillThenDrop(), checker=FunctionChecker(lambda obs: False))
    result = collect_corrections(skill, "transfer_cube", [11], tmp_path, cameras=(), timeout_s=4.0, rng_seed=1)
    (r,) = result.rollouts
    assert not r.policy_success and r.corrected
    assert r.takeover_step == 45  # rng_seed 1, seed 11 draws step 181 first (past the drop): 181 -> 90 -> 45
    assert TAKEOVER_TRIES >= 4  # from at most 200 policy steps, halving reaches step 60 or earlier
    with EpisodeReader(list_episodes(tmp_path)[0]) as ep:
        sources = [STEP_SOURCES[i] for i in ep.step_source]
    assert sources.count("policy") == r.takeover_step and "correction" in sources


def test_aggregation_from_a_prefix_of_skills_trains_on_the_corrections_only(tmp_path: Path) -> None:
    """With prefix skills the hand-over starts where a tree's grasp hands over; the grasp's steps
    are recorded as policy steps, so neither subtask's training imitates anything but the expert."""
    from hardware.interface import Action, Observation
    from robomatch_bt.testing import FunctionChecker
    from skills.aggregate import collect_corrections
    from skills.base import NoArgs, Policy, Skill, SkillSpec
    from skills.sim_experts import sim_expert_library

    class Still(Policy):
        def reset(self, args: NoArgs) -> None:
            self.start: np.ndarray | None = None

        def act(self, obs: Observation) -> Action:
            if self.start is None:
                self.start = obs.qpos.copy()
            return Action(qpos=self.start.copy(), base_vel=np.zeros(2))

    grasp = sim_expert_library(["transfer_cube"]).get("grasp_cube")
    spec = SkillSpec("handover_cube", "hand the cube over", arms="both", subtask="handover_cube")
    skill = Skill(spec=spec, policy=Still(), checker=FunctionChecker(lambda obs: False))
    result = collect_corrections(
        skill, "transfer_cube", [11], tmp_path, cameras=(), timeout_s=1.0, rng_seed=0, prefix=(grasp,)
    )
    (r,) = result.rollouts
    assert r.prefix_ok and not r.policy_success and r.corrected
    with EpisodeReader(list_episodes(tmp_path)[0]) as ep:
        sources = [STEP_SOURCES[i] for i in ep.step_source]
        (_, grasp_end), (_, end) = ep.marks
        trainable = ep.segments(trainable=True)
    assert set(sources[: grasp_end + 1]) == {"policy"}  # the prefix skill's steps
    assert sources[grasp_end + 1 : grasp_end + 1 + r.takeover_step] == ["policy"] * r.takeover_step
    assert [(n, s) for n, s, _ in trainable] == [("handover_cube", grasp_end + 1 + r.takeover_step)]
    assert set(sources[trainable[0][1] : end + 1]) == {"correction"}


def test_demonstrations_from_a_prefix_of_skills_start_where_the_tree_hands_over(tmp_path: Path) -> None:
    """The grasp runs as a skill (ended by its checker), then the scripted expert hands over from
    that state: a kept episode whose hand-over segment is all demonstration, grasp all policy."""
    from skills.aggregate import collect_prefix_demos
    from skills.sim_experts import sim_expert_library

    grasp = sim_expert_library(["transfer_cube"]).get("grasp_cube")
    (a,) = collect_prefix_demos([grasp], "transfer_cube", "handover_cube", [11], tmp_path, cameras=())
    assert a.prefix_ok and a.done and a.episode is not None
    with EpisodeReader(Path(a.episode)) as ep:
        sources = [STEP_SOURCES[i] for i in ep.step_source]
        (g, grasp_end), (h, end) = ep.marks
        trainable = ep.segments(trainable=True)
        cube_z = ep.object_poses["cube"][:, 2]
    assert (g, h) == ("grasp_cube", "handover_cube") and end == len(sources) - 1
    assert set(sources[: grasp_end + 1]) == {"policy"} and set(sources[grasp_end + 1 :]) == {"demo"}
    assert trainable == [("handover_cube", grasp_end + 1, end + 1)]
    assert cube_z[grasp_end] > cube_z[0]  # handed over with the cube off the table...
    from hardware.sim.robot import SimRobot
    from skills.evaluate import run_expert_prefix

    robot = SimRobot("transfer_cube", seed=11, cameras=())
    n = [0]
    run_expert_prefix(robot, robot.reset(11), 1, on_step=lambda o, a: n.__setitem__(0, n[0] + 1))
    robot.disconnect()
    assert grasp_end + 1 < n[0] - 30  # ...as soon as the checker said so, not where the expert settles


def test_demonstrations_from_a_prefix_need_its_skills(tmp_path: Path) -> None:
    """No prefix skills for a later subtask is refused (the episode would start from the reset,
    not from where a tree hands over), as is a prefix for the wrong subtasks."""
    from skills.aggregate import collect_prefix_demos
    from skills.sim_experts import sim_expert_library

    handover = sim_expert_library(["transfer_cube"]).get("handover_cube")
    with pytest.raises(ValueError, match="prefix skills cover"):
        collect_prefix_demos([], "transfer_cube", "handover_cube", [11], tmp_path, cameras=())
    with pytest.raises(ValueError, match="prefix skills cover"):
        collect_prefix_demos([handover], "transfer_cube", "handover_cube", [11], tmp_path, cameras=())
    assert not list(tmp_path.iterdir())


def test_collect_from_prefix_skills_needs_a_later_subtask(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    base = ["collect", "--task", "transfer_cube", "--episodes", "1", "--out", str(tmp_path / "d")]
    assert main([*base, "--subtask", "handover_cube"]) == 2
    assert "--prefix-skills and --subtask go together" in capsys.readouterr().err
    (tmp_path / "lib").mkdir()
    assert main([*base, "--prefix-skills", str(tmp_path / "lib"), "--subtask", "handover_cube"]) == 2
    assert "no trained skill for subtask(s) ['grasp_cube']" in capsys.readouterr().err
    assert main([*base, "--prefix-skills", str(tmp_path / "lib"), "--subtask", "grasp_cube"]) == 2
    assert "first subtask" in capsys.readouterr().err


def test_an_end_to_end_rollout_is_finished_by_the_expert_from_the_stage_it_reached(tmp_path: Path) -> None:
    """An end-to-end policy that grasps (the expert's grasp inside it) and then holds still: the
    rollout reaches the grasp stage and stalls; the expert takes over at a drawn step, finishing the
    grasp first only when the takeover comes before the grasp was done, and the whole-task training
    data of the episode is exactly the correction."""
    from hardware.interface import Action, Observation
    from robomatch_bt.testing import FunctionChecker
    from skills.aggregate import collect_corrections
    from skills.base import NoArgs, Policy, Skill, SkillSpec
    from skills.sim_experts import sim_expert_library

    grasp = sim_expert_library(["transfer_cube"]).get("grasp_cube")

    class GraspThenStill(Policy):
        def reset(self, args: NoArgs) -> None:
            grasp.policy.reset(args)

        def act(self, obs: Observation) -> Action:
            return grasp.policy.act(obs)

    spec = SkillSpec("transfer_cube_e2e", "transfer the cube", arms="all", subtask=None)
    skill = Skill(spec=spec, policy=GraspThenStill(), checker=FunctionChecker(lambda obs: False))
    stages_seen: dict[int, list[str]] = {}
    for rng_seed in (0, 1):  # rng_seed 0 draws a takeover at step 127, 1 at step 141 (the grasp held from 127)
        out = tmp_path / str(rng_seed)
        result = collect_corrections(skill, "transfer_cube", [11], out, cameras=(), timeout_s=6.0, rng_seed=rng_seed)
        (r,) = result.rollouts
        assert not r.policy_success and r.corrected and r.takeover_step is not None
        with EpisodeReader(list_episodes(out)[0]) as ep:
            sources = [STEP_SOURCES[i] for i in ep.step_source]
            marks = ep.marks
        assert sources[: r.takeover_step] == ["policy"] * r.takeover_step
        assert set(sources[r.takeover_step :]) == {"correction"}
        assert [n for n, _ in marks] == ["grasp_cube", "handover_cube"] and marks[-1][1] == len(sources) - 1
        grasp_end = marks[0][1]
        stages_seen[rng_seed] = [sources[grasp_end], "late" if grasp_end < r.takeover_step else "early"]
        (seg,) = load_segments(list_episodes(out), (), (8, 8), subtask=None)
        assert (seg.start, seg.end) == (r.takeover_step, len(sources))
    # one takeover came after the policy's grasp (the expert only handed over), one before it
    assert sorted(stages_seen.values()) == [["correction", "early"], ["policy", "late"]], stages_seen


def test_an_end_to_end_skill_aggregates_on_the_whole_task(tiny_grasp: tuple[Path, Path], tmp_path: Path) -> None:
    """``robomatch aggregate`` on a ``train --whole-task`` skill: the rollout runs the whole task,
    the expert finishes it, and the round fine-tunes an end-to-end policy on demos + correction."""
    demos, _ = tiny_grasp
    e2e = tmp_path / "transfer_cube_e2e"
    train = ["train", "--data", str(demos), "--whole-task", "--config", "tiny", "--out", str(e2e), "--steps", "2"]
    assert main([*train, "--no-progress"]) == 0
    out = tmp_path / "agg"
    rc = main(
        ["aggregate", "--skill", str(e2e), "--data", str(demos), "--task", "transfer_cube", "--out", str(out)]
        + ["--rounds", "1", "--episodes", "1", "--steps", "2", "--timeout", "0.3", "--no-progress", "--no-final-eval"]
    )
    assert rc == 0
    (row,) = json.loads((out / "aggregate.json").read_text())["rounds"]
    assert row["rollouts"] == 1 and row["successes"] == 0 and row["corrections_kept"] == 1
    (episode,) = list_episodes(out / "round_1" / "episodes")
    with EpisodeReader(episode) as r:
        assert [n for n, _ in r.marks] == ["grasp_cube", "handover_cube"]  # the expert did every stage
    meta = json.loads((out / "round_1" / "skill" / "skill.json").read_text())
    assert meta["name"] == "transfer_cube_e2e" and meta.get("subtask") is None
    ckpt = json.loads((out / "round_1" / "skill" / "checkpoint.json").read_text())
    assert ckpt["extra"]["episodes"] == 3  # two demonstrations and the corrected rollout
