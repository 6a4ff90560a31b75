"""A trained PVE-DP skill directory <-> a ``Skill`` (spec + policy + checker).

Layout::

    <skill>/skill.json          {"kind": "pvedp", "format_version": 1, "name", "description",
                                 "subtask", "task", "arms", "timeout_s", "checker": "learned" | "sim",
                                 optional inference settings "backend", "n_action_steps",
                                 "num_inference_steps" (DDIM steps), chosen by measurement}
    <skill>/model.safetensors   EMA weights          } skills.pvedp.checkpoint
    <skill>/checkpoint.json     config, stats, data  }
    <skill>/checker/            optional learned success checker (skills.learned_checker)
    <skill>/loss.csv, loss.png  the training curve; train_state.* only while training may resume

``SkillLibrary.from_directory`` finds ``skill.json`` and calls ``load_skill`` through the
loader registered for kind "pvedp".
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

from skills.base import Skill, SkillSpec, SuccessChecker
from skills.checkers import SimStageChecker

log = logging.getLogger(__name__)

SKILL_FORMAT_VERSION = 1
CHECKER_DIR = "checker"


def write_skill_json(
    directory: str | Path,
    name: str,
    *,
    description: str = "",
    subtask: str | None = None,
    task: str | None = None,
    arms: str = "both",
    timeout_s: float = 30.0,
    checker: str = "sim",
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write ``skill.json`` that makes ``directory`` a loadable skill."""
    if checker not in ("learned", "sim"):
        raise ValueError(f"checker must be 'learned' or 'sim', got {checker!r}")
    path = Path(directory) / "skill.json"
    meta = {
        "kind": "pvedp",
        "format_version": SKILL_FORMAT_VERSION,
        "name": name,
        "description": description or f"PVE-DP policy for {subtask or name}",
        "subtask": subtask,
        "task": task,
        "arms": arms,
        "timeout_s": timeout_s,
        "checker": checker,
        **(extra or {}),
    }
    path.write_text(json.dumps(meta, indent=1))
    return path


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
) -> Skill:
    """Load a trained PVE-DP skill directory (the ``pvedp`` loader of ``SkillLibrary``).

    ``backend`` picks the inference engine (``eager``, ``openvino``, ``compile``; default: the
    skill.json's ``backend``, else eager)."""
    from skills.pvedp.checkpoint import load_checkpoint
    from skills.pvedp.policy import PVEDPPolicy

    directory = Path(directory)
    meta_path = directory / "skill.json"
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{meta_path}: not a readable skill file ({exc})") from exc
    if meta.get("kind") != "pvedp":
        raise ValueError(f"{meta_path}: kind {meta.get('kind')!r} is not 'pvedp'")
    if meta.get("format_version") != SKILL_FORMAT_VERSION:
        raise ValueError(f"{meta_path}: format_version {meta.get('format_version')!r}, expected {SKILL_FORMAT_VERSION}")
    ckpt = load_checkpoint(directory, device=device)
    policy = PVEDPPolicy(
        ckpt.model,
        ckpt.normalizer,
        device=device,
        background=background,
        num_threads=num_threads,
        compile=compile,
        backend=backend or str(meta.get("backend", "eager")),
        num_inference_steps=meta.get("num_inference_steps"),
        n_action_steps=meta.get("n_action_steps"),
        precision=precision,
        seed=seed,
    )
    name = str(meta["name"])
    subtask = meta.get("subtask")
    checker: SuccessChecker
    if meta.get("checker") == "learned" and (directory / CHECKER_DIR).is_dir():
        from skills.learned_checker import LearnedChecker

        checker = LearnedChecker.load(directory / CHECKER_DIR)
    else:
        checker = SimStageChecker(subtask or name)
    spec = SkillSpec(
        name=name,
        description=str(meta.get("description", "")),
        arms=meta.get("arms", "both"),
        subtask=subtask,
        task=meta.get("task"),
        timeout_s=float(meta.get("timeout_s", 30.0)),
    )
    return Skill(spec=spec, policy=policy, checker=checker, meta={"directory": str(directory), **meta, **ckpt.extra})
