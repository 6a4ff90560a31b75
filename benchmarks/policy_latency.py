"""PVE-DP latency per action chunk (observation encoding + DDIM loop) on this machine's CPU,
for the ``paper`` and ``cpu-small`` presets, and the headroom against a 50 Hz control loop.

A chunk of ``n_action_steps`` actions covers n_action_steps x 20 ms of robot time: that is the
budget a chunk must fit for the policy to keep up at all. Synchronous replanning blocks one
control step for the whole chunk; with the background thread the next chunk is computed while
``prefetch_lead + 1`` steps still execute, so it must fit (prefetch_lead + 1) x 20 ms.

Every chunk encodes fresh frames (as on a robot: each frame is encoded exactly once) for all
cameras and observation steps. Weights are random: latency does not depend on their values.

    .venv/bin/python benchmarks/policy_latency.py [--presets paper,cpu-small] [--backends eager,openvino] [--threads 2] [--json]

A preset name with ``:dp`` (``paper:dp``) is that preset with FE-EMA and the quaternions off:
plain Diffusion Policy from the same code, the exact match for LeRobot's policy. LeRobot's
diffusion policy is timed beside it, on the same inputs' sizes and right after ours, when a
separate venv exists at /tmp/lerobot-venv (not a project dependency; BENCHMARKS.md says how to
make it; ``benchmarks/_lerobot_dp.py`` runs inside it); otherwise the reference figure of
BENCHMARKS.md is printed.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import time
from pathlib import Path

import numpy as np
import torch

from hardware.interface import DT
from robomatch_bt.testing import random_observation
from skills.normalize import MinMaxNormalizer
from skills.pvedp.config import preset
from skills.pvedp.model import PVEDPModel, count_parameters
from skills.pvedp.policy import PVEDPPolicy

LEROBOT_REFERENCE_MS = {"paper": 580.0}
"""BENCHMARKS.md: LeRobot DP, 3 cameras 240x320, U-Net (256, 512, 1024), 2 threads: ~560-600 ms/chunk."""


LEROBOT_PYTHON = Path("/tmp/lerobot-venv/bin/python")


def lerobot_chunk_ms(cfg: object, threads: int, repeats: int) -> dict[str, object] | None:
    """LeRobot's DP at the size of ``cfg`` (cameras, image, U-Net dims), or None without its venv."""
    if not LEROBOT_PYTHON.exists():
        return None
    script = Path(__file__).with_name("_lerobot_dp.py")
    h, w = cfg.image_size  # type: ignore[attr-defined]
    dims = ",".join(str(d) for d in cfg.unet.down_dims)  # type: ignore[attr-defined]
    cmd = [str(LEROBOT_PYTHON), str(script), "--cameras", str(len(cfg.cameras)), "--height", str(h)]  # type: ignore[attr-defined]
    cmd += ["--width", str(w), "--down-dims", dims, "--threads", str(threads), "--repeats", str(repeats)]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    if out.returncode != 0:
        print(f"LeRobot run failed: {out.stderr[-800:]}")
        return None
    result: dict[str, object] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def bench(name: str, repeats: int, backend: str, reference: PVEDPPolicy | None = None) -> tuple[dict, PVEDPPolicy]:
    """One preset on one backend; with ``reference`` (the eager policy of the same weights) also
    the largest difference of a chunk from it, in normalised units (the normaliser is [-1, 1])."""
    cfg = _cfg_of(name)
    torch.manual_seed(0)
    model = reference.model if reference is not None else PVEDPModel(cfg)  # type: ignore[arg-type]
    stats = {
        "state": {"min": [-1.0] * cfg.state_dim, "max": [1.0] * cfg.state_dim},
        "action": {"min": [-1.0] * cfg.action_dim, "max": [1.0] * cfg.action_dim},
    }
    policy = PVEDPPolicy(model, MinMaxNormalizer(stats), backend=backend)
    rng = np.random.default_rng(0)

    def fresh_history() -> list:
        return [policy._frame(random_observation(rng, cfg.cameras, cfg.image_size)) for _ in range(cfg.n_obs_steps)]

    policy.predict_chunk(fresh_history())  # warm-up (and compilation)
    enc_all_ms, enc_ms, total_ms = [], [], []
    for _ in range(repeats):
        frames = fresh_history()
        t0 = time.perf_counter()
        with torch.inference_mode():
            policy._features(frames)
        enc_all_ms.append((time.perf_counter() - t0) * 1e3)
        for f in frames:
            f.features = None
        # pipelined, as on the robot: the older observation steps were encoded when they arrived
        # (in the policy's worker thread), so the chunk encodes its newest frame only
        if len(frames) > 1:
            with torch.inference_mode():
                policy._features(frames[:-1])
        t0 = time.perf_counter()
        policy.predict_chunk(frames)
        total_ms.append((time.perf_counter() - t0) * 1e3)
        enc_ms.append(policy.encode_ms[-1])
    diff = None
    if reference is not None:
        diffs = []
        for k in range(3):
            obs = random_observation(np.random.default_rng(100 + k), cfg.cameras, cfg.image_size)
            reference.reset_seed(k)
            policy.reset_seed(k)
            a = reference.predict_chunk([reference._frame(obs)] * cfg.n_obs_steps)
            b = policy.predict_chunk([policy._frame(obs)] * cfg.n_obs_steps)
            diffs.append(float(np.abs(a - b).max()))
        diff = max(diffs)
    total = statistics.median(total_ms)
    enc = statistics.median(enc_ms)
    enc_all = statistics.median(enc_all_ms)
    budget = cfg.n_action_steps * DT * 1e3
    lead = policy.prefetch_lead
    row = {
        "preset": name,
        "backend": policy.engine.name,
        "precision": policy.engine.precision,
        "params": count_parameters(model),
        "cameras": len(cfg.cameras),
        "image": f"{cfg.image_size[0]}x{cfg.image_size[1]}",
        "n_obs_steps": cfg.n_obs_steps,
        "ddim_steps": cfg.diffusion.num_inference_steps,
        "chunk_ms": round(total, 1),
        "encode_ms": round(enc, 1),
        "ddim_ms": round(total - enc, 1),
        "encode_all_steps_ms": round(enc_all, 1),
        "chunk_unpipelined_ms": round(total - enc + enc_all, 1),
        "chunk_budget_ms": budget,
        "headroom": round(budget / total, 2),
        "background_budget_ms": (lead + 1) * DT * 1e3,
        "background_ok": bool(total <= (lead + 1) * DT * 1e3),
        "actions_per_s": round(cfg.n_action_steps / (total / 1e3), 1),
        "max_abs_diff_vs_eager": None if diff is None else round(diff, 5),
    }
    return row, policy


