"""PVE-DP network parts: Haar DWT, EMA, FE-EMA, encoder, U-Net, schedule, parameter costs."""

from __future__ import annotations

import pytest
import torch

from skills.pvedp.config import PVEDPConfig, preset
from skills.pvedp.ema import EMA
from skills.pvedp.fe_ema import FEEMA
from skills.pvedp.model import PVEDPModel, count_parameters
from skills.pvedp.scheduler import DiffusionSchedule
from skills.pvedp.unet import FiLMResBlock
from skills.pvedp.wavelet import HaarDWT, HaarIDWT, dwt, idwt

torch.set_num_threads(1)


def test_haar_dwt_reconstructs_exactly_and_separates_orientations() -> None:
    x = torch.randn(2, 3, 8, 12, dtype=torch.float64)
    ca, ch, cv, cd = HaarDWT()(x)
    assert ca.shape == (2, 3, 4, 6)
    assert torch.allclose(HaarIDWT()(ca, ch, cv, cd), x, atol=1e-12, rtol=0)
    # orthonormal: energy is preserved
    energy = sum(float((c**2).sum()) for c in (ca, ch, cv, cd))
    assert energy == pytest.approx(float((x**2).sum()), rel=1e-12)
    # rows constant -> no vertical-edge or diagonal detail; columns constant -> no horizontal detail
    rows = torch.arange(8.0).view(1, 1, 8, 1).expand(1, 1, 8, 8)
    _, h_r, v_r, d_r = dwt(rows)
    assert h_r.abs().sum() > 0 and v_r.abs().sum() == 0 and d_r.abs().sum() == 0
    _, h_c, v_c, d_c = dwt(rows.transpose(2, 3))
    assert v_c.abs().sum() > 0 and h_c.abs().sum() == 0 and d_c.abs().sum() == 0
    assert torch.allclose(idwt(*dwt(rows)), rows)
    with pytest.raises(ValueError, match="even"):
        dwt(torch.zeros(1, 1, 5, 4))


def test_dwt_filters_are_not_trained() -> None:
    assert list(HaarDWT().parameters()) == []


@pytest.mark.parametrize("groups", [1, 4, 8])
def test_ema_keeps_shape_and_passes_gradients(groups: int) -> None:
    m = EMA(16, groups)
    x = torch.randn(2, 16, 5, 7, requires_grad=True)
    y = m(x)
    assert y.shape == x.shape
    y.square().sum().backward()
    assert x.grad is not None and x.grad.abs().sum() > 0
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in m.parameters())
    assert m.conv3x3.weight.grad is not None and m.conv3x3.weight.grad.abs().sum() > 0


def test_ema_rejects_a_group_factor_that_does_not_divide_channels() -> None:
    with pytest.raises(ValueError, match="divide"):
        EMA(12, 5)


@pytest.mark.parametrize("size", [(6, 8), (5, 7)])
def test_fe_ema_shape_gradients_and_alpha_in_open_unit_interval(size: tuple[int, int]) -> None:
    torch.manual_seed(0)
    m = FEEMA(16, groups=4, gn_group_size=4)
    with torch.no_grad():
        m.gate.weight.normal_(0, 5.0)  # a gate far from its initial 0.5
    x = torch.randn(3, 16, *size, requires_grad=True)
    y = m(x)
    assert y.shape == x.shape
    a = m.alpha(x)
    assert a.shape == (3, 1, 1, 1)
    assert bool(((a > 0) & (a < 1)).all())
    assert m.last_alpha is not None and m.last_alpha.shape == (3,)
    y.sum().backward()
    for name, p in m.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
    assert m.gate.weight.grad is not None and m.gate.weight.grad.abs().sum() > 0
    assert m.freq.body[0].weight.grad is not None and m.freq.body[0].weight.grad.abs().sum() > 0


