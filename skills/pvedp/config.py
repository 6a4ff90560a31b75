"""PVEDPConfig: every size and switch of a PVE-DP policy, and its named presets.

``fe_ema`` and ``quat`` both off is plain Diffusion Policy from the same code (the baseline).
Presets: ``paper`` (3 cameras, full 240x320 frames, ResNet18, U-Net dims 256/512/1024: the
paper's ~101.7 M parameters), ``cpu-small`` (one small camera, reduced ResNet, one observation
step: trains on 2 CPU cores in well under an hour) and ``tiny`` (unit tests).
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from hardware.interface import CAMERA_NAMES, RobotDims

CONFIG_VERSION = 1


class EncoderConfig(BaseModel):
    """The per-camera image encoder: a ResNet (GroupNorm), optional FE-EMA, spatial softmax."""

    model_config = ConfigDict(extra="forbid")

    widths: tuple[int, int, int, int] = (64, 128, 256, 512)
    """Channels of the four ResNet stages; (64, 128, 256, 512) is torchvision's resnet18."""
    blocks: tuple[int, int, int, int] = (2, 2, 2, 2)
    """BasicBlocks per stage; (2, 2, 2, 2) is resnet18."""
    stem_width: int = 64
    stem_pool: bool = True
    """The stem's 3x3 max-pool (resnet18 has it). Off halves the total stride to 16, so a small
    image keeps a usable feature map for the keypoints (72x96 -> 5x6 instead of 3x3)."""
    gn_group_size: int = 16
    """GroupNorm replaces BatchNorm with channels // gn_group_size groups (Diffusion Policy's choice)."""
    num_keypoints: int = 32
    """Spatial-softmax keypoints; each gives (x, y)."""
    feature_dim: int = 64
    """Per-camera feature vector after the keypoint projection."""
    ema_groups: int = 32
    """EMA attention's group factor (channels are split into this many groups)."""
    separate_per_camera: bool = True
    """One encoder per camera (LeRobot's 102.5 M configuration) or one shared."""

    @property
    def is_torchvision_resnet18(self) -> bool:
        return (
            self.widths == (64, 128, 256, 512)
            and self.blocks == (2, 2, 2, 2)
            and self.stem_width == 64
            and self.stem_pool
        )


class UNetConfig(BaseModel):
    """The FiLM-conditioned 1-D U-Net over the action chunk."""

    model_config = ConfigDict(extra="forbid")

    down_dims: tuple[int, ...] = (256, 512, 1024)
    kernel_size: int = 5
    n_groups: int = 8
    step_embed_dim: int = 128


class DiffusionConfig(BaseModel):
    """DDPM training and DDIM sampling."""

    model_config = ConfigDict(extra="forbid")

    num_train_timesteps: int = 100
    beta_schedule: Literal["squaredcos_cap_v2"] = "squaredcos_cap_v2"
    prediction_type: Literal["epsilon"] = "epsilon"
    clip_sample: bool = True
    clip_sample_range: float = 1.0
    num_inference_steps: int = 10


class TrainConfig(BaseModel):
    """Optimiser and loop settings (the CLI may override ``steps``)."""

    model_config = ConfigDict(extra="forbid")

    steps: int = 20000
    batch_size: int = 64
    lr: float = 1e-4
    weight_decay: float = 1e-6
    betas: tuple[float, float] = (0.95, 0.999)
    warmup_steps: int = 500
    grad_clip: float = 10.0
    ema_decay: float = 0.995
    """Upper bound of the weight-EMA decay (it warms up from 0)."""
    checkpoint_every: int = 2000
    log_every: int = 50
    shift_px: int = Field(default=0, ge=0)
    """Random-shift augmentation (DrQ's): every training image is edge-padded by this many pixels
    and cropped back to its size at a random offset, so the policy does not learn the exact pixel
    position of an object. 0 is off."""
    aux_weight: float = Field(default=1.0, ge=0.0)
    """Weight of the auxiliary object-position loss (``PVEDPConfig.aux_objects``) beside the
    denoising loss; both are MSEs of [-1, 1]-normalised quantities."""
    precision: Literal["fp32", "bf16"] = "fp32"
    """``bf16``: the loss under ``torch.autocast`` (bf16 matrix units: AMX on this CPU) with
    channels-last convolutions; weights, optimiser and EMA stay fp32. ``benchmarks/train_throughput.py``
    measures what it buys (most at ResNet18 sizes, little for the tiny CPU presets)."""


