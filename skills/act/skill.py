"""A trained ACT skill directory <-> a ``Skill`` (spec + policy + checker).

Layout::

    <skill>/skill.json          {"kind": "act", "format_version": 1, "name", "description",
                                 "subtask", "task", "arms", "timeout_s", "checker": "learned" | "sim",
                                 optional inference settings "temporal_ensemble", "ensemble_m",
                                 "n_action_steps"}
    <skill>/model.safetensors   weights                      } skills.act.checkpoint
    <skill>/checkpoint.json     config, stats, data          }
    <skill>/checker/            optional learned success checker (skills.learned_checker)
    <skill>/loss.csv, loss.png  the training curve; train_state.* only while training may resume

``SkillLibrary.from_directory`` finds ``skill.json`` and calls ``load_skill`` through the "act"
policy family (``skills.families``); the skill's declared ``arms`` is what the executive lets it
command, as for every skill.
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
    num_threads: int | None = None,
    temporal_ensemble: bool | None = None,
    ensemble_m: float | None = None,
    n_action_steps: int | None = None,
    background: bool = False,
    backend: str | None = None,
    seed: int = 0,
    realtime: bool = False,
) -> Skill:
    """Load a trained ACT skill directory (the ``act`` loader of ``SkillLibrary``).

    The inference settings default to the skill.json's, else the trained config's. The options
    every loader is offered (``robomatch eval`` and ``--backend`` pass them to any family) are
    taken too: ACT runs on eager torch only, so another ``backend`` falls back to eager with a
    warning (as PVE-DP does when an engine is missing); it does not prefetch (with temporal
    ensembling every step needs the newest observation), so ``background`` is ignored with a
    warning and ``realtime`` (never block a wall-clock step) cannot be kept: it is logged;
    ``seed`` has no effect (inference is deterministic: z = 0)."""
    if backend not in (None, "eager"):
        log.warning("ACT skill %s: backend %r is not available for ACT; using eager torch", directory, backend)
    if background:
        log.warning("ACT skill %s: no background prefetching for ACT; computing chunks in act()", directory)
    if realtime:
        log.info("ACT skill %s: chunks are computed in act(), so a slow one delays its control step", directory)
    del seed
    from skills.act.checkpoint import load_checkpoint
    from skills.act.policy import ACTPolicy

    directory = Path(directory)
    meta = read_skill_json(directory, kind="act")
    ckpt = load_checkpoint(directory, device=device)
    policy = ACTPolicy(
        ckpt.model,
        ckpt.normalizer,
        device=device,
        num_threads=num_threads,
        temporal_ensemble=meta.get("temporal_ensemble") if temporal_ensemble is None else temporal_ensemble,
        ensemble_m=meta.get("ensemble_m") if ensemble_m is None else ensemble_m,
        n_action_steps=meta.get("n_action_steps") if n_action_steps is None else n_action_steps,
    )
    return skill_from_json(directory, meta, policy, ckpt.extra)
