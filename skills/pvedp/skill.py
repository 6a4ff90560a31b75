"""A trained PVE-DP skill directory <-> a ``Skill`` (spec + policy + checker).

Layout::

    <skill>/skill.json          {"kind": "pvedp", "format_version": 1, "name", "description",
                                 "subtask", "task", "arms", "timeout_s", "checker": "learned" | "sim",
                                 optional inference settings "backend", "n_action_steps",
                                 "num_inference_steps" (DDIM steps), "noise_scale" (DDIM's
                                 starting noise, 0..1), chosen by measurement}
    <skill>/model.safetensors   EMA weights          } skills.pvedp.checkpoint
    <skill>/checkpoint.json     config, stats, data  }
    <skill>/checker/            optional learned success checker (skills.learned_checker)
    <skill>/loss.csv, loss.png  the training curve; train_state.* only while training may resume

``SkillLibrary.from_directory`` finds ``skill.json`` and calls ``load_skill`` through the
"pvedp" policy family (``skills.families``); ``skills.library.write_skill_json`` writes it.
"""

from __future__ import annotations

import logging
from pathlib import Path

from skills.base import Skill
from skills.library import read_skill_json, skill_from_json

log = logging.getLogger(__name__)


def load_skill(
    directory: Path,
    *,
    device: str = "cpu",
    background: bool = False,
    num_threads: int | None = None,
    compile: bool = False,
    seed: int = 0,
    backend: str | None = None,
    precision: str = "auto",
    realtime: bool = False,
) -> Skill:
    """Load a trained PVE-DP skill directory (the ``pvedp`` loader of ``SkillLibrary``).

    ``backend`` picks the inference engine (``eager``, ``openvino``, ``compile``; default: the
    skill.json's ``backend``, else eager). ``realtime``: the robot runs on the wall clock, so the
    policy never blocks a control step (``PVEDPPolicy(never_wait=True)``: chunks are computed in
    the background and a step with none ready holds the last command)."""
    from skills.pvedp.checkpoint import load_checkpoint
    from skills.pvedp.policy import PVEDPPolicy

    directory = Path(directory)
    meta = read_skill_json(directory, kind="pvedp")
    ckpt = load_checkpoint(directory, device=device)
    policy = PVEDPPolicy(
        ckpt.model,
        ckpt.normalizer,
        device=device,
        background=background,
        never_wait=realtime,
        num_threads=num_threads,
        compile=compile,
        backend=backend or str(meta.get("backend", "eager")),
        num_inference_steps=meta.get("num_inference_steps"),
        n_action_steps=meta.get("n_action_steps"),
        noise_scale=float(meta.get("noise_scale", 1.0)),
        precision=precision,
        seed=seed,
    )
    return skill_from_json(directory, meta, policy, ckpt.extra)