def test_fe_ema_output_mixes_both_branches() -> None:
    m = FEEMA(8, groups=2, gn_group_size=4)
    x = torch.randn(1, 8, 6, 6)
    with torch.no_grad():
        m.gate.bias.fill_(30.0)  # alpha ~ 1: only the EMA branch
        only_space = m(x)
        assert torch.allclose(only_space, m.space(x), atol=1e-5)
        m.gate.bias.fill_(-30.0)  # alpha ~ 0: only the frequency branch
        only_freq = m(x)
        assert not torch.allclose(only_freq, only_space)


def _counts(name: str) -> dict[tuple[bool, bool], int]:
    return {
        (fe, q): count_parameters(PVEDPModel(preset(name).model_copy(update={"fe_ema": fe, "quat": q})))
        for fe, q in [(False, False), (True, False), (True, True)]
    }


def test_fe_ema_and_quat_flags_add_few_parameters() -> None:
    c = _counts("cpu-small")
    fe_cost = c[(True, False)] - c[(False, False)]
    quat_cost = c[(True, True)] - c[(True, False)]
    assert 0 < fe_cost < 0.01 * c[(False, False)]
    assert 0 < quat_cost < 0.02 * c[(False, False)]
    cfg = preset("cpu-small")
    # the quaternions add 8 inputs per observation step to every FiLM layer and nothing else
    film_outputs = sum(2 * m.cout for m in PVEDPModel(cfg).unet.modules() if isinstance(m, FiLMResBlock))
    assert quat_cost == 8 * cfg.n_obs_steps * film_outputs


def test_paper_preset_is_within_five_percent_of_the_paper() -> None:
    with torch.device("meta"):
        n = count_parameters(PVEDPModel(preset("paper").model_copy(update={"fe_ema": False, "quat": False})))
    assert abs(n - 101.7214e6) / 101.7214e6 < 0.05


def test_ddim_schedule_matches_the_squared_cosine_definition() -> None:
    s = DiffusionSchedule(preset("tiny").diffusion)
    assert s.timesteps == [90, 80, 70, 60, 50, 40, 30, 20, 10, 0]
    ac = s.alphas_cumprod
    assert bool((ac[1:] < ac[:-1]).all()) and 0 < float(ac[-1]) < 1e-3 and float(ac[0]) > 0.99
    # a perfect denoiser returns the clean sample in one step, clipped to [-1, 1]
    x0 = torch.tensor([[[0.3, -2.0]]])
    noise = torch.randn(1, 1, 2)
    s.set_inference_steps(1)
    xt = s.add_noise(x0, noise, torch.tensor([0]))
    out = s.sample(lambda x, t: noise, xt)
    assert torch.allclose(out, x0.clamp(-1, 1), atol=1e-5)


def test_tiny_model_forward_and_sampling_shapes() -> None:
    cfg = preset("tiny")
    m = PVEDPModel(cfg)
    state = torch.randn(2, cfg.n_obs_steps, cfg.state_dim)
    imgs = torch.rand(2, cfg.n_obs_steps, 1, 3, *cfg.image_size) * 255
    cond = m.condition(state, imgs)
    assert cond.shape == (2, cfg.global_cond_dim)
    with torch.inference_mode():
        a = m.sample(cond)
    assert a.shape == (2, cfg.horizon, 16) and float(a.abs().max()) <= 1.0 + 1e-5


def test_config_rejects_inconsistent_sizes() -> None:
    with pytest.raises(ValueError, match="multiple"):
        PVEDPConfig(horizon=10)
    with pytest.raises(ValueError, match="exceeds horizon"):
        PVEDPConfig(horizon=8, n_action_steps=8, n_obs_steps=2, unet={"down_dims": (32, 64)})
    with pytest.raises(ValueError, match="unknown PVE-DP preset"):
        preset("huge")


