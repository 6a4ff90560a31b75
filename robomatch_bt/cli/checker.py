"""``robomatch checker``: train a skill's learned success checker from its own rollouts.

The skill runs from the expert's prefix on the given seeds (and the scripted expert on
``--expert-seeds``), or with ``--prefix-skills`` from where a tree of the earlier subtasks'
trained skills hands over (the states the checker judges inside the whole task); every frame is labelled with the simulator's ground truth, so the policy's
failures are the negatives. The threshold is calibrated on held-out rollouts so that no held-out
failure says done. The checker is written into ``SKILL/checker`` and ``skill.json`` switched to
it. Measure it afterwards on unseen seeds with ``robomatch eval --skill SKILL --stop-on checker``.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

from robomatch_bt.cli._skill_flags import add_prefix_argument, prefix_loaders

EPILOG = """examples:
  robomatch checker --skill trained/grasp_cube --task transfer_cube --seeds 2000-2039 --expert-seeds 2100-2119
  robomatch checker --skill trained/handover_cube --task transfer_cube --seeds 2000-2039 --camera cam_left_wrist
  robomatch checker --skill trained/handover_cube --task transfer_cube --seeds 2000-2039 --prefix-skills trained
  # failures from a weaker policy of the same subtask (its own checker is thrown away), then the real one:
  robomatch checker --skill runs/grasp_bc_copy --task transfer_cube --seeds 2200-2279 --frames runs/weak.npz
  robomatch checker --skill trained/grasp_cube --task transfer_cube --seeds 2000-2039 --extra-frames runs/weak.npz
"""


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "checker",
        help="train a skill's learned success checker from its rollouts",
        description=__doc__,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--skill", required=True, help="trained skill directory (with skill.json)")
    p.add_argument("--task", required=True, help="simulated task the skill belongs to")
    p.add_argument("--seeds", required=True, help="policy rollout seeds, e.g. 2000-2039 (never the evaluation seeds)")
    p.add_argument("--expert-seeds", default=None, help="scripted-expert rollout seeds for extra positives")
    p.add_argument(
        "--camera",
        default=None,
        help="camera(s) the checker looks at, comma-separated (default: the policy's first); the first is cropped "
        "as the policy crops it, the others are seen whole, e.g. cam_high,cam_left_wrist,cam_right_wrist",
    )
    p.add_argument("--image-size", default="48x64", help="checker input HxW (default 48x64)")
    p.add_argument("--steps", type=int, default=600, help="classifier training steps (default 600)")
    p.add_argument("--consecutive", type=int, default=5, help="frames in a row above threshold to say done")
    p.add_argument(
        "--gap-frames",
        type=int,
        default=20,
        help="not-done frames this close to a done one are ambiguous and left out (default 20)",
    )
    p.add_argument(
        "--min-done-frames",
        type=int,
        default=10,
        help="done stretches shorter than this are predicate flicker and left out (default 10 = 0.2 s)",
    )
    p.add_argument(
        "--hold-frames",
        type=int,
        default=0,
        help="a frame is done only once the ground truth has held this many frames in a row, e.g. a grasp's "
        "lift well under way (default 0: the predicate alone); applied at training, so --frames can be reused",
    )
    p.add_argument("--timeout", type=float, default=None, help="seconds per policy attempt (default: the subtask's)")
    p.add_argument(
        "--frames",
        default=None,
        metavar="FILE.npz",
        help="save the recorded frames here; if it exists, train from it instead of rolling out again",
    )
    p.add_argument(
        "--extra-frames",
        action="append",
        default=[],
        metavar="FILE.npz",
        help="more recorded frames to train and calibrate on (repeatable), saved by an earlier `checker --frames` "
        "run, e.g. of a weaker policy of the same subtask: its failures are the negatives a good policy rarely shows",
    )
    add_prefix_argument(p)
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import torch

    from skills.checker_rollouts import fit_checker, save_skill_checker
    from skills.evaluate import parse_seeds
    from skills.learned_checker import CheckerConfig
    from skills.library import load_skill_dir
    from skills.sim_experts import sim_expert_library

    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        seeds = parse_seeds(args.seeds)
        expert_seeds = parse_seeds(args.expert_seeds) if args.expert_seeds else []
        h, w = (int(v) for v in args.image_size.lower().split("x"))
        skill = load_skill_dir(Path(args.skill))
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    cfg: Any = skill.policy.cfg  # type: ignore[attr-defined]
    views = [c.strip() for c in (args.camera or cfg.cameras[0]).split(",") if c.strip()]
    if not views:
        print("error: --camera names no camera (e.g. --camera cam_right_wrist)", file=sys.stderr)
        return 2
    camera, *others = views
    ccfg = CheckerConfig(
        camera=camera,
        other_cameras=tuple(others),
        image_size=(h, w),
        crop=cfg.crops.get(camera),
        quat=cfg.quat,
        steps=args.steps,
        consecutive=args.consecutive,
        min_done_frames=args.min_done_frames,
        gap_frames=args.gap_frames,
        hold_frames=args.hold_frames,
    )
    size = tuple(skill.meta.get("source_image_size") or (240, 320))
    subtask = skill.spec.subtask
    try:
        prefix = [load() for load in prefix_loaders(args, args.task, subtask, num_threads=args.threads)]
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    expert = None
    if expert_seeds:
        expert = sim_expert_library([args.task]).get(subtask or skill.name)

    def report(o: Any) -> None:
        print(f"seed {o.seed}: {'reached' if o.reached else 'missed'} ({o.steps} steps)", file=sys.stderr)

    try:
        checker, rep, counts = fit_checker(
            skill,
            expert,
            args.task,
            seeds,
            expert_seeds,
            ccfg,
            cameras=list(cfg.cameras),
            image_size=(int(size[0]), int(size[1])),
            timeout_s=args.timeout,
            on_episode=report,
            frames_file=args.frames,
            prefix=prefix,
            extra_frames=args.extra_frames,
        )
    except (ValueError, KeyError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    save_skill_checker(args.skill, checker, rep, counts)
    out = {"skill": args.skill, "checker": asdict(rep), "data": counts}
    if args.json:
        print(json.dumps(out))
    else:
        print(
            f"checker for {args.skill}: threshold {rep.threshold:.3f}, held-out recall {rep.heldout_recall:.2f}, "
            f"held-out false done {rep.heldout_false_done} of {rep.heldout_groups} rollouts; data {counts}"
        )
    return 0
