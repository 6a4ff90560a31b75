"""``robomatch aggregate``: improve a trained skill by data aggregation with the expert in the loop.

Each round rolls the current policy out on fresh seeds (from the expert's prefix, or with
``--prefix-skills`` from where a tree of the earlier subtasks' trained skills hands over); where it
fails, the scripted expert takes over from a step of the failed rollout and finishes the
subtask. An end-to-end skill (trained with ``train --whole-task``) runs the whole task from the
reset, and the expert finishes every stage it had not reached. Those corrected rollouts (steps
marked policy / correction) join the demonstrations and the policy is fine-tuned from its current
weights on all of it. After the last round the
final policy is rolled out once more, so every round's policy has a success rate, each on its own
fresh seeds. ``--keep best`` keeps the round whose policy did best there (a later round can be
worse: fine-tuning on its corrections may undo what the round before learned); the default keeps
the last. Writes ``OUT/round_K/{episodes,skill}``, ``OUT/aggregate.json`` and the plot
``OUT/aggregate.png``.

``--resume`` goes on where an interrupted run stopped: a round whose rollouts finished
(``OUT/round_K/rollouts.json``) is not rolled out again, one stopped part way goes on after the
last rollout it recorded (``OUT/round_K/rollouts.partial.json``, rewritten after every rollout), a
fine-tuning that reached its steps is kept and one that did not resumes exactly (``train
--resume``).
"""

from __future__ import annotations

import argparse
import filecmp
import json
import shutil
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

from robomatch_bt.cli._skill_flags import add_prefix_argument, prefix_loaders

EPILOG = """examples:
  robomatch aggregate --skill trained/grasp_cube --data data/cube --task transfer_cube --rounds 3 --episodes 30 \\
      --steps 1500 --out runs/grasp_agg
  robomatch aggregate --skill runs/grasp_agg/round_3/skill --data data/cube --data runs/grasp_agg/round_1/episodes \\
      --task transfer_cube --rounds 1 --episodes 30 --seeds-from 6000 --out runs/grasp_agg2
  robomatch aggregate --skill trained/handover_cube --data data/cube --task transfer_cube --prefix-skills trained \
      --rounds 1 --episodes 30 --out runs/handover_agg
  robomatch aggregate --skill runs/dp/grasp_cube --data data/cube --task transfer_cube --rounds 2 --out runs/agg \
      --final runs/dp_agg/grasp_cube --no-final-eval --resume
"""


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "aggregate",
        help="improve a skill by rounds of expert corrections (DAgger-style)",
        description=__doc__,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--skill", required=True, help="the trained skill to start from (a directory with skill.json)")
    p.add_argument("--data", required=True, action="append", help="its demonstrations (repeat for several dirs)")
    p.add_argument("--task", required=True, help="simulated task the skill belongs to")
    p.add_argument("--out", required=True, help="directory for the rounds' episodes, skills and the report")
    p.add_argument(
        "--rounds",
        type=int,
        default=2,
        help="aggregation rounds (default 2; 0: none, the skill as it is goes to --final and the final evaluation)",
    )
    p.add_argument("--episodes", type=int, default=30, help="policy rollouts per round (default 30)")
    p.add_argument("--seeds-from", type=int, default=5000, help="first rollout seed (default 5000; keep clear of eval)")
    p.add_argument("--steps", type=int, default=1500, help="fine-tuning steps per round (default 1500)")
    p.add_argument("--timeout", type=float, default=None, help="seconds per policy attempt (default: the subtask's)")
    add_prefix_argument(p)
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--no-final-eval", action="store_true", help="skip rolling out the last round's policy")
    p.add_argument(
        "--keep",
        choices=("last", "best"),
        default="last",
        help="which round's skill is the result (--final, final_skill): the last (default) or the one whose "
        "rollouts succeeded most (ties: the later; needs the final rollouts)",
    )
    p.add_argument(
        "--final",
        default=None,
        metavar="DIR",
        help="also copy the resulting skill (see --keep) to DIR (e.g. a library folder's <subtask>), once every round is done",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="go on from an interrupted run in --out: finished rollouts and trainings are kept, a training resumes",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=run)


