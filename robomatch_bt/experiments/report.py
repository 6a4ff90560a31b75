"""An experiment's table: ``<results>/<table>_<task>.json``, ``.md`` and ``.png``, our figures
(from the ``robomatch eval`` reports, Wilson 95% intervals) beside the paper's, with the training
budget and the wall time it took."""

from __future__ import annotations

import datetime
import json
import os
import platform
from pathlib import Path
from typing import Any

from hardware.atomic_file import write_json_atomic
from robomatch_bt._version import __version__
from robomatch_bt.experiments import paper
from robomatch_bt.experiments.methods import Method, recipe_flags
from robomatch_bt.experiments.plan import (
    ExperimentConfig,
    ExperimentError,
    Step,
    aggregate_dir,
    eval_report,
    eval_step,
    evaluates_skills_alone,
    family_config,
    plan,
    reported,
    result_path,
    rollout_records,
    seed_spec,
    skill_dirs,
    skill_eval_report,
    skills_dir,
    subtasks,
    train_steps,
)

REPORT_VERSION = 1

TITLES = {
    "table5": "Table V in simulation: the PVE-DP ablation",
    "table3": "Table III in simulation: AMN (a tree of per-subtask skills) against end-to-end policies",
}


def training_budget(cfg: ExperimentConfig, methods: tuple[Method, ...]) -> dict[str, Any]:
    """Per method: its skills, steps each, total gradient steps and batch size."""
    out: dict[str, Any] = {}
    for m in methods:
        steps = train_steps(cfg, m)
        names = [d.name for d in skill_dirs(cfg, m)]
        batch = int(family_config(m.policy, cfg.preset, cfg.cameras).train.batch_size)
        total = steps * len(names)
        if m.base is not None and not m.whole_task:  # skills left out of the rounds keep their BC steps
            total = sum(cfg.steps + cfg.rounds_of(n) * cfg.round_steps for n in names)
        out[m.key] = {
            "policy": m.policy,
            "flags": list(m.flags),
            "skills": names,
            "steps_each": steps,
            "total_steps": total,
            "batch_size": batch,
            "samples": total * batch,
        }
        if m.base is not None:
            seeds = cfg.aggregate_seeds()
            out[m.key]["aggregation"] = {
                "from": m.base,
                "rounds": cfg.rounds,
                "subtasks": [n for n in names if cfg.rounds_of(n)],
                "rollouts_per_round": cfg.round_episodes,
                "steps_per_round": cfg.round_steps_of(m),
                "seeds": f"{seeds.start}-{seeds.stop - 1}",
                "keep": cfg.round_keep,
                "kept_rounds": {n: kept_round(cfg, m, n) for n in names if cfg.rounds_of(n)},
            }
    return out


def kept_round(cfg: ExperimentConfig, method: Method, subtask: str) -> int | None:
    """The round whose skill ``robomatch aggregate`` made the result (None: not aggregated yet);
    a report from before ``--keep`` kept the last."""
    try:
        report = json.loads((aggregate_dir(cfg, method, subtask) / "aggregate.json").read_text())
    except (OSError, ValueError):
        return None
    if "final_copy" not in report:
        return None
    return int(report.get("kept_round", report.get("settings", {}).get("rounds", cfg.rounds)))


def wall_times(state: dict[str, Any], steps: list[Step]) -> dict[str, Any]:
    """Seconds spent per kind of step and per method, added up over every session."""
    recorded = state.get("steps", {})
    kinds = {"collect": 0.0, "train": 0.0, "aggregate": 0.0, "eval": 0.0}
    per_method: dict[str, dict[str, float]] = {
        s.method: {"train": 0.0, "aggregate": 0.0, "eval": 0.0} for s in steps if s.method
    }
    for s in steps:
        seconds = float(recorded.get(s.name, {}).get("seconds", 0.0))
        kind = "eval" if s.kind == "eval_skill" else s.kind
        kinds[kind] += seconds
        if s.method in per_method:
            per_method[s.method][kind] += seconds
    rounded = {k: round(v, 1) for k, v in kinds.items()}
    return {
        **rounded,
        "total": round(sum(kinds.values()), 1),
        "per_method": {k: {kk: round(vv, 1) for kk, vv in v.items()} for k, v in per_method.items()},
        "machine": "; ".join(sorted({m for r in recorded.values() for m in r.get("machines", [])})) or machine(),
    }


