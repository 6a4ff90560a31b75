"""``robomatch experiment``: both tables end to end on real MuJoCo at a tiny budget (tiny preset,
one demonstration, two training steps, two seeds, one robot second per run), well-formed
JSON / Markdown / plot, a rerun that skips finished work and resumes an unfinished training,
``--dry-run``'s plan, and the settings it refuses."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import pytest

from robomatch_bt.cli import main
from robomatch_bt.experiments.index import ordering, write_index
from robomatch_bt.experiments.plan import ExperimentError, configure, parse_seed_count, seed_spec

os.environ.setdefault("MUJOCO_GL", "egl")

# Each table's fixture takes about 25 s of CPU; on a machine shared with long trainings its wall
# time can pass the suite's 600 s limit, which counts the fixture's setup.
LIMIT_S = 1800

TINY = [
    "--config",
    "tiny",
    "--cameras",
    "cam_high",
    "--demos",
    "1",
    "--steps",
    "2",
    "--seeds",
    "2",
    "--image-size",
    "48x64",
]
TINY += ["--eval-seconds", "1", "--workers", "1", "--threads", "1", "--no-progress"]


def _argv(table: str, task: str, work: Path, *extra: str) -> list[str]:
    return ["experiment", table, "--task", task, *TINY, "--out", str(work), "--results", str(work / "results"), *extra]


def _state(work: Path) -> dict[str, Any]:
    return json.loads((work / "experiment.json").read_text())


@pytest.fixture(scope="module")
def table5(tmp_path_factory: pytest.TempPathFactory) -> Path:
    work = tmp_path_factory.mktemp("table5")
    assert main(_argv("table5", "transfer_cube", work)) == 0
    return work


@pytest.fixture(scope="module")
def table3(tmp_path_factory: pytest.TempPathFactory) -> Path:
    work = tmp_path_factory.mktemp("table3")
    assert main(_argv("table3", "clean_trash", work)) == 0
    return work


@pytest.mark.slow
@pytest.mark.timeout(LIMIT_S)
def test_table5_writes_json_markdown_and_plot(table5: Path) -> None:
    path = table5 / "results" / "table5_transfer_cube.json"
    summary = json.loads(path.read_text())
    assert summary["format_version"] == 1 and summary["table"] == "table5" and summary["task"] == "transfer_cube"
    assert [r["label"] for r in summary["rows"]] == ["DP", "DP + quat", "DP + FE-EMA", "PVE-DP", "ACT"]
    assert [r["paper"] for r in summary["rows"]] == [80, 98, 94, 100, 86]
    for r in summary["rows"]:
        assert r["n"] == 2 and 0 <= r["successes"] <= 2 and len(r["ci95"]) == 2
        assert [s["stage"] for s in r["stages"]] == ["right_touch", "right_lift", "left_touch", "handover"]
        assert r["ran"][0]["skill"] == "grasp_cube"  # one robot second: the tree's first skill at least ran
    assert {x["policy"] for r in summary["rows"][:4] for x in r["ran"]} == {"PVEDPPolicy"}
    assert {x["policy"] for x in summary["rows"][4]["ran"]} == {"ACTPolicy"}
    assert summary["rows"][0]["train_flags"] == ["--no-fe-ema", "--no-quat"]
    # the shared recipe: every DP variant gets the aux targets and deterministic DDIM, ACT the shift
    assert {tuple(r["recipe_flags"]) for r in summary["rows"][:4]} == {
        ("--shift", "4", "--aux-objects", "cube,cube@right,cube@left", "--noise-scale", "0")
    }
    assert summary["rows"][4]["recipe_flags"] == ["--shift", "4"]
    for r in summary["rows"]:  # the grasp hides the grippers' readings from every method; the hand-over sees them
        assert r["skill_flags"]["grasp_cube"][2:4] == ["--hide-state", "grippers"]
        assert "--hide-state" not in r["skill_flags"]["handover_cube"]
    act, dp = (
        json.loads((table5 / "skills" / m / "grasp_cube" / "checkpoint.json").read_text()) for m in ("act", "dp")
    )
    assert act["config"]["hidden_state"] == dp["config"]["hidden_state"] == [6, 13]
    assert summary["budget"]["demos"] == 1 and summary["budget"]["eval_seeds"] == "1000-1001"
    assert all(t["total_steps"] == 4 for t in summary["training"].values())
    assert summary["wall_time_s"]["total"] > 0 and summary["wall_time_s"]["train"] > 0
    for r in summary["rows"]:  # each skill alone from the expert's prefix: where whole-task success is 0 for all
        assert [a["subtask"] for a in r["alone"]] == ["grasp_cube", "handover_cube"]
        assert all(a["n"] + a["prefix_failures"] == 2 and 0 <= a["successes"] <= a["n"] for a in r["alone"])
    md = path.with_suffix(".md").read_text()
    assert "| method | whole task | rate | 95% CI | paper |" in md and "| PVE-DP | " in md and "| 100% |" in md
    assert (
        "Each skill alone, started from the scripted expert's prefix" in md
        and "| method | grasp_cube | handover_cube |" in md
    )
    assert path.with_suffix(".png").stat().st_size > 1000


@pytest.mark.slow
@pytest.mark.timeout(LIMIT_S)
def test_the_results_page_puts_both_tasks_of_table5_beside_the_papers(table5: Path) -> None:
    page = (table5 / "results.md").read_text()
    assert "## Table V, both tasks" in page
    dp = next(line for line in page.splitlines() if line.startswith("| DP | "))
    assert "| 80% |" in dp and "| 36% |" in dp and "not run" in dp  # insertion was not measured here
    assert "- transfer_cube, ordering ours: " in page and "the paper's (same methods): PVE-DP > DP + quat" in page
    assert "### Table V in simulation: the PVE-DP ablation (transfer_cube)" in page
    assert "![table5_transfer_cube](results/table5_transfer_cube.png)" in page
    combined = json.loads((table5 / "results" / "table5.json").read_text())
    assert combined["tasks"] == ["transfer_cube"] and len(combined["rows"]) == 5
    assert combined["rows"][3]["tasks"]["transfer_cube"]["paper"] == 1.0 and combined["rows"][3]["label"] == "PVE-DP"
    assert (table5 / "results" / "table5.png").stat().st_size > 1000

    # a person's discussion of the table is kept on the page when it is written again
    (table5 / "results" / "table5_transfer_cube.discussion.md").write_text("## Why ours differ\n\nFewer steps.\n")
    write_index(table5 / "results")
    page = (table5 / "results.md").read_text()
    assert "### Why ours differ\n\nFewer steps." in page


def test_ordering_ranks_methods_and_joins_ties() -> None:
    assert ordering({"dp": 0.5, "pvedp": 0.9, "act": 0.5}) == "PVE-DP > DP = ACT"
    # measured rates: a higher one whose interval overlaps the next one's is not called better
    apart = {"pvedp": (0.8, 0.97), "dp": (0.35, 0.62), "act": (0.3, 0.6)}
    assert ordering({"pvedp": 0.9, "dp": 0.48, "act": 0.44}, apart) == "PVE-DP > DP ≳ ACT"
    assert ordering({}) == ""


@pytest.mark.slow
@pytest.mark.timeout(LIMIT_S)
def test_a_rerun_skips_finished_work_and_resumes_an_unfinished_training(table5: Path) -> None:
    runs = {k: v["runs"] for k, v in _state(table5)["steps"].items()}
    assert set(runs.values()) == {1} and len(runs) == 1 + 5 * (2 + 1 + 2)  # collect; per method 2 trainings, 3 evals
    assert main(_argv("table5", "transfer_cube", table5)) == 0
    assert {k: v["runs"] for k, v in _state(table5)["steps"].items()} == runs  # nothing ran again

    # a training killed after its last checkpoint but before it wrote skill.json: resumed, then re-evaluated
    (table5 / "skills" / "pvedp" / "handover_cube" / "skill.json").unlink()
    assert main([*_argv("table5", "transfer_cube", table5), "--dry-run", "--json"]) == 0
    assert main(_argv("table5", "transfer_cube", table5)) == 0
    again = {k: v["runs"] for k, v in _state(table5)["steps"].items()}
    assert {k for k, v in again.items() if v == 2} == {
        "train pvedp/handover_cube",
        "eval pvedp_1s",
        "eval pvedp.handover_cube",  # the skill alone is measured again too; grasp_cube's report stands
    }


@pytest.mark.slow
@pytest.mark.timeout(LIMIT_S)
def test_dry_run_lists_what_exists_and_what_would_run(table5: Path, capsys: pytest.CaptureFixture[str]) -> None:
    capsys.readouterr()
    assert main([*_argv("table5", "transfer_cube", table5), "--dry-run", "--json"]) == 0
    plan = json.loads(capsys.readouterr().out)
    assert [s["kind"] for s in plan[:4]] == ["collect", "train", "train", "eval"]
    assert {s["status"] for s in plan} == {"done"}
    assert plan[1]["command"].startswith("robomatch train --data ") and "--no-fe-ema --no-quat" in plan[1]["command"]
    evals = [s for s in plan if s["kind"] in ("eval", "eval_skill")]  # --eval-seconds limits every evaluated run
    assert len(evals) == 15 and all("--timeout 1 " in s["command"] + " " for s in evals), [s["command"] for s in evals]
    assert all(s["output"].endswith("_1s.json") for s in evals)

    fresh = table5.parent / "fresh"
    assert main([*_argv("table5", "insertion", fresh), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "0 done, 0 to resume, 26 to run" in out
    assert "left: 20 training steps and 15 evaluations (no pace measured in this folder yet)" in out
    assert "robomatch collect --task insertion --episodes 1" in out
    assert "train act/insert_peg" in out and "--policy act" in out
    assert not fresh.exists()  # a dry run writes nothing

    rounds = ["--methods", "dp", "--rounds", "1", "--dry-run", "--json"]
    assert main([*_argv("table5", "insertion", fresh, *rounds)]) == 0  # default: the tree's hand-over
    aggregate = {s["name"]: s["command"] for s in json.loads(capsys.readouterr().out) if s["kind"] == "aggregate"}
    first, second = aggregate["aggregate dp+agg1/grasp_peg_and_socket"], aggregate["aggregate dp+agg1/insert_peg"]
    assert "--prefix-skills" not in first  # the first subtask starts from the reset either way
    assert f"--prefix-skills {fresh / 'skills' / 'dp+agg1'} " in second  # after the row's aggregated grasp
    assert main([*_argv("table5", "insertion", fresh, *rounds), "--round-prefix", "expert"]) == 0
    aggregate = {s["name"]: s["command"] for s in json.loads(capsys.readouterr().out) if s["kind"] == "aggregate"}
    assert "--prefix-skills" not in aggregate["aggregate dp+agg1/insert_peg"]  # the expert's prefix


@pytest.mark.slow
@pytest.mark.timeout(LIMIT_S)
def test_table3_runs_end_to_end_policies_as_one_leaf_trees(table3: Path) -> None:
    summary = json.loads((table3 / "results" / "table3_clean_trash.json").read_text())
    rows = {r["method"]: r for r in summary["rows"]}
    assert list(rows) == ["amn", "act_e2e", "dp_e2e", "pvedp_e2e"]
    assert rows["amn"]["paper"] == [74, 70, 54, 50]
    assert [s["stage"] for s in rows["amn"]["stages"]] == ["Grasp", "Move", "Throw", "Back"]
    for key in ("act_e2e", "dp_e2e", "pvedp_e2e"):
        assert [(x["skill"], x["checker"]) for x in rows[key]["ran"]] == [("clean_trash_e2e", "PredicateChecker")]
    budget = summary["training"]
    assert budget["amn"]["total_steps"] == 8 and budget["amn"]["steps_each"] == 2
    assert all(budget[k]["total_steps"] == 8 and budget[k]["steps_each"] == 8 for k in ("act_e2e", "dp_e2e"))
    md = (table3 / "results" / "table3_clean_trash.md").read_text()
    assert "| method | Grasp | Move | Throw | Back | whole task |" in md and "paper 74%" in md
    assert (table3 / "results" / "table3_clean_trash.png").stat().st_size > 1000
    e2e = json.loads((table3 / "skills" / "dp_e2e" / "clean_trash_e2e" / "skill.json").read_text())
    assert e2e["subtask"] is None and e2e["arms"] == "all"


@pytest.mark.slow
@pytest.mark.timeout(LIMIT_S)
def test_eval_names_the_valid_skills_for_an_unknown_whole_task_skill(
    table3: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    skills = str(table3 / "skills" / "dp_e2e")
    argv = ["eval", "--skills", skills, "--task", "clean_trash", "--whole-task-skill", "clean_trash_e3e"]
    assert main([*argv, "--seeds", "1000", "--report", str(table3 / "x.json")]) == 2
    assert "clean_trash_e2e" in capsys.readouterr().err


def test_another_budget_in_the_same_folder_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = configure(
        "table5", "transfer_cube", demos=1, steps=2, seeds="2", preset="tiny", image_size=(48, 64), out=tmp_path
    )
    from robomatch_bt.experiments.run import load_state, save_state

    save_state(cfg, load_state(cfg))
    assert main(_argv("table5", "transfer_cube", tmp_path, "--steps", "3")) == 2
    err = capsys.readouterr().err
    assert "another budget" in err and "steps 2 there, 3 asked" in err


def test_a_running_step_keeps_its_wall_time_on_disk(tmp_path: Path) -> None:
    """A table takes several sessions and a session's end may kill the process outright: the wall
    time of the step it was in is saved while the step runs, not only when it ends."""
    import time

    from robomatch_bt.experiments.run import StepFailed, run

    cfg = configure(
        "table5", "transfer_cube", demos=1, steps=2, seeds="2", preset="tiny", image_size=(48, 64), out=tmp_path
    )
    seen: list[float] = []

    def slow_collect(step: Any, log_file: Path) -> int:
        time.sleep(0.5)
        seen.append(_state(tmp_path)["steps"]["collect transfer_cube"]["seconds"])  # still running
        return 1

    with pytest.raises(StepFailed, match="collect transfer_cube failed"):
        run(cfg, slow_collect, clock_every=0.1)
    assert seen and seen[0] >= 0.3
    record = _state(tmp_path)["steps"]["collect transfer_cube"]
    assert record["runs"] == 1 and record["seconds"] >= 0.5 and record["machines"]


def _record_many(out: str, name: str, n: int) -> None:
    from robomatch_bt.experiments.run import load_state, save_step

    cfg = configure("table5", "transfer_cube", demos=1, steps=2, seeds="2", preset="tiny", image_size=(48, 64), out=out)
    state = load_state(cfg)
    for i in range(n):
        save_step(cfg, state, name, {"kind": "train", "seconds": float(i + 1), "runs": 1})


def test_two_processes_on_one_folder_keep_each_others_records(tmp_path: Path) -> None:
    """Table V's methods split over two processes (one per core) write one experiment.json."""
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    procs = [ctx.Process(target=_record_many, args=(str(tmp_path), f"train {m}/grasp_cube", 60)) for m in ("dp", "act")]
    for p in procs:
        p.start()
    for p in procs:
        p.join(120)
        assert p.exitcode == 0
    steps = _state(tmp_path)["steps"]
    assert steps["train dp/grasp_cube"]["seconds"] == 60.0 and steps["train act/grasp_cube"]["seconds"] == 60.0


