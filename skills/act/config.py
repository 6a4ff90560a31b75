"""ACTConfig: every size and switch of an ACT policy, and its named presets.

Presets: ``paper`` (ACT's published sizes: 3 cameras, ResNet18, d_model 512, 4 encoder and 7
decoder layers, chunk 100, KL weight 10), ``cpu-small`` (one ``cam_high`` image of 72x96, a
narrow trunk, d_model 128, 2 + 2 layers: trains several steps/s on 2 CPU cores) and ``tiny``
(unit tests). Unlike the original ACT, the trunk is randomly initialised with GroupNorm (no
ImageNet weights are available offline; PVE-DP's trunk is the same), so ``paper`` needs more
steps than the authors' fine-tuned ResNet.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from hardware.interface import CAMERA_NAMES, RobotDims
from skills.pvedp.config import CAM_HIGH_TABLE, EncoderConfig

CONFIG_VERSION = 1


class BackboneConfig(BaseModel):
    """The per-camera ResNet trunk (``skills.pvedp.encoder.resnet_trunk``), shared by all cameras."""

    model_config = ConfigDict(extra="forbid")

    widths: tuple[int, int, int, int] = (64, 128, 256, 512)
    blocks: tuple[int, int, int, int] = (2, 2, 2, 2)
    stem_width: int = 64
    stem_pool: bool = True
    """The stem's max-pool; off keeps a 16x smaller (not 32x) feature map: more image tokens."""
    gn_group_size: int = 16

    def encoder_config(self) -> EncoderConfig:
        """The PVE-DP encoder config whose ``resnet_trunk`` is this backbone."""
        return EncoderConfig(
            widths=self.widths,
            blocks=self.blocks,
            stem_width=self.stem_width,
            stem_pool=self.stem_pool,
            gn_group_size=self.gn_group_size,
        )


class TransformerConfig(BaseModel):
    """Sizes of the CVAE encoder, the observation encoder and the action decoder."""

    model_config = ConfigDict(extra="forbid")

    d_model: int = 512
    n_heads: int = 8
    dim_feedforward: int = 3200
    dropout: float = Field(default=0.1, ge=0.0, lt=1.0)
    enc_layers: int = Field(default=4, ge=1)
    dec_layers: int = Field(default=7, ge=1)
    vae_enc_layers: int = Field(default=4, ge=1)
    latent_dim: int = Field(default=32, ge=1)


class TrainConfig(BaseModel):
    """Optimiser and loop settings (the CLI may override ``steps``, ``batch_size``, ``shift_px``)."""

    model_config = ConfigDict(extra="forbid")

    steps: int = 20000
    batch_size: int = 8
    lr: float = 1e-5
    weight_decay: float = 1e-4
    warmup_steps: int = 0
    cosine: bool = False
    """Cosine decay to 0 after the warm-up (off: constant, as in the paper)."""
    grad_clip: float = 10.0
    kl_weight: float = Field(default=10.0, ge=0.0)
    checkpoint_every: int = 2000
    log_every: int = 50
    shift_px: int = Field(default=0, ge=0)
    """Random-shift image augmentation (``skills.pvedp.train.random_shift``); 0 is off."""
    precision: Literal["fp32", "bf16"] = "fp32"