class PVEDPConfig(BaseModel):
    """A whole PVE-DP policy: observation layout, model sizes, diffusion, training."""

    model_config = ConfigDict(extra="forbid")

    version: int = CONFIG_VERSION
    name: str = "custom"
    robot: RobotDims = Field(default_factory=RobotDims)
    """The robot's sizes (``RobotSpec.dims()``, RoboMatch by default): proprioception is its joints
    then (with ``quat``) each arm's quaternion, an action its joint targets then its base command."""
    cameras: tuple[str, ...] = CAMERA_NAMES
    image_size: tuple[int, int] = (240, 320)
    """(H, W) the frames are resized to before the encoder (after the camera's crop, if any)."""
    crops: dict[str, tuple[float, float, float, float]] = Field(default_factory=dict)
    """Per camera, the region the policy looks at: (top, left, bottom, right) as fractions of the
    frame. A workspace crop of ``cam_high`` makes a 4 cm cube several pixels wide at a small
    input size instead of under two."""
    n_obs_steps: int = 2
    horizon: int = 16
    n_action_steps: int = 8
    fe_ema: bool = True
    quat: bool = True
    """Append every arm's end-effector IMU quaternion (4 numbers each: 8 on RoboMatch) to qpos in the
    proprioception."""
    hidden_state: tuple[int, ...] = ()
    """Proprioception entries the network never sees (zeroed after normalisation, in training and
    at run time), e.g. the grippers' measured openings (``RobotSpec.gripper_indices``). A BC policy
    that sees its own gripper closing copies that as its phase signal: one spurious start of a close
    becomes a whole grasp in the air (measured on grasp_cube: with the right gripper's reading held
    at "open" the same policy descends to the cube instead)."""
    aux_objects: tuple[str, ...] = ()
    """Training-time auxiliary targets: each named object's position (m), recorded in simulated
    episodes (``/sim/object_poses``), regressed linearly from the camera features of the newest
    observation step. The denoising loss alone lets a small encoder ignore where the object is
    (measured on grasp_cube: the policy drifted 6-20 cm off the cube on the way down); this loss
    makes the features carry it. Only training needs the poses: at run time the head is unused."""
    encoder: EncoderConfig = Field(default_factory=EncoderConfig)
    unet: UNetConfig = Field(default_factory=UNetConfig)
    diffusion: DiffusionConfig = Field(default_factory=DiffusionConfig)
    train: TrainConfig = Field(default_factory=TrainConfig)

    @model_validator(mode="after")
    def _check(self) -> PVEDPConfig:
        if self.version != CONFIG_VERSION:
            raise ValueError(f"PVEDPConfig version {self.version} is not supported (this code reads {CONFIG_VERSION})")
        if not self.cameras:
            raise ValueError("a PVE-DP policy needs at least one camera")
        factor = 2 ** (len(self.unet.down_dims) - 1)
        if self.horizon % factor:
            raise ValueError(
                f"horizon {self.horizon} must be a multiple of {factor} for a U-Net with {len(self.unet.down_dims)} levels"
            )
        if self.n_obs_steps < 1:
            raise ValueError("n_obs_steps must be >= 1")
        if self.n_obs_steps - 1 + self.n_action_steps > self.horizon:
            raise ValueError(
                f"n_obs_steps - 1 + n_action_steps = {self.n_obs_steps - 1 + self.n_action_steps} "
                f"exceeds horizon {self.horizon}"
            )
        for cam, (top, left, bottom, right) in self.crops.items():
            if cam not in self.cameras:
                raise ValueError(f"crop for camera {cam!r}, which is not one of the policy's cameras {self.cameras}")
            if not (0.0 <= top < bottom <= 1.0 and 0.0 <= left < right <= 1.0):
                raise ValueError(
                    f"crop {cam}: (top, left, bottom, right) must be fractions with top < bottom and left < right, "
                    f"got {(top, left, bottom, right)}"
                )
        bad = [i for i in self.hidden_state if not 0 <= i < self.state_dim]
        if bad:
            raise ValueError(f"hidden_state indices {bad} are outside the proprioception (0..{self.state_dim - 1})")
        if self.diffusion.num_inference_steps > self.diffusion.num_train_timesteps:
            raise ValueError("num_inference_steps cannot exceed num_train_timesteps")
        return self

    @property
    def state_dim(self) -> int:
        return self.robot.state_dim(self.quat)

    @property
    def action_dim(self) -> int:
        return self.robot.action_dim

    @property
    def obs_feature_dim(self) -> int:
        """Conditioning per observation step: state plus every camera's feature vector."""
        return self.state_dim + len(self.cameras) * self.encoder.feature_dim

    @property
    def aux_dim(self) -> int:
        """Auxiliary targets: x, y, z of each of ``aux_objects``."""
        return 3 * len(self.aux_objects)

    @property
    def global_cond_dim(self) -> int:
        return self.n_obs_steps * self.obs_feature_dim


