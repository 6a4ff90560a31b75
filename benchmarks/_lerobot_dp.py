"""LeRobot's Diffusion Policy chunk latency at a given size; run with LeRobot's own interpreter.

Not a project dependency: ``benchmarks/policy_latency.py`` runs this file with
``/tmp/lerobot-venv/bin/python`` (see BENCHMARKS.md for that venv) and prints the ratio against
our policy at the same size. It prints one JSON object.

    /tmp/lerobot-venv/bin/python benchmarks/_lerobot_dp.py --cameras 3 --height 240 --width 320
"""

from __future__ import annotations

import argparse
import json
import statistics
import time


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cameras", type=int, default=3)
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--state-dim", type=int, default=14)
    ap.add_argument("--down-dims", default="256,512,1024")
    ap.add_argument("--ddim-steps", type=int, default=10)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()

    import torch
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    cams = [f"observation.images.cam{i}" for i in range(args.cameras)]
    inputs = {"observation.state": PolicyFeature(type=FeatureType.STATE, shape=(args.state_dim,))}
    inputs.update({c: PolicyFeature(type=FeatureType.VISUAL, shape=(3, args.height, args.width)) for c in cams})
    cfg = DiffusionConfig(
        input_features=inputs,
        output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(14,))},
        n_obs_steps=2,
        horizon=16,
        n_action_steps=8,
        down_dims=tuple(int(d) for d in args.down_dims.split(",")),
        use_group_norm=True,
        pretrained_backbone_weights=None,
        use_separate_rgb_encoder_per_camera=True,
        crop_shape=None,
        noise_scheduler_type="DDIM",
        num_inference_steps=args.ddim_steps,
        device="cpu",
    )
    policy = DiffusionPolicy(cfg).eval()
    params = sum(p.numel() for p in policy.parameters())

    def batch() -> dict[str, torch.Tensor]:
        return {
            "observation.state": torch.rand(1, 2, args.state_dim),
            "observation.images": torch.rand(1, 2, args.cameras, 3, args.height, args.width),
        }

    times = []
    with torch.inference_mode():
        policy.diffusion.generate_actions(batch())  # warm-up
        for _ in range(args.repeats):
            b = batch()
            t0 = time.perf_counter()
            actions = policy.diffusion.generate_actions(b)
            times.append((time.perf_counter() - t0) * 1e3)
    print(
        json.dumps(
            {
                "lerobot_chunk_ms": round(statistics.median(times), 1),
                "params": params,
                "actions_shape": list(actions.shape),
                "torch": torch.__version__,
            }
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