def _rollouts_recorded(work: Path, rounds: int) -> tuple[int, int, float]:
    """An aggregation's rollouts recorded so far in ``work``: how many, how many of them with
    their time, and that time in seconds."""
    per_round, final = rollout_records(work, rounds)
    timed = [(n, spent) for n, spent, _ in per_round if n and spent]
    return sum(n for n, _, _ in per_round) + final, sum(n for n, _ in timed), sum(s for _, s in timed)


def remaining(cfg: ExperimentConfig, steps: list[Step], state: dict[str, Any]) -> dict[str, Any]:
    """What is left of the plan: gradient steps of unfinished trainings and aggregation rounds,
    aggregation rollouts, evaluations still to run, and the hours they take at the pace this
    folder measured (seconds per step of its trainings, including data loading; per rollout of
    the same aggregation, else of any; per evaluation): None before a first training was measured.
    One process; two side by side roughly halve it."""
    from skills.library import trained_steps

    recorded = state.get("steps", {})
    measured_steps, measured_s, left, evals_left = 0, 0.0, 0, 0
    eval_s: list[float] = []
    rollouts: list[tuple[int, int, float]] = []  # (left, timed, seconds) per unfinished aggregation
    all_timed, all_seconds = 0, 0.0
    for s in steps:
        seconds = float(recorded.get(s.name, {}).get("seconds", 0.0))
        if s.kind == "train":
            reached = trained_steps(s.output)
            if reached and seconds:
                measured_steps, measured_s = measured_steps + reached, measured_s + seconds
            if s.status != "done":
                left += max(0, train_steps(cfg, cfg.method(str(s.method))) - reached)
        elif s.kind == "aggregate":
            work = aggregate_dir(cfg, cfg.method(str(s.method)), s.output.name)
            rounds, each = cfg.rounds_of(s.output.name), cfg.round_steps_of(cfg.method(str(s.method)))
            rolled, timed, spent = _rollouts_recorded(work, rounds)
            all_timed, all_seconds = all_timed + timed, all_seconds + spent
            if s.status != "done" and rounds:
                done = sum(min(trained_steps(work / f"round_{k}" / "skill"), each) for k in range(1, rounds + 1))
                left += rounds * each - done
                total = (rounds + (1 if cfg.round_keep == "best" else 0)) * cfg.round_episodes
                rollouts.append((max(0, total - rolled), timed, spent))
        elif s.kind in ("eval", "eval_skill"):
            if s.status == "done" and seconds:
                eval_s.append(seconds)
            elif s.status != "done":
                evals_left += 1
    per_step = measured_s / measured_steps if measured_steps else None
    per_eval = sum(eval_s) / len(eval_s) if eval_s else None
    per_rollout = all_seconds / all_timed if all_timed else None
    rollout_s = sum(n * (spent / timed if timed else (per_rollout or 0.0)) for n, timed, spent in rollouts)
    hours = None
    if per_step is not None:
        hours = (left * per_step + rollout_s + evals_left * (per_eval or 0.0)) / 3600
    return {
        "training_steps": left,
        "rollouts": sum(n for n, _, _ in rollouts),
        "evaluations": evals_left,
        "seconds_per_step": per_step,
        "seconds_per_rollout": per_rollout,
        "seconds_per_evaluation": per_eval,
        "hours_one_process": hours,
    }


def machine() -> str:
    """The CPU this ran on, as people name it (``AMD EPYC, x86_64, 2 cores, Linux``)."""
    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip() + ", "
                break
    except OSError:
        pass
    return f"{model}{platform.machine()}, {os.cpu_count()} cores, {platform.system()}"


def code_version() -> str:
    """The code this process runs: the repository's short commit (``+edits`` when tracked files
    differ from it), else the package version (an installed copy)."""
    import subprocess

    from robomatch_bt._version import __version__

    root = Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=10
        )
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return __version__
    if head.returncode != 0:
        return __version__
    return head.stdout.strip() + ("+edits" if dirty.stdout.strip() else "")


