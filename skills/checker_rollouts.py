"""Learned checkers from rollouts: record labelled frames where a skill (and the expert) actually
goes, train the checker on them and calibrate it on held-out rollouts.

A checker trained only on demonstrations never sees what a failing policy sees (a gripper
closed on air, a cube pushed aside); here every frame of a policy rollout is labelled with the
simulator's predicate, so the failures are the negatives. After the goal first holds, each
attempt runs ``confirm_steps`` more steps so that the positives include the moments the
executive would ask about.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from hardware.atomic_file import write_json_atomic
from skills.base import Skill
from skills.evaluate import EpisodeOutcome, SkillSource, evaluate_skill
from skills.learned_checker import (
    CheckerConfig,
    CheckerReport,
    FrameRecorder,
    LabelledFrames,
    LearnedChecker,
    held_labels,
    split_groups,
    train_checker,
)

log = logging.getLogger(__name__)

EXPERT_GROUP_OFFSET = 1_000_000
"""Expert rollouts' group ids start here, so they never share a group with a policy rollout."""


def record_frames(
    skill: Skill,
    task: str,
    seeds: Sequence[int],
    cfg: CheckerConfig,
    *,
    cameras: Sequence[str],
    image_size: tuple[int, int],
    group_offset: int = 0,
    confirm_steps: int = 25,
    timeout_s: float | None = None,
    on_episode: Callable[[EpisodeOutcome], None] | None = None,
    prefix: Sequence[SkillSource] = (),
) -> tuple[LabelledFrames, list[EpisodeOutcome]]:
    """Roll ``skill`` out on ``seeds`` (from the expert's prefix, or from where the ``prefix``
    skills hand over) and record every frame the checker would see, labelled by the subtask's
    ground truth; one group per seed."""
    rec = FrameRecorder(cfg)
    cams = list(dict.fromkeys([*cameras, cfg.camera, *cfg.other_cameras]))
    confirm_steps += cfg.hold_frames  # positives past the hold too
    result = evaluate_skill(
        skill,
        task,
        seeds,
        cameras=cams,
        image_size=image_size,
        timeout_s=timeout_s,
        stop_on="truth",
        confirm_steps=confirm_steps,
        on_episode=on_episode,
        on_step=lambda seed, obs, done: rec.add(group_offset + seed, obs, done),
        prefix=prefix,
    )
    return rec.frames(), result.outcomes


def fit_checker(
    policy_skill: Skill,
    expert_skill: Skill | None,
    task: str,
    seeds: Sequence[int],
    expert_seeds: Sequence[int],
    cfg: CheckerConfig,
    *,
    cameras: Sequence[str],
    image_size: tuple[int, int],
    seed: int = 0,
    timeout_s: float | None = None,
    on_episode: Callable[[EpisodeOutcome], None] | None = None,
    frames_file: str | Path | None = None,
    prefix: Sequence[SkillSource] = (),
    extra_frames: Sequence[str | Path] = (),
) -> tuple[LearnedChecker, CheckerReport, dict[str, Any]]:
    """Record frames from the policy's rollouts on ``seeds`` and the expert's on ``expert_seeds``,
    train and calibrate a checker. Returns it, its report and the data counts.

    With ``prefix`` (the trained skills of the earlier subtasks) both kinds of rollout start where
    a tree of those skills hands over, the states the checker will judge inside the whole task.

    With ``frames_file``, recorded frames are saved there (.npz) and, when it already exists,
    read from it instead of rolling out again (retraining with other settings is then quick).

    ``extra_frames`` are more such files (e.g. an earlier, weaker policy of the same subtask, whose
    many failures show what failing looks like), added to training and to the held-out rollouts
    the threshold is calibrated on; they are not saved into ``frames_file``."""
    extras = {str(f): _read_frames(f, cfg)[0] for f in extra_frames}
    if frames_file is not None and Path(frames_file).is_file():
        data, saved = _read_frames(frames_file, cfg)
        saved.pop("view", None)
        return _fit(data, cfg, seed, saved, extras)
    parts = []
    frames, outcomes = record_frames(
        policy_skill,
        task,
        seeds,
        cfg,
        cameras=cameras,
        image_size=image_size,
        timeout_s=timeout_s,
        on_episode=on_episode,
        prefix=prefix,
    )
    parts.append(frames)
    counts: dict[str, Any] = {
        "policy_rollouts": len(outcomes),
        "policy_reached": sum(o.reached for o in outcomes if o.prefix_ok),
        "policy_frames": len(frames),
        "prefix": [p.name if isinstance(p, Skill) else "loaded" for p in prefix] or "expert",
    }
    if expert_skill is not None and expert_seeds:
        eframes, eout = record_frames(
            expert_skill,
            task,
            expert_seeds,
            cfg,
            cameras=cameras,
            image_size=image_size,
            group_offset=EXPERT_GROUP_OFFSET,
            on_episode=on_episode,
            prefix=prefix,
        )
        parts.append(eframes)
        counts.update({"expert_rollouts": len(eout), "expert_frames": len(eframes)})
    data = LabelledFrames.concat(parts)
    counts["positive_frames"] = int(data.labels.sum())
    counts["negative_frames"] = int((data.labels <= 0.5).sum())
    if frames_file is not None:
        data.save(frames_file)
        write_json_atomic(Path(frames_file).with_suffix(".json"), {**counts, "view": _view(cfg)})
    return _fit(data, cfg, seed, counts, extras)