def test_settings_that_cannot_make_the_table_are_refused() -> None:
    with pytest.raises(ExperimentError, match="transfer_cube or insertion"):
        configure("table5", "clean_trash", out="x")
    with pytest.raises(ExperimentError, match="its methods: amn, act_e2e"):
        configure("table3", "clean_trash", methods=("dp",), out="x")
    with pytest.raises(ExperimentError, match="unseen"):
        configure("table5", "transfer_cube", demos=10, seeds="0-9", out="x")
    with pytest.raises(ExperimentError, match="no preset"):
        configure("table5", "transfer_cube", preset="huge", out="x")


def test_seeds_are_a_count_or_a_list() -> None:
    assert parse_seed_count(None) == list(range(1000, 1050))
    assert parse_seed_count("3") == [1000, 1001, 1002]
    assert parse_seed_count("1000-1002,1005") == [1000, 1001, 1002, 1005]
    assert seed_spec([1000, 1001, 1002, 1005, 1007, 1008]) == "1000-1002,1005,1007-1008"
    cfg = configure("table3", "clean_trash", out="x")
    assert (cfg.demos, cfg.steps, cfg.preset) == (50, 8000, "cpu-crop")
    assert cfg.cameras == ("cam_high", "cam_left_wrist", "cam_right_wrist")  # the paper's three, whatever the preset