def _row(cfg: ExperimentConfig, method: Method, times: dict[str, Any]) -> dict[str, Any]:
    path = eval_report(cfg, method)
    try:
        r = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ExperimentError(
            f"{method.key}: no readable evaluation report {path} ({exc}); rerun the experiment"
        ) from exc
    key = method.base or method.key  # the paper's figure of the architecture (it aggregated nothing)
    if cfg.table == "table5":
        theirs: Any = paper.TABLE5[cfg.task].get(key)
    else:
        theirs = paper.TABLE3[cfg.task].get(key)
    alone = [_alone(cfg, method, name) for name in subtasks(cfg.task)] if evaluates_skills_alone(cfg, method) else []
    return {
        "method": method.key,
        "label": method.label,
        "base": method.base,
        "policy": method.policy,
        "train_flags": list(method.flags),
        "recipe_flags": list(recipe_flags(cfg.task, method.policy)),
        "skill_flags": {
            d.name: list(recipe_flags(cfg.task, method.policy, None if method.whole_task else d.name))
            for d in skill_dirs(cfg, method)
        },
        "whole_task_policy": method.whole_task,
        "skills": str(skills_dir(cfg, method)),
        "successes": r["successes"],
        "n": r["n"],
        "rate": r["success_rate"],
        "ci95": r["success_ci95"],
        "stages": [{k: s[k] for k in ("stage", "subtask", "successes", "n", "rate", "ci95")} for s in r["stages"]],
        "ran": r.get("ran", []),
        "alone": [a for a in alone if a is not None],
        "paper": theirs,
        "seconds": times["per_method"].get(method.key, {}),
        "report": str(path),
    }


def _alone(cfg: ExperimentConfig, method: Method, subtask: str) -> dict[str, Any] | None:
    """One skill alone from the expert's prefix (``robomatch eval --skill``), or None before it ran."""
    path = skill_eval_report(cfg, method, subtask)
    try:
        r = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return {
        "subtask": subtask,
        "successes": r["successes"],
        "n": r["evaluated"],
        "rate": r["success_rate"],
        "ci95": r["success_ci95"],
        "prefix_failures": len(r.get("prefix_failures", [])),
        "report": str(path),
    }


def build(cfg: ExperimentConfig, state: dict[str, Any], partial: bool = False) -> dict[str, Any]:
    """The table as one JSON-ready dict (what ``write`` puts on disk): the methods of
    ``plan.reported``, each from its evaluation report. ``partial``: while the run goes on, only
    the rows evaluated so far, the others named as ``pending``."""
    methods = reported(cfg)
    pending = [m for m in methods if eval_step(cfg, m).status != "done"] if partial else []
    methods = tuple(m for m in methods if m not in pending)
    steps = plan(cfg, methods)
    times = wall_times(state, steps)
    subs = subtasks(cfg.task)
    notes = [
        (
            f"Unseen seeds only: demonstrations come from seeds {cfg.seed} on, evaluation from "
            f"{min(cfg.seeds)}; every method is trained on the same episodes."
        ),
        (
            "Subtasks are ended by the simulator's ground-truth predicates (no learned checkers), so the "
            "table measures the policies; an end-to-end policy is ended by the task's final success. The whole "
            "task counts when the task's success holds the instant the tree ends (ACT's simulated convention)."
        ),
        (
            f"Policies are the '{cfg.preset}' preset on {', '.join(cfg.cameras)} from {cfg.image_size[0]}x"
            f"{cfg.image_size[1]} frames, not the paper's 3 cameras at 480x640 on a GPU."
        ),
    ]
    if cfg.rounds:
        seeds = cfg.aggregate_seeds()
        notes.append(
            f"Rows '+ {cfg.rounds} agg. rounds': the behaviour-cloned skills"
            + (f" of {', '.join(cfg.round_subtasks)} (the others as BC left them)" if cfg.round_subtasks else "")
            + f" after {cfg.rounds} rounds of data "
            f"aggregation (robomatch aggregate): {cfg.round_episodes} rollouts a round on seeds {seeds.start}-"
            f"{seeds.stop - 1} (the same for every method"
            + (
                "; a later subtask's rollouts start where the row's tree of its earlier aggregated skills hands over"
                if cfg.round_prefix == "tree"
                else "; a later subtask's rollouts start from the scripted expert's prefix"
            )
            + "), the scripted expert finishing each failed rollout "
            f"from a random step of it, then {cfg.round_steps} fine-tuning steps on demonstrations + corrections"
            + (
                " (an end-to-end policy: rollouts of the whole task, the expert finishing every stage it had not "
                "reached, and that many steps per aggregated subtask). "
                if cfg.table == "table3"
                else ". "
            )
            + (
                f"The skill kept is the round's whose rollouts succeeded most (the last round's skill rolled out "
                f"{cfg.round_episodes} more times for it): a later round can undo what an earlier learned. "
                if cfg.round_keep == "best"
                else "The skill kept is the last round's. "
            )
            + "Each method learns from its own corrections, so their data differ; the paper aggregated nothing "
            "(its column repeats the behaviour-cloned figure)."
        )
    if cfg.table == "table5":
        notes.append(
            "Whole-task success through the task's tree of per-subtask skills "
            f"({', '.join(subs)}); the paper does not say its short tasks were split into subtasks."
        )
    else:
        notes.append(
            f"Same total training budget: the tree's {len(subs)} skills get {cfg.steps} steps each, every "
            f"end-to-end policy {cfg.steps * len(subs)} steps on the whole episodes. The paper's demonstrations "
            "were real teleoperation; ours are the scripted expert's."
        )
    return {
        "format_version": REPORT_VERSION,
        "table": cfg.table,
        "task": cfg.task,
        "title": f"{TITLES[cfg.table]} ({cfg.task})",
        "paper_source": paper.SOURCE[cfg.table],
        "budget": {
            "demos": cfg.demos,
            "paper_demos": paper.DEMOS[cfg.task],
            "steps_per_skill": cfg.steps,
            "preset": cfg.preset,
            "cameras": list(cfg.cameras),
            "image_size": list(cfg.image_size),
            "eval_seeds": seed_spec(cfg.seeds),
            "n_seeds": len(cfg.seeds),
            "paper_trials": paper.TRIALS,
            "eval_seconds": cfg.eval_seconds,
            "aggregation_rounds": cfg.rounds,
        },
        "training": training_budget(cfg, methods),
        "wall_time_s": times,
        "rows": [_row(cfg, m, times) for m in methods],
        "notes": notes,
        "pending": [m.key for m in pending],
        "commands": [s.command for s in steps],
        "work_folder": str(cfg.out),
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "version": __version__,
    }


