"""Parameter and FLOP counts of DP, DP + FE-EMA and DP + FE-EMA + quat for a preset (the paper's
cost table). FLOPs are counted by ``torch.utils.flop_counter`` (a multiply-add counts as 2) for
one forward pass: encoding one observation (every camera, every observation step) plus one U-Net
evaluation; ``gflops_chunk`` adds the remaining DDIM steps of one action chunk.
"""

from __future__ import annotations

from typing import Any

import torch
from torch.utils.flop_counter import FlopCounterMode

from skills.pvedp.config import PVEDPConfig, preset
from skills.pvedp.model import PVEDPModel, count_parameters

VARIANTS = (("DP", False, False), ("DP + FE-EMA", True, False), ("DP + FE-EMA + quat", True, True))


def forward_flops(cfg: PVEDPConfig) -> tuple[int, int]:
    """(FLOPs of the observation encoding, FLOPs of one U-Net evaluation) for batch 1."""
    with torch.device("meta"):
        model = PVEDPModel(cfg)
        state = torch.zeros(1, cfg.n_obs_steps, cfg.state_dim)
        images = torch.zeros(1, cfg.n_obs_steps, len(cfg.cameras), 3, *cfg.image_size)
        x = torch.zeros(1, cfg.horizon, cfg.action_dim)
        t = torch.zeros(1, dtype=torch.long)
        with FlopCounterMode(display=False) as enc:
            cond = model.condition(state, images)
        with FlopCounterMode(display=False) as den:
            model(x, t, cond)
    return int(enc.get_total_flops()), int(den.get_total_flops())


def cost_table(name: str | PVEDPConfig) -> list[dict[str, Any]]:
    """One row per variant: variant, params, flops / gflops (one forward), gflops_chunk, config knobs."""
    base = preset(name) if isinstance(name, str) else name
    rows = []
    for label, fe, quat in VARIANTS:
        cfg = base.model_copy(update={"fe_ema": fe, "quat": quat})
        with torch.device("meta"):
            params = count_parameters(PVEDPModel(cfg))
        enc, den = forward_flops(cfg)
        steps = cfg.diffusion.num_inference_steps
        rows.append(
            {
                "variant": label,
                "params": params,
                "params_m": round(params / 1e6, 4),
                "flops": enc + den,
                "gflops": round((enc + den) / 1e9, 4),
                "gflops_chunk": round((enc + steps * den) / 1e9, 4),
                "fe_ema": fe,
                "quat": quat,
                "preset": cfg.name,
            }
        )
    return rows
