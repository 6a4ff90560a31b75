"""``robomatch train``: train a learned skill (and optionally its learned success checker) from
recorded episodes, per subtask (the paper's step-wise saving) or on whole episodes (baseline).

``--policy`` picks the policy family (``skills.families``: PVE-DP by default); ``--config`` one of
its presets."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

EPILOG = """examples:
  robomatch train --data data/cube --subtask grasp_cube --config cpu-small --out trained/grasp_cube
  robomatch train --data data/cube --subtask grasp_cube --config cpu-small --out trained/grasp_cube --resume
  robomatch train --data data/ct --whole-task --config cpu-small --out trained/clean_trash_e2e --steps 2000
  robomatch train --data data/cube --subtask grasp_cube --config cpu-small --out trained/grasp_cube --checker-only
  torchrun --nproc-per-node 4 -m robomatch_bt train --data data/cube --subtask grasp_cube --config paper --out runs/gc
"""


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "train",
        help="train a learned skill (PVE-DP by default) from demonstrations",
        description=__doc__,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--data",
        required=True,
        action="append",
        help="directory of episode_NNNNNN.hdf5 files; repeat to train on several (demos + aggregation rounds)",
    )
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--subtask", help="train on this subtask's segments (a skill per subtask)")
    which.add_argument("--whole-task", action="store_true", help="train one policy on whole episodes (baseline)")
    p.add_argument(
        "--policy",
        default="pvedp",
        metavar="FAMILY",
        help="policy family, registered in skills.families (default pvedp)",
    )
    p.add_argument(
        "--config",
        default=None,
        help="the family's preset; PVE-DP: cpu-small, cpu-crop, paper, tiny (default: the family's first)",
    )
    p.add_argument("--out", required=True, help="skill directory to write")
    p.add_argument("--steps", type=int, default=None, help="training steps (default: the preset's)")
    p.add_argument("--batch-size", type=int, default=None, help="override the preset's batch size")
    p.add_argument(
        "--precision",
        choices=("fp32", "bf16"),
        default=None,
        help="bf16: autocast + channels-last on bf16 matrix units (AMX-BF16 / AVX512-BF16; refused on a CPU without "
        "them, where it is ~12x slower); fp32 weights and optimiser (default fp32)",
    )
    p.add_argument(
        "--shift",
        type=int,
        default=None,
        metavar="PX",
        help="random-shift image augmentation: pad by PX pixels, crop back at a random offset (default: the preset's)",
    )
    p.add_argument(
        "--hide-state",
        default=None,
        metavar="grippers|I,J",
        help="proprioception entries the policy never sees: 'grippers' (their measured openings, which BC "
        "otherwise copies as its phase signal) or indices",
    )
    p.add_argument(
        "--aux-objects",
        default=None,
        metavar="NAME[,NAME]",
        help="training-time auxiliary loss: regress these objects' positions (recorded in simulated episodes) "
        "from the camera features, so the encoder learns where they are: cube (in the world) or cube@left "
        "(in the left gripper's frame, what a grasp's last centimetres need)",
    )
    p.add_argument(
        "--aux-weight", type=float, default=None, help="weight of the auxiliary loss beside the denoising loss (1)"
    )
    p.add_argument(
        "--noise-scale",
        type=float,
        default=None,
        metavar="S",
        help="PVE-DP inference, written into skill.json: scale of DDIM's starting noise, 0 = deterministic "
        "(fresh noise per chunk can jump a two-arm skill between modes; the hand-over needed 0; default 1)",
    )
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    p.add_argument(
        "--init", default=None, metavar="SKILL_DIR", help="start from this trained skill's weights and normalisation"
    )
    p.add_argument("--seed", type=int, default=0, help="random seed (same seed + data + steps = same weights)")
    p.add_argument("--cameras", default=None, help="comma-separated cameras (default: the preset's)")
    p.add_argument("--no-fe-ema", action="store_true", help="switch FE-EMA off (with --no-quat: plain DP)")
    p.add_argument("--no-quat", action="store_true", help="leave the end-effector quaternions out")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    p.add_argument("--device", default=None, help="cpu, cuda, cuda:1 (default: cuda if present)")
    p.add_argument("--name", default=None, help="skill name (default: the subtask, or <task>_e2e)")
    p.add_argument("--checker", action="store_true", help="also train the learned success checker")
    p.add_argument("--checker-only", action="store_true", help="only (re)train the learned checker in --out")
    p.add_argument("--checker-steps", type=int, default=None, help="learned checker training steps")
    p.add_argument("--max-episodes", type=int, default=None, help="use only the first N episodes")
    p.add_argument(
        "--frame-cache",
        default=None,
        metavar="DIR|off",
        help="keep the decoded, cropped, resized frames here and read them back next time (a resume, another "
        "variant, a fine-tuning on the same episodes); default $ROBOMATCH_CACHE/frames or ~/.cache/robomatch/frames; "
        "off: decode every time",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _config(args: argparse.Namespace) -> Any:
    """The family's preset with the overrides the user actually gave."""
    from skills.families import get_family

    family = get_family(args.policy)
    name = args.config or family.presets[0]
    if name not in family.presets:
        raise ValueError(
            f"policy family {family.name!r} has no preset {name!r}; its presets: {', '.join(family.presets)}"
        )
    overrides: dict[str, Any] = {}
    if args.cameras:
        overrides["cameras"] = tuple(c.strip() for c in args.cameras.split(",") if c.strip())
    if args.no_fe_ema:
        overrides["fe_ema"] = False
    if args.no_quat:
        overrides["quat"] = False
    if args.batch_size:
        overrides["batch_size"] = args.batch_size
    if args.precision:
        overrides["precision"] = args.precision
    if args.shift is not None:
        overrides["shift_px"] = args.shift
    if args.hide_state:
        overrides["hidden_state"] = _state_indices(args.hide_state)
    if args.aux_objects:
        overrides["aux_objects"] = tuple(n.strip() for n in args.aux_objects.split(",") if n.strip())
    if args.aux_weight is not None:
        overrides["aux_weight"] = args.aux_weight
    return family.function("configure")(name, overrides)