def _pct(rate: float) -> str:
    return "n/a" if rate != rate else f"{100 * rate:.0f}%"


def _ci(ci: list[float]) -> str:
    lo, hi = ci
    return "n/a" if lo != lo else f"{100 * lo:.0f}-{100 * hi:.0f}%"


def _hms(seconds: float) -> str:
    m, s = divmod(int(round(seconds)), 60)
    h, m = divmod(m, 60)
    return f"{h}h{m:02d}m" if h else f"{m}m{s:02d}s"


def markdown(summary: dict[str, Any]) -> str:
    """The table in Markdown: ours with intervals, the paper's beside; then budget, time, notes."""
    rows = summary["rows"]
    stages = [s["stage"] for s in rows[0]["stages"]] if rows else []
    lines = [f"## {summary['title']}", ""]
    if summary.get("pending"):
        lines += [f"*Partial: the run goes on; not evaluated yet: {', '.join(summary['pending'])}.*", ""]
    if summary["table"] == "table5":
        lines += [
            "| method | whole task | rate | 95% CI | paper | " + " | ".join(stages) + " |",
            "| --- | --- | --- | --- | --- |" + " --- |" * len(stages),
        ]
        for r in rows:
            cells = [f"{s['successes']}/{s['n']}" for s in r["stages"]]
            paper_cell = "" if r["paper"] is None else f"{r['paper']:g}%"
            lines.append(
                f"| {r['label']} | {r['successes']}/{r['n']} | {_pct(r['rate'])} | {_ci(r['ci95'])} | {paper_cell} | "
                + " | ".join(cells)
                + " |"
            )
        lines += ["", "Stage columns: seeds that reached the stage (in order). Paper: whole-task success."]
        subs = [a["subtask"] for r in rows for a in r.get("alone", [])]
        names = list(dict.fromkeys(subs))
        if names:
            lines += [
                "",
                (
                    "Each skill alone, started from the scripted expert's prefix, ended by the simulator's "
                    "predicate held 0.2 s in a row while the policy acts on, a stricter rule than the whole "
                    "task's instant (Wilson 95%):"
                ),
                "",
                "| method | " + " | ".join(names) + " |",
                "| --- |" + " --- |" * len(names),
            ]
            for r in rows:
                by = {a["subtask"]: a for a in r.get("alone", [])}
                cells = [
                    f"{by[n]['successes']}/{by[n]['n']} = {_pct(by[n]['rate'])} ({_ci(by[n]['ci95'])})"
                    if n in by
                    else "not run"
                    for n in names
                ]
                lines.append(f"| {r['label']} | " + " | ".join(cells) + " |")
    else:
        lines += [
            "| method | " + " | ".join(stages) + " | whole task |",
            "| --- |" + " --- |" * (len(stages) + 1),
        ]
        for r in rows:
            theirs = r["paper"] or [None] * len(stages)
            cells = [
                f"{_pct(s['rate'])} ({_ci(s['ci95'])})" + ("" if p is None else f" · paper {p:g}%")
                for s, p in zip(r["stages"], theirs, strict=False)
            ]
            lines.append(
                f"| {r['label']} | " + " | ".join(cells) + f" | {r['successes']}/{r['n']} = {_pct(r['rate'])} |"
            )
        lines += ["", "Each cell: success after the stage, ours (Wilson 95%) · the paper's."]
    b, t = summary["budget"], summary["wall_time_s"]
    lines += [
        "",
        (
            f"Budget: {b['demos']} demonstrations (paper: {b['paper_demos']}), {b['steps_per_skill']} training "
            f"steps per per-subtask skill, preset `{b['preset']}` ({', '.join(b['cameras'])}, "
            f"{b['image_size'][0]}x{b['image_size'][1]} frames), {b['n_seeds']} unseen seeds {b['eval_seeds']} "
            f"(paper: {b['paper_trials']})."
        ),
        "",
        "| method | skills | steps each | total steps | batch |",
        "| --- | --- | --- | --- | --- |",
    ]
    for key, tb in summary["training"].items():
        lines.append(f"| {key} | {len(tb['skills'])} | {tb['steps_each']} | {tb['total_steps']} | {tb['batch_size']} |")
    kept = [
        f"{key} " + ", ".join(f"{n} {'?' if r is None else r}" for n, r in tb["aggregation"]["kept_rounds"].items())
        for key, tb in summary["training"].items()
        if tb.get("aggregation", {}).get("kept_rounds")
    ]
    if kept:
        lines += [
            "",
            f"Aggregation round kept per skill (0: behaviour cloning; ?: not aggregated yet): {'; '.join(kept)}.",
        ]
    lines += [
        "",
        (
            f"Wall time ({t['machine']}): collect {_hms(t['collect'])}, train {_hms(t['train'])}, "
            + (f"aggregate {_hms(t['aggregate'])}, " if t.get("aggregate") else "")
            + f"evaluate {_hms(t['eval'])}, total {_hms(t['total'])}."
        ),
        "",
        f"Paper: {summary['paper_source']}.",
        "",
    ]
    lines += [f"- {n}" for n in summary["notes"]]
    return "\n".join(lines) + "\n"