def _row(round_: int, skill: Path, seeds: list[int], successes: int, n: int) -> dict[str, Any]:
    """One round's policy success on its rollout seeds, with its Wilson 95% interval."""
    from skills.evaluate import wilson_interval

    return {
        "round": round_,
        "skill": str(skill),
        "seeds": [seeds[0], seeds[-1]],
        "rollouts": n,
        "successes": successes,
        "success_rate": successes / n if n else float("nan"),
        "ci95": list(wilson_interval(successes, n)),
    }


def _plot(out: Path, rows: list[dict[str, Any]], kept: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    xs = [r["round"] for r in rows]
    ps = [r["success_rate"] for r in rows]
    lo = [r["success_rate"] - r["ci95"][0] for r in rows]
    hi = [r["ci95"][1] - r["success_rate"] for r in rows]
    fig, ax = plt.subplots(figsize=(5, 3.2))
    ax.errorbar(xs, ps, yerr=[lo, hi], marker="o", capsize=4)
    if kept in xs:  # without the final rollouts the last round has no point
        ax.plot([kept], [ps[xs.index(kept)]], marker="*", markersize=14, color="tab:orange", label="kept")
        ax.legend(loc="lower right")
    ax.set_xlabel("aggregation round (0 = the starting policy)")
    ax.set_ylabel("policy success (Wilson 95%)")
    ax.set_ylim(0, 1.05)
    ax.set_xticks(xs)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "aggregate.png", dpi=100)
    plt.close(fig)


def _carried_settings(cfg: Any) -> list[str]:
    """The ``robomatch train`` flags that rebuild the skill's own settings beyond its preset
    (FE-EMA and quaternions off, as the DP variants of Table V train; hidden state, auxiliary
    objects, image shift), so a round fine-tunes the same model."""
    flags: list[str] = []
    if getattr(cfg, "fe_ema", None) is False:
        flags.append("--no-fe-ema")
    if getattr(cfg, "quat", None) is False:
        flags.append("--no-quat")
    if getattr(cfg, "hidden_state", ()):
        flags += ["--hide-state", ",".join(str(i) for i in cfg.hidden_state)]
    if getattr(cfg, "aux_objects", ()):
        flags += ["--aux-objects", ",".join(cfg.aux_objects), "--aux-weight", str(cfg.train.aux_weight)]
    if getattr(getattr(cfg, "train", None), "shift_px", 0):
        flags += ["--shift", str(cfg.train.shift_px)]
    return flags


def _fine_tune_argv(args: argparse.Namespace, skill: Any, current: Path, out: Path, data: list[str]) -> list[str]:
    """The ``robomatch train`` command of a round: ``skill`` (loaded from ``current``) fine-tuned
    into ``out`` on ``data``, with its family, preset, cameras and own settings."""
    cfg: Any = skill.policy.cfg
    which = ["--subtask", str(skill.spec.subtask)] if skill.spec.subtask is not None else ["--whole-task"]
    argv = ["train", "--policy", str(skill.meta.get("kind", "pvedp")), *which]
    argv += ["--out", str(out), "--init", str(current), "--steps", str(args.steps), "--name", skill.name]
    argv += ["--config", str(cfg.name), "--cameras", ",".join(cfg.cameras), *_carried_settings(cfg)]
    if skill.meta.get("noise_scale") is not None:  # the round's skill runs as this one did
        argv += ["--noise-scale", str(skill.meta["noise_scale"])]
    for d in data:
        argv += ["--data", d]
    if args.no_progress:
        argv.append("--no-progress")
    if args.threads:
        argv += ["--threads", str(args.threads)]
    return argv


def _finished_rollouts(record: Path, seeds: list[int]) -> dict[str, Any] | None:
    """The round's rollout row from an earlier run, if that run finished the same seeds' rollouts."""
    try:
        row: dict[str, Any] = json.loads(record.read_text())
    except (OSError, ValueError):
        return None
    return row if row.get("seeds") == [seeds[0], seeds[-1]] else None


PARTIAL_RECORD = "rollouts.partial.json"
"""A round's rollouts so far (rewritten after each), until the round's ``rollouts.json`` is written."""