def _state_indices(text: str) -> tuple[int, ...]:
    """``grippers`` (the grippers' measured openings, from the robot's spec: RoboMatch, whose
    episodes this command trains on) or comma-separated proprioception indices."""
    from hardware.interface import ROBOMATCH

    if text.strip() == "grippers":
        return ROBOMATCH.gripper_indices
    try:
        return tuple(int(t) for t in text.split(",") if t.strip())
    except ValueError:
        raise ValueError(f"--hide-state takes 'grippers' or indices like 6,13; got {text!r}") from None


def _on_cpu(device: str | None, torch: Any) -> bool:
    """Whether training runs on the CPU (``--device``, default: cuda when present)."""
    return device == "cpu" or (device is None and not torch.cuda.is_available())


def _cpu_has_bf16() -> bool:
    from skills.pvedp.engine import cpu_has_bf16

    return cpu_has_bf16()


def run(args: argparse.Namespace) -> int:
    import torch

    from hardware.episodes import EpisodeReader
    from skills.data import WindowDataset, episode_paths, fingerprint, load_segments, subtask_names
    from skills.families import get_family
    from skills.library import write_skill_json

    if args.noise_scale is not None and not 0.0 <= args.noise_scale <= 1.0:
        print(f"error: --noise-scale must be in [0, 1], got {args.noise_scale}", file=sys.stderr)
        return 2
    if args.precision == "bf16" and _on_cpu(args.device, torch) and not _cpu_has_bf16():
        print(
            "error: --precision bf16 needs bf16 matrix units (AMX-BF16 or AVX512-BF16), which this CPU lacks: "
            "every convolution would fall back to a slow loop (a cpu-crop step measured 12x slower than fp32 "
            "on an AVX2-only CPU); leave --precision out to train in fp32",
            file=sys.stderr,
        )
        return 2
    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        cfg = _config(args)
        paths = [p for d in args.data for p in episode_paths(d)]
    except (ValueError, FileNotFoundError, ImportError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    family = get_family(args.policy)
    if args.max_episodes:
        paths = paths[: args.max_episodes]
    subtask = None if args.whole_task else args.subtask
    if subtask is not None:
        names = subtask_names(paths)
        if subtask not in names:
            print(
                f"error: no episode in {args.data} has subtask {subtask!r}; marked subtasks: {names}", file=sys.stderr
            )
            return 2
    with EpisodeReader(paths[0]) as r:
        task = r.meta["task"]
        source_size = list(r.image(r.cameras[0], 0).shape[:2]) if r.cameras else None
    out = Path(args.out)
    name = args.name or subtask or f"{task}_e2e"
    from skills.frame_cache import default_cache_dir

    cache = None if args.frame_cache == "off" else Path(args.frame_cache) if args.frame_cache else default_cache_dir()
    t_load = time.perf_counter()
    try:
        aux_objects = tuple(getattr(cfg, "aux_objects", ()))
        segments = load_segments(
            paths,
            cfg.cameras,
            cfg.image_size,
            subtask=subtask,
            quat=cfg.quat,
            crops=dict(cfg.crops),
            aux_objects=aux_objects,
            cache_dir=cache,
        )
    except (KeyError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    steps_total = sum(len(s) for s in segments)
    print(
        f"{len(segments)} segments ({steps_total} steps) from {len(paths)} episodes in "
        f"{time.perf_counter() - t_load:.0f} s; preset {cfg.name}",
        file=sys.stderr,
    )
    summary: dict[str, Any] = {
        "name": name,
        "task": task,
        "subtask": subtask,
        "episodes": len(paths),
        "steps_data": steps_total,
    }
    timeout_s = 30.0
    arms = "all" if subtask is None else "both"  # a whole-task policy commands both arms and the base
    try:
        from hardware.interface import DT
        from hardware.sim.tasks import get_task

        sim_task = get_task(task)
        for sub in sim_task.subtasks():
            if sub.name == subtask:
                timeout_s, arms = float(sub.timeout_s), sub.arms
        if subtask is None:  # an end-to-end policy gets the whole task's step limit
            timeout_s = float(sim_task.max_steps) * DT
    except Exception:  # a real-robot task has no simulated definition: keep the defaults
        pass
    if not args.checker_only:
        train = family.function("train")
        selection: dict[str, Any] = {"cameras": list(cfg.cameras), "quat": cfg.quat}
        if aux_objects:
            selection["aux_objects"] = list(aux_objects)
        fp = fingerprint(paths, subtask, selection)
        ds = WindowDataset(segments, cfg.n_obs_steps, cfg.horizon)
        try:
            result = train(
                cfg,
                ds,
                out,
                steps=args.steps,
                seed=args.seed,
                resume=args.resume,
                device=args.device,
                fingerprint=fp,
                progress=not args.no_progress,
                extra={"episodes": len(paths), "source_image_size": source_size, "task": task},
                init=args.init,
            )
        except (FileNotFoundError, ValueError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        if int(os.environ.get("RANK", "0")) != 0:
            return 0  # under torchrun only rank 0 writes the skill and reports
        summary.update(
            {
                "steps": result.steps,
                "first_loss": result.first_loss,
                "final_loss": result.final_loss,
                "seconds": round(result.seconds, 1),
            }
        )
    checker = "sim"
    if args.checker or args.checker_only:
        from skills.learned_checker import CheckerConfig, label_segments, split_groups, train_checker
        from skills.library import CHECKER_DIR

        if subtask is None:
            print("error: a learned checker is trained per subtask; pass --subtask", file=sys.stderr)
            return 2
        # frames are already cropped and resized to the policy's input: the checker sees the same
        ccfg = CheckerConfig(camera=cfg.cameras[0], quat=cfg.quat, crop=cfg.crops.get(cfg.cameras[0]))
        if args.checker_steps:
            ccfg = ccfg.model_copy(update={"steps": args.checker_steps})
        try:
            frames = label_segments(segments, ccfg, camera_index=0)
            train_frames, held = split_groups(frames, ccfg.heldout_fraction, seed=args.seed)
            chk, report = train_checker(train_frames, held, ccfg, seed=args.seed)
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        chk.save(out / CHECKER_DIR, report)
        checker = "learned"
        summary["checker"] = report.__dict__
    from skills.library import SKILL_FILE

    if not args.checker_only or (out / SKILL_FILE).is_file():
        write_skill_json(
            out,
            name,
            kind=family.name,
            description=f"{family.description.split(':')[0]} policy for {subtask or name}",
            subtask=subtask,
            task=task,
            arms=arms,
            timeout_s=timeout_s,
            checker=checker,
            extra={
                "cameras": list(cfg.cameras),
                "source_image_size": source_size,
                **({"noise_scale": args.noise_scale} if args.noise_scale is not None else {}),
            },
        )
    print(json.dumps(summary))
    return 0