def _view(cfg: CheckerConfig) -> dict[str, Any]:
    """What a recorded frame shows: frames of another camera or crop must not be mixed in."""
    view: dict[str, Any] = {"camera": cfg.camera, "crop": list(cfg.crop) if cfg.crop is not None else None}
    if cfg.other_cameras:
        view["other_cameras"] = list(cfg.other_cameras)
    return view


def _read_frames(path: str | Path, cfg: CheckerConfig) -> tuple[LabelledFrames, dict[str, Any]]:
    """A recorded frames file and the counts saved beside it, refused if it shows another view."""
    meta_file = Path(path).with_suffix(".json")
    meta: dict[str, Any] = json.loads(meta_file.read_text()) if meta_file.is_file() else {}
    view = meta.get("view")
    if view is not None and view != _view(cfg):
        raise ValueError(f"{path} holds frames of {view}; this checker looks at {_view(cfg)}: record them again")
    data = LabelledFrames.load(path)
    want = (*cfg.image_size, 3 * (1 + len(cfg.other_cameras)))
    if data.images.shape[1:] != want:
        raise ValueError(
            f"{path} holds {data.images.shape[1:]} frames (H, W, 3 x cameras); this checker wants {want}: record them again"
        )
    log.info("checker frames read from %s (%d frames)", path, len(data))
    return data, meta


def _fit(
    data: LabelledFrames,
    cfg: CheckerConfig,
    seed: int,
    counts: dict[str, Any],
    extras: dict[str, LabelledFrames] | None = None,
) -> tuple[LearnedChecker, CheckerReport, dict[str, Any]]:
    if extras:
        counts = {
            **counts,
            "extra_frames": {
                name: {"frames": len(x), "rollouts": len(set(x.groups.tolist())), "positive": int(x.labels.sum())}
                for name, x in extras.items()
            },
        }
        data = LabelledFrames.concat([data, *extras.values()])
    if cfg.hold_frames > 1:
        data = LabelledFrames(
            data.images, data.states, held_labels(data.labels, data.groups, cfg.hold_frames), data.groups
        )
        counts = {**counts, "hold_frames": cfg.hold_frames, "positive_frames_held": int(data.labels.sum())}
    train, held = split_groups(data, cfg.heldout_fraction, seed=seed)
    checker, report = train_checker(train, held, cfg, seed=seed)
    return checker, report, counts


def save_skill_checker(
    directory: str | Path, checker: LearnedChecker, report: CheckerReport, counts: dict[str, Any]
) -> Path:
    """Write the checker into ``<skill>/checker`` and make ``skill.json`` use it."""
    from skills.library import CHECKER_DIR

    d = Path(directory)
    out = checker.save(d / CHECKER_DIR, report)
    meta_path = out / "checker.json"
    meta = json.loads(meta_path.read_text())
    meta["data"] = counts
    write_json_atomic(meta_path, meta)
    skill_json = d / "skill.json"
    skill_meta = json.loads(skill_json.read_text())
    skill_meta["checker"] = "learned"
    write_json_atomic(skill_json, skill_meta)
    log.info("learned checker for %s: %s", d, asdict(report))
    return out
