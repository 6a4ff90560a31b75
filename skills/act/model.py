"""ACTModel: the ACT network (a CVAE over action chunks, conditioned on images and proprioception).

Training (``actions`` given): a CVAE encoder reads [CLS, proprioception, the action chunk] and
its CLS output gives the latent's mean and log-variance; z = mu + sigma * eps. Inference: z = 0
(the prior's mean). Either way the observation encoder reads [latent, proprioception, image
tokens] (each camera's ResNet map, projected to d_model, cameras side by side, with 2-D sine
positions) and the decoder's ``chunk_size`` learned queries attend to it and become the actions.
Inputs and outputs are normalised; normalisation lives outside the network.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from skills.act.config import ACTConfig
from skills.act.positional import sinusoid_1d, sinusoid_2d
from skills.act.transformer import Decoder, Encoder
from skills.pvedp.encoder import feature_map_size, resnet_trunk


class ACTModel(nn.Module):
    """The whole ACT network; ``forward`` returns (actions, mu, logvar), the last two None at inference."""

    image_pos: Tensor
    vae_pos: Tensor
    state_seen: Tensor
    """(S,) 1 for the proprioception entries the network sees, 0 for the config's ``hidden_state``."""

    def __init__(self, cfg: ACTConfig) -> None:
        super().__init__()
        self.cfg = cfg
        t = cfg.transformer
        d = t.d_model
        self.backbone = resnet_trunk(cfg.backbone.encoder_config())
        self.input_proj = nn.Conv2d(cfg.backbone.widths[-1], d, kernel_size=1)
        self.feature_hw = feature_map_size(cfg.image_size, cfg.backbone.stem_pool)
        fh, fw = self.feature_hw
        # Derived from the config, so not stored with the weights.
        self.register_buffer("image_pos", sinusoid_2d(fh, fw * len(cfg.cameras), d)[None], persistent=False)
        seen = torch.ones(cfg.state_dim)
        seen[list(cfg.hidden_state)] = 0.0
        self.register_buffer("state_seen", seen, persistent=False)  # from the config: not with the weights
        self.state_proj = nn.Linear(cfg.state_dim, d)
        self.latent_proj = nn.Linear(t.latent_dim, d)
        self.extra_pos = nn.Embedding(2, d)
        """Learned positions of the latent and proprioception tokens."""
        self.encoder = Encoder(t.enc_layers, d, t.n_heads, t.dim_feedforward, t.dropout)
        self.decoder = Decoder(t.dec_layers, d, t.n_heads, t.dim_feedforward, t.dropout)
        self.queries = nn.Embedding(cfg.chunk_size, d)
        self.action_head = nn.Linear(d, cfg.action_dim)
        # The CVAE encoder (training only).
        self.vae_cls = nn.Embedding(1, d)
        self.vae_state_proj = nn.Linear(cfg.state_dim, d)
        self.vae_action_proj = nn.Linear(cfg.action_dim, d)
        self.register_buffer("vae_pos", sinusoid_1d(2 + cfg.chunk_size, d)[None], persistent=False)
        self.vae_encoder = Encoder(t.vae_enc_layers, d, t.n_heads, t.dim_feedforward, t.dropout)
        self.latent_out = nn.Linear(d, 2 * t.latent_dim)

    def image_tokens(self, images: Tensor) -> Tensor:
        """(B, n_cams, 3, H, W) float in [0, 255] -> (B, n_cams * h * w, d_model), cameras side by side."""
        n_cams = images.shape[1]
        if n_cams != len(self.cfg.cameras):
            raise ValueError(f"expected {len(self.cfg.cameras)} cameras {self.cfg.cameras}, got {n_cams}")
        x = images.flatten(0, 1) * (2.0 / 255.0) - 1.0
        maps = self.input_proj(self.backbone(x))  # (B * n_cams, d, h, w)
        if tuple(maps.shape[-2:]) != self.feature_hw:
            raise ValueError(
                f"images of {tuple(images.shape[-2:])} give a {tuple(maps.shape[-2:])} map; the config says {self.cfg.image_size}"
            )
        b = images.shape[0]
        maps = maps.view(b, n_cams, *maps.shape[1:]).permute(0, 2, 3, 1, 4).flatten(3)  # (B, d, h, n_cams * w)
        return maps.flatten(2).transpose(1, 2)

    def encode_latent(self, state: Tensor, actions: Tensor) -> tuple[Tensor, Tensor]:
        """The CVAE posterior's (mu, logvar), each (B, latent_dim), from state (B, S) and actions (B, chunk, A)."""
        b = state.shape[0]
        tokens = torch.cat(
            [
                self.vae_cls.weight.expand(b, 1, -1),
                self.vae_state_proj(state * self.state_seen)[:, None],
                self.vae_action_proj(actions),
            ],
            dim=1,
        )
        out = self.latent_out(self.vae_encoder(tokens, self.vae_pos)[:, 0])
        mu, logvar = out.chunk(2, dim=-1)
        return mu, logvar

    def decode(self, state: Tensor, images: Tensor, z: Tensor) -> Tensor:
        """The normalised action chunk (B, chunk, A) for state (B, S), images, latent z (B, latent_dim)."""
        b = state.shape[0]
        img = self.image_tokens(images)
        seen = state * self.state_seen  # the config's hidden_state entries zeroed: training and inference alike
        tokens = torch.cat([self.latent_proj(z)[:, None], self.state_proj(seen)[:, None], img], dim=1)
        pos = torch.cat([self.extra_pos.weight[None], self.image_pos], dim=1)
        memory = self.encoder(tokens, pos)
        query_pos = self.queries.weight[None].expand(b, -1, -1)
        hidden = self.decoder(torch.zeros_like(query_pos), memory, pos, query_pos)
        out: Tensor = self.action_head(hidden)
        return out

    def forward(
        self, state: Tensor, images: Tensor, actions: Tensor | None = None, eps: Tensor | None = None
    ) -> tuple[Tensor, Tensor | None, Tensor | None]:
        """With ``actions`` (training): z sampled from the posterior with noise ``eps`` (B, latent_dim;
        zero noise = the posterior mean); without: z = 0."""
        if actions is None:
            z = state.new_zeros(state.shape[0], self.cfg.transformer.latent_dim)
            return self.decode(state, images, z), None, None
        mu, logvar = self.encode_latent(state, actions)
        noise = torch.zeros_like(mu) if eps is None else eps
        z = mu + (0.5 * logvar).exp() * noise
        return self.decode(state, images, z), mu, logvar


def kl_divergence(mu: Tensor, logvar: Tensor) -> Tensor:
    """KL(N(mu, sigma^2) || N(0, 1)), summed over the latent dimensions, averaged over the batch."""
    return (-0.5 * (1 + logvar - mu.pow(2) - logvar.exp())).sum(dim=-1).mean()


def parameter_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