def _earlier_rollouts(round_dir: Path, seeds: list[int]) -> tuple[list[Any], float]:
    """The rollouts an interrupted run of this round recorded, and the seconds they took; every
    other file in the round's episodes (the one being written when it stopped) is deleted, so the
    round goes on from a clean folder. ([], 0.0) and an empty folder if it recorded none."""
    from skills.aggregate import CorrectedRollout

    episodes = round_dir / "episodes"
    try:
        partial = json.loads((round_dir / PARTIAL_RECORD).read_text())
        done = [CorrectedRollout(**d) for d in partial["outcomes"]] if partial["seeds"] == [seeds[0], seeds[-1]] else []
        seconds = float(partial.get("seconds", 0.0))
    except (OSError, ValueError, KeyError, TypeError):
        done, seconds = [], 0.0
    done = [r for r in done if r.seed in seeds and (r.episode is None or Path(r.episode).is_file())]
    keep = {Path(r.episode).name for r in done if r.episode}
    if episodes.is_dir():
        for f in episodes.iterdir():
            if f.name in keep:
                continue
            if f.is_dir():
                shutil.rmtree(f)
            else:
                f.unlink()
    return done, (seconds if done else 0.0)


FINAL_PARTIAL_RECORD = "final_rollouts.partial.json"
"""The final rollouts so far (rewritten after each), until ``aggregate.json`` holds their row."""


def _earlier_final_outcomes(journal: Path, skill: Path, seeds: list[int]) -> list[Any]:
    """The final rollouts of ``skill`` an interrupted run recorded ([] if none, or of another skill
    or written before the skill was)."""
    from skills.evaluate import EpisodeOutcome

    try:
        if journal.stat().st_mtime < (skill / "skill.json").stat().st_mtime:
            return []
        partial = json.loads(journal.read_text())
        if partial.get("skill") != str(skill):
            return []
        return [o for o in (EpisodeOutcome(**d) for d in partial["outcomes"]) if o.seed in seeds]
    except (OSError, ValueError, KeyError, TypeError):
        return []


