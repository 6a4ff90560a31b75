"""Policy families: how each kind of learned policy is configured, trained and loaded.

A family (PVE-DP today; ACT, a user's own) registers once, here or from a plugin, with
``register_family``; ``robomatch train --policy NAME`` trains through it and every trained skill
directory whose ``skill.json`` has ``"kind": NAME`` loads through it (``SkillLibrary``).
Importing this module pulls in neither torch nor a simulator: the family's functions are named
as ``"module:function"`` and imported on first use.

What a family's functions receive and return:

- ``configure(preset, overrides) -> config``: a pydantic model with at least ``name``,
  ``cameras``, ``image_size`` (H, W), ``crops``, ``quat``, ``n_obs_steps``, ``horizon`` and
  ``train.steps`` (the shared data path reads those); ``overrides`` holds only the keys the user
  set (``cameras``, ``fe_ema``, ``quat``, ``batch_size``, ``precision``, ``shift_px``, and
  ``robot``: a ``hardware.interface.RobotDims`` for a robot other than RoboMatch) and a key the
  family does not take is a ``ValueError`` naming it.
- ``train(config, dataset, out_dir, *, steps, seed, resume, device, fingerprint, progress,
  extra, init) -> result`` with ``steps``, ``first_loss``, ``final_loss``, ``seconds``; it writes
  the weights into ``out_dir`` (the trainer of ``skills.pvedp.train`` is the model to follow).
- ``load(directory, **options) -> Skill``: the loader (options such as ``device``, ``seed``,
  ``backend``, ``realtime`` — the robot runs on the wall clock, never block a control step; an
  option it does not know is a ``TypeError``).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class PolicyFamily:
    """One learned-policy family: its name (the ``kind`` in ``skill.json``) and three functions."""

    name: str
    description: str
    presets: tuple[str, ...]
    """Preset names ``configure`` accepts; the first is the default."""
    configure: str
    train: str
    load: str
    """Each ``"module:function"`` (see the module docstring for their signatures)."""

    def function(self, role: str) -> Callable[..., Any]:
        """Import and return the family's ``configure``, ``train`` or ``load`` function."""
        target = getattr(self, role)
        module, _, func = target.partition(":")
        try:
            return getattr(importlib.import_module(module), func)  # type: ignore[no-any-return]
        except (ImportError, AttributeError) as exc:
            raise ImportError(f"policy family {self.name!r}: cannot import its {role} {target!r} ({exc})") from exc


_FAMILIES: dict[str, PolicyFamily] = {}


def register_family(family: PolicyFamily, replace: bool = False) -> None:
    """Make ``family`` known to ``robomatch train --policy`` and to skill-directory loading."""
    if family.name in _FAMILIES and not replace and _FAMILIES[family.name] != family:
        raise ValueError(f"policy family {family.name!r} is already registered (pass replace=True)")
    if not family.presets:
        raise ValueError(f"policy family {family.name!r} needs at least one preset")
    _FAMILIES[family.name] = family


def unregister_family(name: str) -> None:
    """Forget a family (tests and plugins that clean up after themselves)."""
    _FAMILIES.pop(name, None)


def family_names() -> list[str]:
    return sorted(_FAMILIES)


def get_family(name: str) -> PolicyFamily:
    """The registered family ``name``; an unknown one is a ``ValueError`` listing the known."""
    try:
        return _FAMILIES[name]
    except KeyError:
        raise ValueError(f"unknown policy family {name!r}; registered: {', '.join(family_names())}") from None


register_family(
    PolicyFamily(
        name="pvedp",
        description="PVE-DP: diffusion policy with wavelet-enhanced vision and end-effector quaternions",
        presets=("cpu-small", "cpu-crop", "paper", "tiny"),
        configure="skills.pvedp.family:configure",
        train="skills.pvedp.train:train",
        load="skills.pvedp.skill:load_skill",
    )
)
register_family(
    PolicyFamily(
        name="act",
        description="ACT: action chunking with transformers (CVAE, ResNet tokens, temporal ensembling)",
        presets=("cpu-small", "cpu-crop", "paper", "tiny"),
        configure="skills.act.family:configure",
        train="skills.act.train:train",
        load="skills.act.skill:load_skill",
    )
)
