"""PVE-DP inference engines: OpenVINO against eager fp32 on a tiny model, and the fallback."""

from __future__ import annotations

import builtins
import importlib.util
import logging
import warnings

import numpy as np
import pytest
import torch

from robomatch_bt.testing import random_observation
from skills.normalize import MinMaxNormalizer
from skills.pvedp.config import preset
from skills.pvedp.engine import EagerEngine, cpu_has_bf16, make_engine
from skills.pvedp.model import PVEDPModel
from skills.pvedp.policy import PVEDPPolicy

needs_openvino = pytest.mark.skipif(
    importlib.util.find_spec("openvino") is None, reason="openvino is not installed (pip install openvino)"
)


def _model() -> PVEDPModel:
    torch.manual_seed(0)
    cfg = preset("tiny").model_copy(update={"cameras": ("cam_high", "cam_left_wrist")})
    return PVEDPModel(cfg).eval()


def _normalizer(model: PVEDPModel) -> MinMaxNormalizer:
    cfg = model.cfg
    return MinMaxNormalizer(
        {
            "state": {"min": -np.ones(cfg.state_dim), "max": np.ones(cfg.state_dim)},
            "action": {"min": -np.ones(cfg.action_dim), "max": np.ones(cfg.action_dim)},
        }
    )


@needs_openvino
@pytest.mark.parametrize(("precision", "tol"), [("fp32", 1e-4), ("bf16", 0.25)])
def test_openvino_chunks_match_eager_fp32(precision: str, tol: float) -> None:
    """fp32 agrees to 1e-4; bf16 (8-bit mantissa through ten DDIM steps of an untrained network)
    within 0.25 of the [-1, 1] range: the trained skills' figures are in benchmarks/policy_latency.py."""
    if precision == "bf16" and not cpu_has_bf16():
        pytest.skip("this CPU has no bf16 matrix units")
    model = _model()
    normalizer = _normalizer(model)
    eager = PVEDPPolicy(model, normalizer, backend="eager", seed=3)
    fast = PVEDPPolicy(model, normalizer, backend="openvino", precision=precision, seed=3)
    assert fast.engine.name == "openvino" and fast.engine.precision == precision
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(3):
        obs = random_observation(rng, model.cfg.cameras, model.cfg.image_size)
        frames = [eager._frame(obs)] * model.cfg.n_obs_steps
        a = eager.predict_chunk(frames)
        b = fast.predict_chunk([fast._frame(obs)] * model.cfg.n_obs_steps)
        # normalised units: the normaliser maps [-1, 1] to itself here
        worst = max(worst, float(np.abs(a - b).max()))
    assert worst < tol, f"max abs difference {worst:.2e} in normalised units"


@needs_openvino
def test_openvino_encodes_any_number_of_frames() -> None:
    model = _model()
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        engine = make_engine(model, "openvino", precision="fp32")
    # OpenVINO's converter traces through TorchScript: its deprecation notice is not the user's to act on
    assert not [str(w.message) for w in seen if "torch.jit" in str(w.message)]
    h, w = model.cfg.image_size
    for n in (1, 3):
        images = torch.rand(n, 2, 3, h, w) * 255
        with torch.no_grad():
            ref = model.encode_frames(images)
        assert torch.allclose(engine.encode(images), ref, atol=1e-4)


def test_a_missing_engine_falls_back_to_eager_with_a_log_line(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    real_import = builtins.__import__

    def no_openvino(name: str, *args: object, **kwargs: object) -> object:
        if name == "openvino" or name.startswith("openvino."):
            raise ImportError("No module named 'openvino'")
        return real_import(name, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(builtins, "__import__", no_openvino)
    with caplog.at_level(logging.WARNING, logger="skills.pvedp.engine"):
        engine = make_engine(_model(), "openvino")
    assert isinstance(engine, EagerEngine) and engine.name == "eager"
    assert "pip install openvino" in caplog.text
    with pytest.raises(ValueError, match="choose one of eager, openvino, compile"):
        make_engine(_model(), "tensorrt")
