"""Training throughput (samples/s) of PVE-DP on this CPU, beside LeRobot's Diffusion Policy at the
same size in the same run.

One step is what ``robomatch train`` does per batch: the DDPM loss, backward, gradient clipping,
AdamW and the weight EMA, on random inputs of the right shapes. The comparison config is plain
Diffusion Policy from our code (FE-EMA and quaternions off; ResNet18 with GroupNorm per camera,
U-Net dims as given, n_obs_steps 2, horizon 16, batch 32), the exact match of LeRobot's policy;
LeRobot runs from its own venv at /tmp/lerobot-venv (BENCHMARKS.md) through
``benchmarks/_lerobot_train.py``. Variants of our step: ``fp32``, ``bf16`` (``torch.autocast``
on the CPU's AMX units), ``channels_last`` and ``bf16+channels_last``. The project's CPU presets are timed too.

    .venv/bin/python benchmarks/train_throughput.py [--threads 2] [--steps 6] [--json]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import statistics
import subprocess
import time
from pathlib import Path
from typing import Any

import torch

from skills.pvedp.config import EncoderConfig, PVEDPConfig, UNetConfig, preset
from skills.pvedp.model import PVEDPModel, count_parameters
from skills.pvedp.train import WeightEMA

LEROBOT_PYTHON = Path("/tmp/lerobot-venv/bin/python")


def dp_config(cameras: int, height: int, width: int, down_dims: tuple[int, ...]) -> PVEDPConfig:
    names = ("cam_high", "cam_left_wrist", "cam_right_wrist")[:cameras]
    return PVEDPConfig(
        name="dp-compare",
        cameras=names,
        image_size=(height, width),
        n_obs_steps=2,
        horizon=16,
        n_action_steps=8,
        fe_ema=False,
        quat=False,
        encoder=EncoderConfig(),
        unet=UNetConfig(down_dims=down_dims),
    )


def our_step_ms(cfg: PVEDPConfig, batch_size: int, steps: int, variant: str) -> tuple[float, int]:
    torch.manual_seed(0)
    model = PVEDPModel(cfg)
    if "channels_last" in variant:
        model = model.to(memory_format=torch.channels_last)
    model.train()
    ema = WeightEMA(model, 0.995)
    optim = torch.optim.AdamW(model.parameters(), lr=1e-4, betas=(0.95, 0.999), weight_decay=1e-6, foreach=True)
    h, w = cfg.image_size
    n, cams = cfg.n_obs_steps, len(cfg.cameras)

    def step() -> None:
        state = torch.rand(batch_size, n, cfg.state_dim)
        images = torch.randint(0, 255, (batch_size, n, cams, 3, h, w), dtype=torch.uint8).float()
        actions = torch.rand(batch_size, cfg.horizon, cfg.action_dim) * 2 - 1
        ctx = torch.autocast("cpu", dtype=torch.bfloat16) if "bf16" in variant else contextlib.nullcontext()
        with ctx:
            loss = model.compute_loss(state, images, actions)
        optim.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        optim.step()
        ema.update(model)

    step()
    times = []
    for _ in range(steps):
        t0 = time.perf_counter()
        step()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3, count_parameters(model)


def lerobot_step(cfg: PVEDPConfig, batch_size: int, threads: int, steps: int) -> dict[str, Any] | None:
    if not LEROBOT_PYTHON.exists():
        return None
    h, w = cfg.image_size
    cmd = [str(LEROBOT_PYTHON), str(Path(__file__).with_name("_lerobot_train.py")), "--cameras", str(len(cfg.cameras))]
    cmd += ["--height", str(h), "--width", str(w), "--down-dims", ",".join(str(d) for d in cfg.unet.down_dims)]
    cmd += ["--batch-size", str(batch_size), "--threads", str(threads), "--steps", str(steps)]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
    if out.returncode != 0:
        print(f"LeRobot run failed: {out.stderr[-800:]}")
        return None
    result: dict[str, Any] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=6)
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--compare", default="1x96x128:128,256,512", help="CAMSxHxW:DOWN_DIMS for the LeRobot comparison")
    ap.add_argument("--variants", default="fp32,bf16,channels_last,bf16+channels_last")
    ap.add_argument("--presets", default="cpu-small,cpu-crop")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    size, _, dims = args.compare.partition(":")
    c, h, w = (int(v) for v in size.split("x"))
    cfg = dp_config(c, h, w, tuple(int(d) for d in dims.split(",")))
    bs = args.batch_size
    rows: list[dict[str, Any]] = []
    for variant in args.variants.split(","):
        ms, params = our_step_ms(cfg, bs, args.steps, variant)
        rows.append(
            {
                "config": f"DP {args.compare}",
                "who": "ours",
                "variant": variant,
                "step_ms": round(ms, 1),
                "samples_per_s": round(bs / (ms / 1e3), 1),
                "params": params,
            }
        )
    lr = lerobot_step(cfg, bs, args.threads, args.steps)
    if lr is not None:
        rows.append(
            {
                "config": f"DP {args.compare}",
                "who": "lerobot",
                "variant": "fp32",
                "step_ms": lr["lerobot_step_ms"],
                "samples_per_s": lr["samples_per_s"],
                "params": lr["params"],
            }
        )
        best = max(r["samples_per_s"] for r in rows if r["who"] == "ours")
        for r in rows:
            r["vs_lerobot"] = round(r["samples_per_s"] / lr["samples_per_s"], 2)
        ratio = round(best / lr["samples_per_s"], 2)
    else:
        ratio = None
    for name in (p for p in args.presets.split(",") if p):
        pc = preset(name)
        for variant in args.variants.split(","):
            ms, params = our_step_ms(pc, pc.train.batch_size, args.steps, variant)
            b = pc.train.batch_size
            rows.append(
                {
                    "config": name,
                    "who": "ours",
                    "variant": variant,
                    "step_ms": round(ms, 1),
                    "samples_per_s": round(b / (ms / 1e3), 1),
                    "params": params,
                }
            )
    if args.json:
        print(json.dumps({"rows": rows, "best_vs_lerobot": ratio}))
        return 0
    print(f"training throughput, {args.threads} threads, batch {bs} (comparison), median of {args.steps} steps")
    for r in rows:
        vs = f"  {r['vs_lerobot']:.2f}x LeRobot" if "vs_lerobot" in r else ""
        print(
            f"  {r['config']:<28} {r['who']:<8} {r['variant']:<14} {r['step_ms']:8.1f} ms/step {r['samples_per_s']:7.1f} samples/s{vs}"
        )
    if ratio is None:
        print("  LeRobot not measured (no venv at /tmp/lerobot-venv; BENCHMARKS.md says how to make one)")
    else:
        print(f"  best of ours vs LeRobot's DP, same size, same run: {ratio:.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