class ACTConfig(BaseModel):
    """A whole ACT policy: observation layout, network sizes, inference mode, training."""

    model_config = ConfigDict(extra="forbid")

    version: int = CONFIG_VERSION
    name: str = "custom"
    robot: RobotDims = Field(default_factory=RobotDims)
    """The robot's sizes (``RobotSpec.dims()``, RoboMatch by default): the state and action layout."""
    cameras: tuple[str, ...] = CAMERA_NAMES
    image_size: tuple[int, int] = (240, 320)
    """(H, W) after the camera's crop (``skills.data.prepare_frame``)."""
    crops: dict[str, tuple[float, float, float, float]] = Field(default_factory=dict)
    quat: bool = False
    """Append the end-effector quaternions to qpos (ACT itself reads qpos only)."""
    hidden_state: tuple[int, ...] = ()
    """Proprioception entries the network never sees (zeroed; PVE-DP's ``hidden_state``), e.g. the
    grippers' measured openings, which behaviour cloning otherwise copies as its phase signal."""
    chunk_size: int = Field(default=100, ge=1)
    """Actions predicted per query (the decoder's learned queries); the dataset's ``horizon``."""
    temporal_ensemble: bool = True
    """Inference default: query every step and average the overlapping chunks with weights
    exp(-m i), i = 0 the oldest (the paper); off: execute ``n_action_steps`` of each chunk."""
    ensemble_m: float = Field(default=0.01, ge=0.0)
    n_action_steps: int = Field(default=100, ge=1)
    backbone: BackboneConfig = Field(default_factory=BackboneConfig)
    transformer: TransformerConfig = Field(default_factory=TransformerConfig)
    train: TrainConfig = Field(default_factory=TrainConfig)

    @model_validator(mode="after")
    def _check(self) -> ACTConfig:
        if self.version != CONFIG_VERSION:
            raise ValueError(f"ACTConfig version {self.version} is not supported (this code reads {CONFIG_VERSION})")
        if not self.cameras:
            raise ValueError("an ACT policy needs at least one camera")
        if self.n_action_steps > self.chunk_size:
            raise ValueError(f"n_action_steps {self.n_action_steps} exceeds chunk_size {self.chunk_size}")
        if self.transformer.d_model % self.transformer.n_heads:
            raise ValueError(
                f"d_model {self.transformer.d_model} must be a multiple of n_heads {self.transformer.n_heads}"
            )
        if self.transformer.d_model % 4:
            raise ValueError("d_model must be a multiple of 4 (2-D sinusoidal position embeddings)")
        bad = [i for i in self.hidden_state if not 0 <= i < self.state_dim]
        if bad:
            raise ValueError(f"hidden_state indices {bad} are outside the proprioception (0..{self.state_dim - 1})")
        for cam, (top, left, bottom, right) in self.crops.items():
            if cam not in self.cameras:
                raise ValueError(f"crop for camera {cam!r}, which is not one of the policy's cameras {self.cameras}")
            if not (0.0 <= top < bottom <= 1.0 and 0.0 <= left < right <= 1.0):
                raise ValueError(
                    f"crop {cam}: (top, left, bottom, right) must be fractions, got {(top, left, bottom, right)}"
                )
        return self

    @property
    def n_obs_steps(self) -> int:
        """ACT conditions on the current observation only."""
        return 1

    @property
    def horizon(self) -> int:
        """What the shared data path calls the chunk (``skills.data.WindowDataset``)."""
        return self.chunk_size

    @property
    def state_dim(self) -> int:
        return self.robot.state_dim(self.quat)

    @property
    def action_dim(self) -> int:
        return self.robot.action_dim


def _paper() -> ACTConfig:
    return ACTConfig(name="paper")


def _cpu_small() -> ACTConfig:
    return ACTConfig(
        name="cpu-small",
        cameras=("cam_high",),
        image_size=(72, 96),
        chunk_size=32,
        n_action_steps=16,
        backbone=BackboneConfig(
            widths=(16, 32, 64, 128), blocks=(1, 1, 1, 1), stem_width=16, stem_pool=False, gn_group_size=8
        ),
        transformer=TransformerConfig(
            d_model=128, n_heads=4, dim_feedforward=512, enc_layers=2, dec_layers=2, vae_enc_layers=2, latent_dim=32
        ),
        train=TrainConfig(
            steps=4000, batch_size=16, lr=1e-4, warmup_steps=100, cosine=True, checkpoint_every=500, log_every=25
        ),
    )


def _cpu_crop() -> ACTConfig:
    """cpu-small on the table crop of ``cam_high`` (PVE-DP's ``cpu-crop`` view, one camera)."""
    base = _cpu_small()
    return base.model_copy(update={"name": "cpu-crop", "image_size": (64, 96), "crops": {"cam_high": CAM_HIGH_TABLE}})


def _tiny() -> ACTConfig:
    return ACTConfig(
        name="tiny",
        cameras=("cam_high",),
        image_size=(32, 32),
        chunk_size=8,
        n_action_steps=4,
        backbone=BackboneConfig(
            widths=(8, 16, 16, 32), blocks=(1, 1, 1, 1), stem_width=8, stem_pool=False, gn_group_size=4
        ),
        transformer=TransformerConfig(
            d_model=64,
            n_heads=4,
            dim_feedforward=128,
            dropout=0.1,
            enc_layers=1,
            dec_layers=2,
            vae_enc_layers=1,
            latent_dim=8,
        ),
        train=TrainConfig(steps=300, batch_size=16, lr=1e-3, warmup_steps=10, checkpoint_every=100, log_every=10),
    )


PRESETS = {"cpu-small": _cpu_small, "cpu-crop": _cpu_crop, "paper": _paper, "tiny": _tiny}


def preset(name: str) -> ACTConfig:
    """A fresh copy of a named preset (``cpu-small``, ``cpu-crop``, ``paper``, ``tiny``)."""
    if name not in PRESETS:
        raise ValueError(f"unknown ACT preset {name!r}; choose one of {sorted(PRESETS)}")
    return PRESETS[name]()