def plot(summary: dict[str, Any], path: str | Path) -> Path:
    """Table V: bars per method, ours (Wilson 95%) beside the paper's. Table III: success after
    each stage per method, ours solid, the paper's dashed (matplotlib, Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = summary["rows"]
    fig, ax = plt.subplots(figsize=(max(5.0, 1.3 * len(rows) + 2.5), 3.6))
    if summary["table"] == "table5":
        xs = range(len(rows))
        rates = [r["rate"] for r in rows]
        err = [[r["rate"] - r["ci95"][0] for r in rows], [r["ci95"][1] - r["rate"] for r in rows]]
        ax.bar([x - 0.2 for x in xs], rates, 0.4, yerr=err, capsize=4, color="#4c72b0", label="ours (Wilson 95%)")
        theirs = [(r["paper"] or 0) / 100 for r in rows]
        ax.bar([x + 0.2 for x in xs], theirs, 0.4, color="#bbbbbb", hatch="//", label="paper")
        ax.set_xticks(list(xs), [r["label"] for r in rows], rotation=15, ha="right")
        ax.set_ylabel("whole-task success")
    else:
        stages = [s["stage"] for s in rows[0]["stages"]] if rows else []
        for i, r in enumerate(rows):
            color = f"C{i}"
            ax.plot(range(len(stages)), [s["rate"] for s in r["stages"]], "o-", color=color, label=f"{r['label']}")
            if r["paper"]:
                ax.plot(range(len(stages)), [p / 100 for p in r["paper"]], "s--", color=color, alpha=0.6)
        ax.set_xticks(range(len(stages)), stages)
        ax.set_ylabel("success after stage")
        ax.plot([], [], "k--", alpha=0.6, label="paper (dashed)")
    ax.set_ylim(-0.03, 1.05)
    ax.set_title(f"{summary['title']}, N={rows[0]['n'] if rows else 0}", fontsize=9)
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, dpi=100)
    plt.close(fig)
    return p


def write(cfg: ExperimentConfig, summary: dict[str, Any]) -> Path:
    """``<results>/<table>_<task>.json`` with ``.md`` and ``.png`` beside it; returns the JSON's path."""
    path = write_json_atomic(result_path(cfg), summary)
    path.with_suffix(".md").write_text(markdown(summary))
    plot(summary, path.with_suffix(".png"))
    return path
