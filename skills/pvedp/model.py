"""PVEDPModel: per-camera encoders + rich proprioception -> condition -> U-Net denoiser.

Conditioning for each observation step = concat(state, camera features); the U-Net receives
the steps flattened. Frames are encoded independently, so a policy can cache each frame's
features and encode only the newest frame per chunk (``encode_frames``).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from skills.pvedp.config import PVEDPConfig
from skills.pvedp.encoder import ImageEncoder
from skills.pvedp.scheduler import DiffusionSchedule
from skills.pvedp.unet import ConditionalUNet1D


def images_to_tensor(images: Tensor) -> Tensor:
    """(..., H, W, 3) uint8 -> (..., 3, H, W) float in [0, 255]."""
    return images.movedim(-1, -3).float()


class PVEDPModel(nn.Module):
    """The whole PVE-DP network; normalisation lives outside it (``MinMaxNormalizer``)."""

    state_seen: Tensor
    """(S,) 1 for the proprioception entries the network sees, 0 for the config's ``hidden_state``."""

    def __init__(self, cfg: PVEDPConfig) -> None:
        super().__init__()
        self.cfg = cfg
        n_enc = len(cfg.cameras) if cfg.encoder.separate_per_camera else 1
        self.encoders = nn.ModuleList(ImageEncoder(cfg.encoder, cfg.image_size, cfg.fe_ema) for _ in range(n_enc))
        self.unet = ConditionalUNet1D(cfg.action_dim, cfg.global_cond_dim, cfg.unet)
        self.schedule = DiffusionSchedule(cfg.diffusion)
        # Training only: the objects' positions from the newest frame's features (cfg.aux_objects).
        self.aux_head = nn.Linear(len(cfg.cameras) * cfg.encoder.feature_dim, cfg.aux_dim) if cfg.aux_dim else None
        seen = torch.ones(cfg.state_dim)
        seen[list(cfg.hidden_state)] = 0.0
        # Not persistent: derived from the config, so weights saved before it existed still load.
        self.register_buffer("state_seen", seen, persistent=False)

    def encode_frames(self, images: Tensor) -> Tensor:
        """(N, n_cams, 3, H, W) float [0, 255] -> (N, n_cams * feature_dim)."""
        n_cams = images.shape[1]
        if n_cams != len(self.cfg.cameras):
            raise ValueError(f"expected {len(self.cfg.cameras)} cameras {self.cfg.cameras}, got {n_cams}")
        if len(self.encoders) == 1:
            feats = self.encoders[0](images.flatten(0, 1)).view(images.shape[0], -1)
        else:
            feats = torch.cat([enc(images[:, i]) for i, enc in enumerate(self.encoders)], dim=-1)
        return feats

    def global_cond(self, state: Tensor, frame_features: Tensor) -> Tensor:
        """state (B, n_obs, S), frame_features (B, n_obs, n_cams * F) -> (B, n_obs * (S + n_cams * F)).

        The config's ``hidden_state`` entries are zeroed here, the one place training, sampling and
        the exported engines all pass through."""
        return torch.cat([state * self.state_seen, frame_features], dim=-1).flatten(1)

    def frame_features(self, images: Tensor) -> Tensor:
        """images (B, n_obs, n_cams, 3, H, W) float [0, 255] -> (B, n_obs, n_cams * F)."""
        b, n = images.shape[:2]
        return self.encode_frames(images.flatten(0, 1)).view(b, n, -1)

    def condition(self, state: Tensor, images: Tensor) -> Tensor:
        """state (B, n_obs, S) normalised; images (B, n_obs, n_cams, 3, H, W) float [0, 255]."""
        return self.global_cond(state, self.frame_features(images))

    def aux_predict(self, frame_features: Tensor) -> Tensor:
        """frame_features (B, n_obs, n_cams * F) -> (B, aux_dim) normalised object positions at the newest step."""
        if self.aux_head is None:
            raise ValueError("this model has no auxiliary head (its config names no aux_objects)")
        out: Tensor = self.aux_head(frame_features[:, -1])
        return out

    def forward(self, noisy_actions: Tensor, timestep: Tensor, global_cond: Tensor) -> Tensor:
        """Predicted noise for a noisy normalised chunk (B, horizon, action_dim)."""
        out: Tensor = self.unet(noisy_actions, timestep, global_cond)
        return out

    def compute_loss(
        self, state: Tensor, images: Tensor, actions: Tensor, generator: torch.Generator | None = None
    ) -> Tensor:
        """DDPM epsilon-prediction loss E||eps - eps_theta(P, V, A_t, t)||^2 on one batch."""
        cond = self.condition(state, images)
        b = actions.shape[0]
        noise = torch.randn(actions.shape, generator=generator, device=actions.device, dtype=actions.dtype)
        t = torch.randint(0, self.schedule.num_train_timesteps, (b,), generator=generator, device=actions.device)
        noisy = self.schedule.add_noise(actions, noise, t)
        return F.mse_loss(self(noisy, t, cond), noise)

    def sample(self, global_cond: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """DDIM-sample a normalised action chunk (B, horizon, action_dim)."""
        b = global_cond.shape[0]
        shape = (b, self.cfg.horizon, self.cfg.action_dim)
        noise = torch.randn(shape, generator=generator, device=global_cond.device, dtype=global_cond.dtype)
        return self.schedule.sample(lambda x, t: self(x, t, global_cond), noise)


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())