def test_a_run_loads_all_its_code_at_the_start_and_records_which(table5: Path) -> None:
    """Steps run in the experiment's process and import lazily: a run of hours must not mix the
    code it started with and an edit made meanwhile, so everything is loaded up front."""
    import pkgutil
    import sys

    from robomatch_bt.experiments.run import CODE_PACKAGES, freeze_code

    version = freeze_code()
    for name in CODE_PACKAGES:
        package = sys.modules[name]
        for info in pkgutil.walk_packages(package.__path__, f"{name}."):
            assert info.name.endswith("__main__") or info.name in sys.modules, info.name
    assert version
    records = _state(table5)["steps"].values()
    assert records and all(r["code"] for r in records)  # each step says which code ran it


def test_an_evaluation_whose_seeds_crashed_is_set_aside_not_counted(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """A bug (here: the robot's act raising a TypeError) is not the skills' failure: the seed is an
    ERROR in the report, and the experiment stops with the report set aside instead of tabling 0%."""
    from hardware.sim.robot import SimRobot
    from robomatch_bt.experiments.plan import Step
    from robomatch_bt.experiments.run import _refuse_crashed, crashed_seeds

    def broken_act(self: SimRobot, action: Any) -> None:
        raise TypeError("merge_by_arms() missing 1 required positional argument: 'layout'")

    monkeypatch.setattr(SimRobot, "act", broken_act)
    report = tmp_path / "eval" / "dp.json"
    argv = [
        "eval",
        "--skills",
        "sim-experts",
        "--task",
        "transfer_cube",
        "--seeds",
        "0-1",
        "--report",
        str(report),
        "--workers",
        "1",
    ]
    assert main(argv) == 0
    assert "2 seeds could not run" in capsys.readouterr().err
    assert [s for s, _ in crashed_seeds(report)] == [0, 1]
    step = Step(kind="eval", name="eval dp", argv=argv, output=report)
    with pytest.raises(ExperimentError, match=r"eval dp: 2 seeds could not run \(seed 0: TypeError: merge_by_arms"):
        _refuse_crashed(step)
    assert not report.exists() and (tmp_path / "eval" / "dp.crashed.json").is_file()
    assert (tmp_path / "eval" / "dp.crashed.md").is_file()  # a rerun evaluates again; the evidence stays


@pytest.mark.slow
@pytest.mark.timeout(LIMIT_S)
def test_aggregation_rounds_add_a_row_per_method_and_a_rerun_keeps_them(
    table5: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """--rounds R: each method's behaviour-cloned skills go through R rounds of expert-corrected
    rollouts (robomatch aggregate) into a row of their own; the BC rows stay as they were.
    --round-subtasks: only those skills; the others enter the row as BC left them."""
    work = tmp_path / "t5"
    shutil.copytree(table5, work)  # the BC skills and their evaluations, with their times
    agg = ["--methods", "pvedp", "--rounds", "1", "--round-episodes", "1", "--round-steps", "1"]
    agg += ["--round-subtasks", "grasp_cube"]
    capsys.readouterr()
    assert main([*_argv("table5", "transfer_cube", work, *agg), "--dry-run"]) == 0
    plan = capsys.readouterr().out
    assert "6 done, 0 to resume, 5 to run" in plan  # collect, 2 trainings, 3 evaluations of BC; 2 + 3 more
    # at the pace the BC steps measured; one round and the final rollouts of the kept round's skill
    assert "left: 1 training step, 2 aggregation rollouts and 3 evaluations: about" in plan
    assert "rollouts not timed yet" in plan
    # a round under way records its rollouts with their time: the rest are estimated at that pace
    partial = work / "aggregate" / "pvedp+agg1" / "grasp_cube" / "round_1" / "rollouts.partial.json"
    partial.parent.mkdir(parents=True)
    partial.write_text(json.dumps({"seeds": [5000], "seconds": 40.0, "outcomes": [{"seed": 5000}]}))
    assert main([*_argv("table5", "transfer_cube", work, *agg), "--dry-run"]) == 0
    plan = capsys.readouterr().out
    assert "left: 1 training step, 1 aggregation rollout and 3 evaluations: about" in plan
    assert "40 s an aggregation rollout" in plan
    assert "[resume] aggregate pvedp+agg1/grasp_cube (round 1 of 1: 1 of 1 rollouts)" in plan
    shutil.rmtree(partial.parent.parent.parent)  # the fake record goes before the real run
    assert main(_argv("table5", "transfer_cube", work, *agg)) == 0
    summary = json.loads((work / "results" / "table5_transfer_cube.json").read_text())
    rows = {r["method"]: r for r in summary["rows"]}
    row = rows["pvedp+agg1"]
    assert row["base"] == "pvedp" and row["n"] == 2 and len(row["alone"]) == 2
    assert row["paper"] == rows["pvedp"]["paper"]  # the paper's figure of the same architecture
    assert rows["dp"]["base"] is None  # the other BC rows are still in the table, not aggregated
    budget = summary["training"]["pvedp+agg1"]
    assert budget["steps_each"] == 2 + 1 and budget["total_steps"] == (2 + 1) + 2
    assert budget["aggregation"]["seeds"] == "5000-5001" and budget["aggregation"]["subtasks"] == ["grasp_cube"]
    assert budget["aggregation"]["kept_rounds"] == {"grasp_cube": 1}  # both rounds failed their rollout: the later
    runs = {k: v["runs"] for k, v in _state(work)["steps"].items()}
    assert {k for k in runs if "+agg1" in k} == {
        "aggregate pvedp+agg1/grasp_cube",
        "aggregate pvedp+agg1/handover_cube",
        "eval pvedp+agg1_1s",
        "eval pvedp+agg1.grasp_cube",
        "eval pvedp+agg1.handover_cube",
    }

    def weights(skill: Path) -> bytes:
        return (skill / "model.safetensors").read_bytes()

    final = work / "skills" / "pvedp+agg1"
    assert weights(final / "grasp_cube") == weights(
        work / "aggregate" / "pvedp+agg1" / "grasp_cube" / "round_1" / "skill"
    )
    assert weights(final / "handover_cube") == weights(work / "skills" / "pvedp" / "handover_cube")  # as BC left it
    assert not (work / "aggregate" / "pvedp+agg1" / "handover_cube" / "round_1").exists()
    assert "PVE-DP + 1 agg. rounds" in (work / "results" / "table5_transfer_cube.md").read_text()
    assert "after aggregation" in (work / "results.md").read_text()

    assert main(_argv("table5", "transfer_cube", work, *agg)) == 0
    assert {k: v["runs"] for k, v in _state(work)["steps"].items()} == runs  # nothing ran again
    rolled = (work / "aggregate" / "pvedp+agg1" / "grasp_cube" / "round_1" / "rollouts.json").stat().st_mtime_ns
    assert main(_argv("table5", "transfer_cube", work, *agg, "--round-keep", "last")) == 0
    again = {k: v["runs"] - runs.get(k, 0) for k, v in _state(work)["steps"].items()}
    assert again["aggregate pvedp+agg1/grasp_cube"] == 1 and again["aggregate pvedp+agg1/handover_cube"] == 0
    assert again["eval pvedp+agg1_1s"] == 0  # the last round is the one kept before: its evaluations stand
    assert (work / "aggregate" / "pvedp+agg1" / "grasp_cube" / "round_1" / "rollouts.json").stat().st_mtime_ns == rolled
    assert "The skill kept is the last round's" in (work / "results" / "table5_transfer_cube.md").read_text()
    other = ["--methods", "pvedp", "--rounds", "1", "--round-episodes", "1", "--round-steps", "1"]
    assert main(_argv("table5", "transfer_cube", work, *other)) == 2  # handover_cube now in the rounds: refused


def test_aggregation_seeds_never_overlap_the_evaluation() -> None:
    with pytest.raises(ExperimentError, match="aggregation rollouts use seeds 5000-5089"):
        configure("table5", "transfer_cube", seeds="5050-5059", rounds=2, out="x")
    assert configure("table5", "transfer_cube", rounds=2, out="x", round_keep="last").aggregate_seeds() == range(
        5000, 5060
    )
    assert configure("table5", "transfer_cube", rounds=2, out="x").aggregate_seeds() == range(5000, 5090)


@pytest.mark.slow
@pytest.mark.timeout(LIMIT_S)
def test_table3_aggregates_an_end_to_end_policy_on_the_whole_task(table3: Path, tmp_path: Path) -> None:
    """--rounds on Table III: an end-to-end policy's row is aggregated too, on whole-task rollouts,
    with as many fine-tuning steps a round as the tree's skills get together (the same budget)."""
    work = tmp_path / "t3"
    shutil.copytree(table3, work)
    agg = ["--methods", "dp_e2e", "--rounds", "1", "--round-episodes", "1", "--round-steps", "1"]
    assert main(_argv("table3", "clean_trash", work, *agg, "--round-subtasks", "grasp_trash,move_to_bin")) == 0
    summary = json.loads((work / "results" / "table3_clean_trash.json").read_text())
    rows = {r["method"]: r for r in summary["rows"]}
    assert rows["dp_e2e+agg1"]["base"] == "dp_e2e"
    budget = summary["training"]["dp_e2e+agg1"]
    assert budget["steps_each"] == 8 + 2 and budget["total_steps"] == 10  # one round of 1 step x 2 subtasks
    work_dir = work / "aggregate" / "dp_e2e+agg1" / "clean_trash_e2e"
    report = json.loads((work_dir / "aggregate.json").read_text())
    assert report["settings"]["steps"] == 2 and report["rounds"][0]["rollouts"] == 1
    final = json.loads((work / "skills" / "dp_e2e+agg1" / "clean_trash_e2e" / "skill.json").read_text())
    assert final["subtask"] is None and final["arms"] == "all"


@pytest.mark.slow
@pytest.mark.timeout(LIMIT_S)
def test_the_table_grows_as_evaluations_finish(table5: Path, tmp_path: Path) -> None:
    """A run of hours shows each row once it is evaluated: after dp's evaluation the results hold
    its row and name pvedp as pending, even though the run then stops at pvedp's."""
    from robomatch_bt.cli.experiment import _execute
    from robomatch_bt.experiments.run import StepFailed, run

    work = tmp_path / "t5"
    shutil.copytree(table5, work)
    for key in ("dp", "pvedp"):
        (work / "eval" / f"{key}_1s.json").unlink()
    shutil.rmtree(work / "results")
    cfg = configure(
        "table5",
        "transfer_cube",
        demos=1,
        steps=2,
        seeds="2",
        preset="tiny",
        cameras=("cam_high",),
        image_size=(48, 64),
        methods=("dp", "pvedp"),
        out=work,
        results=work / "results",
        workers=1,
        threads=1,
        eval_seconds=1,
        progress=False,
    )

    def execute(step: Any, log_file: Path) -> int:
        return 1 if step.name.startswith("eval pvedp") else _execute(step, log_file)

    with pytest.raises(StepFailed, match="eval pvedp"):
        run(cfg, execute)
    summary = json.loads((work / "results" / "table5_transfer_cube.json").read_text())
    rows = [r["method"] for r in summary["rows"]]
    assert "dp" in rows and "pvedp" not in rows and summary["pending"] == ["pvedp"]
    assert "not evaluated yet: pvedp" in (work / "results" / "table5_transfer_cube.md").read_text()
    assert (work / "results.md").is_file()
    # --report-only writes the same table from the folder and runs nothing
    (work / "results" / "table5_transfer_cube.json").unlink()
    recorded = _state(work)["steps"]
    assert main(_argv("table5", "transfer_cube", work, "--methods", "dp,pvedp", "--report-only")) == 0
    again = json.loads((work / "results" / "table5_transfer_cube.json").read_text())
    assert [r["method"] for r in again["rows"]] == rows and again["pending"] == ["pvedp"]
    assert _state(work)["steps"] == recorded


def test_an_unfinished_aggregation_says_where_it_stands(tmp_path: Path) -> None:
    """The plan's line for an aggregation under way, read from the records it leaves behind."""
    from robomatch_bt.experiments.plan import _aggregation_progress

    def progress() -> str:
        return _aggregation_progress(tmp_path, rounds=2, episodes=30, round_steps=1500)

    one = tmp_path / "round_1"
    one.mkdir()
    assert progress() == "round 1 of 2: 0 of 30 rollouts"
    (one / "rollouts.partial.json").write_text(json.dumps({"seconds": 9.0, "outcomes": [{"seed": 5000}] * 7}))
    assert progress() == "round 1 of 2: 7 of 30 rollouts"
    (one / "rollouts.json").write_text(json.dumps({"rollouts": 30, "rollout_seconds": 400.0}))
    assert progress() == "round 1 of 2: fine-tuning, 0 of 1500 steps"
    (one / "skill").mkdir()
    (one / "skill" / "train_state.json").write_text(json.dumps({"step": 750}))
    assert progress() == "round 1 of 2: fine-tuning, 750 of 1500 steps"
    (one / "skill" / "train_state.json").write_text(json.dumps({"step": 1500}))
    assert progress() == "round 2 of 2: 0 of 30 rollouts"
    two = tmp_path / "round_2"
    (two / "skill").mkdir(parents=True)
    (two / "rollouts.json").write_text(json.dumps({"rollouts": 30}))
    (two / "skill" / "train_state.json").write_text(json.dumps({"step": 1500}))
    (tmp_path / "final_rollouts.partial.json").write_text(json.dumps({"outcomes": [{"seed": 5060}] * 12}))
    assert progress() == "final rollouts: 12 of 30"