def _copy_skill(src: Path, dst: Path) -> None:
    """``src``'s loadable files (no resumable training state) into ``dst``, replacing it whole;
    nothing if ``dst`` holds them already. A new copy's ``skill.json`` gets the time of the copy,
    so an evaluation of an earlier copy reads as older."""
    files = sorted(f.name for f in src.iterdir() if f.is_file() and not f.name.startswith("train_state."))
    same = dst.is_dir() and sorted(f.name for f in dst.iterdir()) == files
    if same and all(filecmp.cmp(src / f, dst / f, shallow=False) for f in files):
        return
    tmp = dst.with_name(f".{dst.name}.tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    shutil.copytree(src, tmp, ignore=shutil.ignore_patterns("train_state.*"))
    (tmp / "skill.json").touch()
    if dst.exists():
        shutil.rmtree(dst)
    tmp.rename(dst)


def best_row(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The row of the round whose policy succeeded most often on its rollouts (ties: the later)."""
    return max(reversed(rows), key=lambda r: r["success_rate"] if r["rollouts"] else -1.0)


def _earlier_final_row(out: Path, rounds: int, skill: Path, seeds: list[int]) -> dict[str, Any] | None:
    """The final rollouts' row of an earlier run of the same rounds (same skill, same seeds, the
    skill not written since), if any."""
    report = out / "aggregate.json"
    try:
        if report.stat().st_mtime < (skill / "skill.json").stat().st_mtime:
            return None
        rows = json.loads(report.read_text()).get("rounds", [])
    except (OSError, ValueError, AttributeError):
        return None
    for row in rows:
        if row.get("round") == rounds and row.get("skill") == str(skill) and row.get("seeds") == [seeds[0], seeds[-1]]:
            return dict(row)
    return None


def _rollouts(
    args: argparse.Namespace,
    k: int,
    skill: Any,
    prefix: list[Any],
    current: Path,
    seeds: list[int],
    episodes: Path,
) -> dict[str, Any] | None:
    """Round ``k``'s rollouts of ``skill`` (after ``prefix``), corrected by the expert where they
    fail, into ``episodes``; its row of the report (None: they could not run, the error printed).
    The skills' policies are closed afterwards."""
    from tqdm import tqdm

    from hardware.atomic_file import write_json_atomic
    from skills.aggregate import collect_corrections

    size = tuple(skill.meta.get("source_image_size") or (240, 320))
    round_dir = episodes.parent
    done, seconds = _earlier_rollouts(round_dir, seeds) if args.resume else ([], 0.0)
    if not args.resume:
        (round_dir / PARTIAL_RECORD).unlink(missing_ok=True)
        if episodes.exists():
            shutil.rmtree(episodes)
    if done:
        print(f"round {k}: {len(done)} of {len(seeds)} rollouts already done; going on", file=sys.stderr)
    bar = tqdm(
        total=len(seeds),
        initial=len(done),
        desc=f"round {k} rollouts",
        unit="ep",
        disable=args.no_progress,
        file=sys.stderr,
    )
    t0 = time.perf_counter() - seconds
    recorded = list(done)

    def tick(r: Any) -> None:
        recorded.append(r)
        partial = {"seeds": [seeds[0], seeds[-1]], "seconds": round(time.perf_counter() - t0, 1)}
        write_json_atomic(round_dir / PARTIAL_RECORD, partial | {"outcomes": [asdict(x) for x in recorded]})
        bar.update(1)
        bar.set_postfix(policy_ok=r.policy_success, corrected=r.corrected)
        if args.no_progress:  # a log still says how far the round is
            print(f"round {k} rollout {len(recorded)}/{len(seeds)}: {_outcome_line(r)}", file=sys.stderr)

    try:
        res = collect_corrections(
            skill,
            args.task,
            seeds,
            episodes,
            cameras=list(skill.policy.cfg.cameras),
            image_size=(int(size[0]), int(size[1])),
            rng_seed=k,
            timeout_s=args.timeout,
            on_rollout=tick,
            prefix=prefix,
            done=done,
        )
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return None
    finally:
        bar.close()
    n = len(res.counted)
    row = _row(k - 1, current, seeds, res.successes, n)
    row["corrections_kept"] = len(res.episodes)
    row["rollout_seconds"] = round(time.perf_counter() - t0, 1)
    print(
        f"round {k}: policy {res.successes}/{n} on seeds {seeds[0]}-{seeds[-1]}; {len(res.episodes)} corrected rollouts kept",
        file=sys.stderr,
    )
    return row


def _outcome_line(r: Any) -> str:
    """One aggregation rollout in words, for a log."""
    if not r.prefix_ok:
        return f"seed {r.seed}: the prefix did not hand over (not counted)"
    if r.policy_success:
        return f"seed {r.seed}: policy succeeded after {r.policy_steps} steps"
    kept = "correction kept" if r.corrected else "the expert could not finish"
    return (
        f"seed {r.seed}: policy failed after {r.policy_steps} steps; expert took over at step {r.takeover_step}, {kept}"
    )


def run(args: argparse.Namespace) -> int:
    import torch
    from tqdm import tqdm

    from hardware.atomic_file import write_json_atomic
    from robomatch_bt.cli import main as cli_main
    from skills.evaluate import evaluate_skill
    from skills.library import load_skill_dir, trained_steps

    if args.rounds < 0 or args.episodes < 1:
        print("error: --rounds must be 0 or more and --episodes at least 1", file=sys.stderr)
        return 2
    if args.keep == "best" and args.no_final_eval:
        print(
            "error: --keep best compares every round's policy, the last one's too: drop --no-final-eval",
            file=sys.stderr,
        )
        return 2
    if args.threads:
        torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    current = Path(args.skill)
    data = list(args.data)
    rows: list[dict[str, Any]] = []
    seed = args.seeds_from
    settings = {"rounds": args.rounds, "episodes": args.episodes, "steps": args.steps, "seeds_from": args.seeds_from}
    settings |= {"keep": args.keep, "prefix_skills": args.prefix_skills}
    final_seeds = list(range(seed + args.rounds * args.episodes, seed + (args.rounds + 1) * args.episodes))
    last = out / f"round_{args.rounds}" / "skill" if args.rounds else current
    earlier = _earlier_final_row(out, args.rounds, last, final_seeds) if args.resume else None  # before the rounds
    for k in range(1, args.rounds + 1):
        seeds = list(range(seed, seed + args.episodes))
        seed += args.episodes
        round_dir = out / f"round_{k}"
        episodes = round_dir / "episodes"
        record = round_dir / "rollouts.json"
        row = _finished_rollouts(record, seeds) if args.resume else None
        try:
            skill = load_skill_dir(current)
            prefix = [] if row else [load() for load in prefix_loaders(args, args.task, skill.spec.subtask)]
        except (ValueError, FileNotFoundError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        if row is None:
            row = _rollouts(args, k, skill, prefix, current, seeds, episodes)
            if row is None:
                return 2
            write_json_atomic(record, row)
            (round_dir / PARTIAL_RECORD).unlink(missing_ok=True)
        else:
            skill.policy.close()
            print(f"round {k}: rollouts already done ({record})", file=sys.stderr)
        if row["corrections_kept"]:
            data.append(str(episodes))
        next_skill = round_dir / "skill"
        train_args = _fine_tune_argv(args, skill, current, next_skill, data)
        reached = trained_steps(next_skill)
        t1 = time.perf_counter()
        if args.resume and (next_skill / "skill.json").is_file() and reached >= args.steps:
            code = 0
            print(f"round {k}: fine-tuning already done ({next_skill})", file=sys.stderr)
        else:
            if args.resume and reached:
                train_args.append("--resume")
            code = cli_main(train_args)
            row["train_seconds"] = round(float(row.get("train_seconds", 0.0)) + time.perf_counter() - t1, 1)
            write_json_atomic(record, row)
        row["train_steps"] = args.steps
        rows.append(row)
        if code != 0:
            print(f"error: fine-tuning in round {k} failed (exit {code})", file=sys.stderr)
            return code
        current = next_skill
        write_json_atomic(out / "aggregate.json", {"task": args.task, "settings": settings, "rounds": rows})
    if earlier is not None and not args.no_final_eval:
        print(f"final rollouts already done ({out / 'aggregate.json'})", file=sys.stderr)
        rows.append(earlier)
    elif not args.no_final_eval:
        from skills.evaluate import EpisodeOutcome

        skill = load_skill_dir(current)
        policy_cfg = skill.policy.cfg  # type: ignore[attr-defined]
        size = tuple(skill.meta.get("source_image_size") or (240, 320))
        seeds = final_seeds
        journal = out / FINAL_PARTIAL_RECORD
        finals = _earlier_final_outcomes(journal, current, seeds) if args.resume else []
        bar = tqdm(
            total=len(seeds),
            initial=len(finals),
            desc="final rollouts",
            unit="ep",
            disable=args.no_progress,
            file=sys.stderr,
        )

        def advance(o: EpisodeOutcome, bar: Any = bar) -> None:
            finals.append(o)
            write_json_atomic(journal, {"skill": str(current), "outcomes": [asdict(x) for x in finals]})
            bar.update(1)
            if args.no_progress:
                word = "succeeded" if o.success else "failed"
                print(f"final rollout {len(finals)}/{len(seeds)}: seed {o.seed} {word}", file=sys.stderr)

        done_seeds = {o.seed for o in finals}
        pending = [s for s in seeds if s not in done_seeds]
        if not pending:  # an earlier run rolled every seed out
            skill.policy.close()
        else:
            evaluate_skill(
                skill,
                args.task,
                pending,
                cameras=list(policy_cfg.cameras),
                image_size=(int(size[0]), int(size[1])),
                timeout_s=args.timeout,
                stop_on="truth",
                confirm_steps=0,
                on_episode=advance,
                prefix=prefix_loaders(args, args.task, skill.spec.subtask),
            )
        bar.close()
        counted = [o for o in finals if o.prefix_ok]
        rows.append(_row(args.rounds, current, seeds, sum(o.success for o in counted), len(counted)))
    kept = best_row(rows) if args.keep == "best" else {"round": args.rounds, "skill": str(current)}
    current = Path(kept["skill"])
    report = {
        "task": args.task,
        "final_skill": str(current),
        "kept_round": kept["round"],
        "data": data,
        "settings": settings,
        "rounds": rows,
    }
    if args.final:
        _copy_skill(current, Path(args.final))
        report["final_copy"] = str(args.final)
    write_json_atomic(out / "aggregate.json", report)
    (out / FINAL_PARTIAL_RECORD).unlink(missing_ok=True)  # aggregate.json holds the final rollouts' row now
    if rows:
        _plot(out, rows, kept["round"])
    if args.json:
        print(json.dumps(report))
    else:
        for r in rows:
            print(
                f"round {r['round']}: {r['successes']}/{r['rollouts']} = {100 * r['success_rate']:.0f}% "
                f"(95% CI {100 * r['ci95'][0]:.0f}-{100 * r['ci95'][1]:.0f}%)"
            )
        print(f"kept round {kept['round']} ({args.keep}); final skill: {current}")
        print(f"report {out / 'aggregate.json'}, plot {out / 'aggregate.png'}")
    return 0
