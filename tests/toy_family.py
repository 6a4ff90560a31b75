"""A toy policy family registered through the public registry (``skills.families``): a linear map
from proprioception to the next action, trained by a few Adam steps. It shows (and tests) that a
new family needs its own three functions and one registration, nothing else in the repository."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict
from safetensors.torch import load_file, save_file

from hardware.interface import Action, Observation
from skills.base import NoArgs, Policy, Skill, SkillSpec
from skills.checkers import SimStageChecker
from skills.families import PolicyFamily

FAMILY = PolicyFamily(
    name="toy-linear",
    description="a linear proprioception -> action map (test family)",
    presets=("small",),
    configure="toy_family:configure",
    train="toy_family:train",
    load="toy_family:load",
)


class ToyTrain(BaseModel):
    model_config = ConfigDict(extra="forbid")
    steps: int = 30
    lr: float = 1e-2


class ToyConfig(BaseModel):
    """What the shared data path reads from any family's config, and the toy's own settings."""

    model_config = ConfigDict(extra="forbid")
    name: str = "small"
    cameras: tuple[str, ...] = ("cam_high",)
    image_size: tuple[int, int] = (8, 8)
    crops: dict[str, tuple[float, float, float, float]] = {}
    quat: bool = False
    n_obs_steps: int = 1
    horizon: int = 2
    train: ToyTrain = ToyTrain()


def configure(name: str, overrides: dict[str, Any] | None = None) -> ToyConfig:
    if overrides:
        raise ValueError(f"the toy family takes no settings, got {sorted(overrides)}")
    return ToyConfig(name=name)


@dataclass
class ToyResult:
    steps: int
    first_loss: float
    final_loss: float
    seconds: float


def train(
    config: ToyConfig, dataset: Any, out_dir: Path, *, steps: int | None = None, seed: int = 0, **_: Any
) -> ToyResult:
    """Least squares by Adam on (state, first action of the window), raw units."""
    t0 = time.perf_counter()
    torch.manual_seed(seed)
    x = torch.from_numpy(dataset.state.astype(np.float32))
    y = torch.from_numpy(dataset.action.astype(np.float32))
    layer = torch.nn.Linear(x.shape[1], y.shape[1])
    opt = torch.optim.Adam(layer.parameters(), lr=config.train.lr)
    losses = []
    for _step in range(int(steps or config.train.steps)):
        loss = torch.nn.functional.mse_loss(layer(x), y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    save_file({k: v.detach().contiguous() for k, v in layer.state_dict().items()}, str(out / "toy.safetensors"))
    (out / "toy.json").write_text(json.dumps({"config": config.model_dump(mode="json")}))
    return ToyResult(len(losses), losses[0], losses[-1], time.perf_counter() - t0)


class ToyPolicy(Policy):
    def __init__(self, weights: dict[str, torch.Tensor]) -> None:
        self.weights = weights

    def reset(self, args: BaseModel) -> None:
        pass

    def act(self, obs: Observation) -> Action:
        w, b = self.weights["weight"].double().numpy(), self.weights["bias"].double().numpy()
        return Action.from_vector(w @ obs.qpos + b)

    def fresh(self) -> ToyPolicy:
        return ToyPolicy(self.weights)


def load(directory: Path, **options: Any) -> Skill:
    meta = json.loads((Path(directory) / "skill.json").read_text())
    spec = SkillSpec(name=meta["name"], description=meta["description"], args=NoArgs, subtask=meta["subtask"])
    weights = load_file(str(Path(directory) / "toy.safetensors"))
    return Skill(spec, ToyPolicy(weights), SimStageChecker(meta["subtask"] or meta["name"]), meta={"options": options})