def _paper() -> PVEDPConfig:
    return PVEDPConfig(name="paper")


def _cpu_small() -> PVEDPConfig:
    return PVEDPConfig(
        name="cpu-small",
        cameras=("cam_high",),
        image_size=(72, 96),
        n_obs_steps=1,
        horizon=16,
        n_action_steps=8,
        encoder=EncoderConfig(
            widths=(16, 32, 64, 128),
            blocks=(1, 1, 1, 1),
            stem_width=16,
            stem_pool=False,
            gn_group_size=8,
            num_keypoints=32,
            feature_dim=64,
            ema_groups=8,
        ),
        unet=UNetConfig(down_dims=(64, 128, 256), kernel_size=5, n_groups=8, step_embed_dim=64),
        train=TrainConfig(
            steps=4000, batch_size=32, lr=3e-4, warmup_steps=200, ema_decay=0.99, checkpoint_every=500, log_every=25
        ),
    )


CAM_HIGH_TABLE = (0.1667, 0.175, 0.6333, 0.825)
"""The table and both arms' workspace in ``cam_high`` (the robot parked at a table, as in the
ALOHA tasks): the middle 47% of the rows and 65% of the columns."""


def _cpu_crop() -> PVEDPConfig:
    """cpu-small's networks on a workspace crop of cam_high plus the working arm's wrist camera."""
    base = _cpu_small()
    return base.model_copy(
        update={
            "name": "cpu-crop",
            "cameras": ("cam_high", "cam_right_wrist"),
            "image_size": (64, 96),
            "crops": {"cam_high": CAM_HIGH_TABLE},
            "train": base.train.model_copy(update={"steps": 8000, "checkpoint_every": 250}),
        }
    )


def _tiny() -> PVEDPConfig:
    return PVEDPConfig(
        name="tiny",
        cameras=("cam_high",),
        image_size=(32, 32),
        n_obs_steps=2,
        horizon=8,
        n_action_steps=4,
        encoder=EncoderConfig(
            widths=(8, 16, 16, 32),
            blocks=(1, 1, 1, 1),
            stem_width=8,
            gn_group_size=4,
            num_keypoints=8,
            feature_dim=16,
            ema_groups=4,
        ),
        unet=UNetConfig(down_dims=(128, 256), kernel_size=3, n_groups=8, step_embed_dim=32),
        train=TrainConfig(
            steps=1000, batch_size=32, lr=2e-3, warmup_steps=10, ema_decay=0.9, checkpoint_every=500, log_every=10
        ),
    )


PRESETS = {"paper": _paper, "cpu-small": _cpu_small, "cpu-crop": _cpu_crop, "tiny": _tiny}


def preset(name: str) -> PVEDPConfig:
    """A fresh copy of a named preset (``paper``, ``cpu-small``, ``cpu-crop``, ``tiny``)."""
    if name not in PRESETS:
        raise ValueError(f"unknown PVE-DP preset {name!r}; choose one of {sorted(PRESETS)}")
    return PRESETS[name]()