def test_cost_table_rows_for_the_three_variants() -> None:
    from skills.pvedp.cost import cost_table

    rows = cost_table("tiny")
    assert [r["variant"] for r in rows] == ["DP", "DP + FE-EMA", "DP + FE-EMA + quat"]
    assert rows[0]["params"] < rows[1]["params"] < rows[2]["params"]
    assert all(r["flops"] > 0 and r["gflops_chunk"] >= r["gflops"] for r in rows)
    # FE-EMA costs FLOPs on the feature map; the quaternions only widen the FiLM inputs
    assert rows[1]["flops"] > rows[0]["flops"]
    assert 0 < rows[2]["flops"] - rows[1]["flops"] < 0.01 * rows[1]["flops"]


def test_normalizer_round_trips_and_pins_constant_dimensions() -> None:
    import numpy as np

    from skills.normalize import MinMaxNormalizer

    data = np.stack([np.linspace(-2.0, 4.0, 50), np.full(50, 0.7), np.zeros(50)], axis=1)
    n = MinMaxNormalizer.fit({"action": data})
    z = n.normalize("action", data)
    assert z[:, 0].min() == -1.0 and z[:, 0].max() == 1.0 and np.all(z[:, 1:] == 0.0)
    np.testing.assert_allclose(n.unnormalize("action", z), data, atol=1e-12)
    # whatever the network outputs in a dimension that never varied, the command is that constant
    wild = np.array([[0.0, 0.9, -1.0]])
    np.testing.assert_allclose(n.unnormalize("action", wild), [[1.0, 0.7, 0.0]])
    assert n.constant_dims("action") == [1, 2]
    with pytest.raises(ValueError, match="fitted on 3"):
        n.normalize("action", np.zeros((1, 4)))


def test_encoder_feature_map_keeps_room_for_keypoints() -> None:
    from skills.pvedp.encoder import ImageEncoder, feature_map_size

    assert feature_map_size((240, 320)) == (8, 10)  # resnet18's stride 32
    assert feature_map_size((72, 96), stem_pool=False) == (5, 6)
    cfg = preset("cpu-small")
    enc = ImageEncoder(cfg.encoder, cfg.image_size, fe_ema=True)
    with torch.no_grad():
        fmap = enc.trunk(torch.zeros(1, 3, *cfg.image_size))
    assert tuple(fmap.shape[-2:]) == feature_map_size(cfg.image_size, cfg.encoder.stem_pool) == (5, 6)
    assert enc(torch.zeros(2, 3, *cfg.image_size)).shape == (2, cfg.encoder.feature_dim)


def test_hidden_state_entries_do_not_reach_the_network_and_old_weights_still_load() -> None:
    """``hidden_state=(6, 13)``: the grippers' readings change nothing the U-Net sees; the rest do."""
    cfg = preset("tiny").model_copy(update={"hidden_state": (6, 13)})
    m = PVEDPModel(cfg)
    state = torch.randn(1, cfg.n_obs_steps, cfg.state_dim)
    imgs = torch.rand(1, cfg.n_obs_steps, 1, 3, *cfg.image_size) * 255
    other = state.clone()
    other[..., 13] += 5.0
    assert torch.equal(m.condition(state, imgs), m.condition(other, imgs))
    other[..., 12] += 5.0
    assert not torch.equal(m.condition(state, imgs), m.condition(other, imgs))
    # the mask is derived from the config, not saved: weights of a model without it load strictly
    PVEDPModel(preset("tiny")).load_state_dict(m.state_dict(), strict=True)
    with pytest.raises(ValueError, match="outside the proprioception"):
        PVEDPConfig.model_validate({**preset("tiny").model_dump(), "hidden_state": (99,)})


def test_train_cli_hide_state_grippers_reaches_the_config() -> None:
    from robomatch_bt.cli.train import _state_indices

    assert _state_indices("grippers") == (6, 13)  # RoboMatch: left and right gripper readings
    assert _state_indices("1, 2") == (1, 2)
    with pytest.raises(ValueError, match="--hide-state"):
        _state_indices("left")
    from skills.pvedp.family import configure

    assert configure("tiny", {"hidden_state": [6, 13]}).hidden_state == (6, 13)