def _cfg_of(name: str) -> object:
    base, _, variant = name.partition(":")
    cfg = preset(base)
    return cfg.model_copy(update={"fe_ema": False, "quat": False}) if variant == "dp" else cfg


def main() -> int:
    import importlib.util

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", default="paper,paper:dp,cpu-small,cpu-crop")
    default_backends = "eager,openvino" if importlib.util.find_spec("openvino") else "eager"
    ap.add_argument("--backends", default=default_backends, help=f"comma-separated (default {default_backends})")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    backends = [b.strip() for b in args.backends.split(",") if b.strip()]
    rows = []
    for p in (p.strip() for p in args.presets.split(",") if p.strip()):
        eager_row, eager = bench(p, args.repeats, "eager")
        group = [eager_row] if "eager" in backends else []
        for b in backends:
            if b != "eager":
                row, _ = bench(p, args.repeats, b, reference=eager)
                row["speedup_vs_eager"] = round(eager_row["chunk_ms"] / row["chunk_ms"], 2)
                group.append(row)
        rows.extend(group)
    lerobot = None
    if any(str(r["preset"]).startswith("paper") for r in rows):
        lerobot = lerobot_chunk_ms(_cfg_of("paper:dp"), args.threads, args.repeats)
        ms = float(lerobot["lerobot_chunk_ms"]) if lerobot is not None else LEROBOT_REFERENCE_MS["paper"]  # type: ignore[arg-type]
        for r in rows:
            if str(r["preset"]).startswith("paper"):
                r["lerobot_chunk_ms"] = round(ms, 1)
                r["lerobot_measured_now"] = lerobot is not None
                r["x_lerobot"] = round(ms / float(r["chunk_ms"]), 2)
                r["x_lerobot_unpipelined"] = round(ms / float(r["chunk_unpipelined_ms"]), 2)
    if args.json:
        print(json.dumps(rows))
        return 0
    print(f"PVE-DP chunk latency, {args.threads} threads, median of {args.repeats} (torch {torch.__version__})")
    print("  chunk = what a chunk costs on its path: the newest frame's encoding (older steps were encoded")
    print("  as they arrived) + the DDIM loop; 'all steps' encodes every observation step in the chunk")
    for r in rows:
        extra = ""
        if "speedup_vs_eager" in r:
            extra = f"  {r['speedup_vs_eager']:.2f}x eager, max |diff| {r['max_abs_diff_vs_eager']:.1e} (normalised)"
        if "x_lerobot" in r:
            extra += f"  {r['x_lerobot']:.2f}x LeRobot ({r['x_lerobot_unpipelined']:.2f}x encoding all steps)"
        print(
            f"  {r['preset']:<10} {r['backend']:<8} {r['precision']:<4} {int(r['params']) / 1e6:7.2f} M  "
            f"{r['cameras']} cam {r['image']:>7} n_obs {r['n_obs_steps']}  chunk {r['chunk_ms']:7.1f} ms "
            f"(encode {r['encode_ms']:.1f}, DDIM x{r['ddim_steps']} {r['ddim_ms']:.1f}; all steps "
            f"{r['chunk_unpipelined_ms']:.1f})  50 Hz budget {r['chunk_budget_ms']:.0f} ms -> headroom "
            f"x{r['headroom']:.2f}; background fits {r['background_budget_ms']:.0f} ms: {r['background_ok']}{extra}"
        )
    if lerobot is not None:
        print(
            f"  LeRobot DP at paper size, measured in this run ({lerobot['params']:,} params, torch "
            f"{lerobot['torch']}): {float(lerobot['lerobot_chunk_ms']):.1f} ms per chunk"  # type: ignore[arg-type]
        )
    elif "lerobot_chunk_ms" in (rows[0] if rows else {}):
        print(f"  LeRobot DP at paper size: BENCHMARKS.md reference ~{LEROBOT_REFERENCE_MS['paper']:.0f} ms (no venv)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
