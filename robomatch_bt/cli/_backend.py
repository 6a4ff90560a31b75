"""``--backend``: the inference engine of learned PVE-DP policies, shared by every command that
runs them (``run``, ``run-tree``, ``eval``)."""

from __future__ import annotations

import argparse


def add_backend_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--backend",
        choices=("eager", "openvino", "compile"),
        default=None,
        help="inference engine of learned policies: eager torch, OpenVINO (compiled for this CPU, bf16 where it "
        "has AMX) or torch.compile (default: each skill's skill.json, else eager; falls back to eager with a "
        "warning when the engine is missing)",
    )
