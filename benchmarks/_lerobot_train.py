"""LeRobot's Diffusion Policy training step at a given size; run with LeRobot's own interpreter.

Not a project dependency: ``benchmarks/train_throughput.py`` runs this file with
``/tmp/lerobot-venv/bin/python`` and prints our samples/s beside it. One training step is
``policy.forward(batch)`` (the DDPM loss), backward, gradient clipping and an AdamW step, on random
inputs of the right shapes (throughput does not depend on the values). Prints one JSON object.

    /tmp/lerobot-venv/bin/python benchmarks/_lerobot_train.py --cameras 1 --height 96 --width 128
"""

from __future__ import annotations

import argparse
import json
import statistics
import time


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cameras", type=int, default=1)
    ap.add_argument("--height", type=int, default=96)
    ap.add_argument("--width", type=int, default=128)
    ap.add_argument("--state-dim", type=int, default=14)
    ap.add_argument("--action-dim", type=int, default=16)
    ap.add_argument("--down-dims", default="128,256,512")
    ap.add_argument("--n-obs-steps", type=int, default=2)
    ap.add_argument("--horizon", type=int, default=16)
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=6)
    args = ap.parse_args()

    import torch
    from lerobot.configs.types import FeatureType, NormalizationMode, PolicyFeature
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    cams = [f"observation.images.cam{i}" for i in range(args.cameras)]
    inputs = {"observation.state": PolicyFeature(type=FeatureType.STATE, shape=(args.state_dim,))}
    inputs.update({c: PolicyFeature(type=FeatureType.VISUAL, shape=(3, args.height, args.width)) for c in cams})
    cfg = DiffusionConfig(
        input_features=inputs,
        output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(args.action_dim,))},
        n_obs_steps=args.n_obs_steps,
        horizon=args.horizon,
        n_action_steps=8,
        down_dims=tuple(int(d) for d in args.down_dims.split(",")),
        use_group_norm=True,
        pretrained_backbone_weights=None,
        use_separate_rgb_encoder_per_camera=True,
        crop_shape=None,
        device="cpu",
        normalization_mapping={
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.IDENTITY,
            "ACTION": NormalizationMode.IDENTITY,
        },
    )
    policy = DiffusionPolicy(cfg)
    policy.train()
    params = sum(p.numel() for p in policy.parameters())
    optim = torch.optim.AdamW(policy.parameters(), lr=1e-4, betas=(0.95, 0.999), weight_decay=1e-6)
    b, n, h = args.batch_size, args.n_obs_steps, args.horizon

    def batch() -> dict[str, torch.Tensor]:
        out = {
            "observation.state": torch.rand(b, n, args.state_dim),
            "action": torch.rand(b, h, args.action_dim) * 2 - 1,
            "action_is_pad": torch.zeros(b, h, dtype=torch.bool),
        }
        for c in cams:
            out[c] = torch.rand(b, n, 3, args.height, args.width)
        return out

    def step() -> None:
        loss, _ = policy.forward(batch())
        optim.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), 10.0)
        optim.step()

    step()  # warm-up
    times = []
    for _ in range(args.steps):
        t0 = time.perf_counter()
        step()
        times.append(time.perf_counter() - t0)
    ms = statistics.median(times) * 1e3
    print(
        json.dumps(
            {
                "lerobot_step_ms": round(ms, 1),
                "samples_per_s": round(b / (ms / 1e3), 1),
                "params": params,
                "torch": torch.__version__,
            }
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
