"""Inference engines for a PVE-DP network: the two calls a chunk makes, on the engine that runs
them fastest here.

A chunk is one ``encode`` of the frames not encoded before and one ``sample``: the DDIM loop,
``num_inference_steps`` U-Net calls and updates. Three engines run them:

- ``eager``: the torch modules as they are (the reference).
- ``openvino``: the encoder and one whole DDIM step (U-Net + update) converted once to OpenVINO and
  compiled for this CPU, in bf16 where the CPU has bf16 matrix units (AMX / AVX512-BF16), else
  fp32. Eager torch pays per-op overhead that dominates small networks; OpenVINO fuses the graph
  and uses those units.
- ``compile``: ``torch.compile`` of the U-Net (slow first call; wins only on some shapes).

``make_engine`` falls back to eager, with a log line saying why, when an engine is missing or
fails to build. Numbers are checked against eager fp32 in ``tests/test_pvedp_engine.py`` and
``benchmarks/policy_latency.py``.
"""

from __future__ import annotations

import logging
import os
import threading
import warnings
from functools import lru_cache
from typing import Any, Literal, Protocol

import numpy as np
import torch
from torch import Tensor, nn

from skills.pvedp.model import PVEDPModel

log = logging.getLogger(__name__)

Backend = Literal["eager", "openvino", "compile"]
BACKENDS: tuple[str, ...] = ("eager", "openvino", "compile")
Precision = Literal["auto", "fp32", "bf16"]


class Engine(Protocol):
    """What a policy needs from its network at inference."""

    name: str
    precision: str

    def encode(self, images: Tensor) -> Tensor:
        """(N, n_cams, 3, H, W) float in [0, 255] -> (N, n_cams * feature_dim)."""
        ...

    def sample(self, noise: Tensor, cond: Tensor) -> Tensor:
        """The DDIM loop of the model's schedule from ``noise`` (B, horizon, action_dim) given cond."""
        ...


@lru_cache(maxsize=1)
def cpu_has_bf16() -> bool:
    """True when this CPU has bf16 matrix units (AMX-BF16 or AVX512-BF16)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            flags = next((line for line in f if line.startswith("flags")), "")
    except OSError:
        return False
    return " amx_bf16" in flags or " avx512_bf16" in flags


class EagerEngine:
    """The torch modules themselves."""

    precision = "fp32"

    def __init__(self, model: PVEDPModel, unet: Any = None, name: str = "eager") -> None:
        self.model = model
        self.unet = unet if unet is not None else model.unet
        self.name = name

    def encode(self, images: Tensor) -> Tensor:
        return self.model.encode_frames(images)

    def denoise(self, x: Tensor, t: Tensor, cond: Tensor) -> Tensor:
        """Predicted noise for (B, horizon, action_dim) at timesteps t (B,) given cond (B, C)."""
        out: Tensor = self.unet(x, t, cond)
        return out

    def sample(self, noise: Tensor, cond: Tensor) -> Tensor:
        return self.model.schedule.sample(lambda x, t: self.denoise(x, t, cond), noise)


class _Encoder(nn.Module):
    """``encode_frames`` as a module, so it converts as one graph."""

    def __init__(self, model: PVEDPModel) -> None:
        super().__init__()
        self.model = model

    def forward(self, images: Tensor) -> Tensor:
        return self.model.encode_frames(images)


class _DDIMStep(nn.Module):
    """One whole DDIM step as a module: the U-Net and the update, so a compiled engine runs a
    step as one call with nothing between steps but the next call (coefficients are inputs)."""

    def __init__(self, model: PVEDPModel) -> None:
        super().__init__()
        self.model = model

    def forward(self, x: Tensor, t: Tensor, cond: Tensor, coeffs: Tensor) -> Tensor:
        return self.model.schedule.update(x, self.model.unet(x, t, cond), coeffs)


class OpenVINOEngine:
    """Both networks compiled by OpenVINO for this CPU (see the module docstring)."""

    name = "openvino"

    def __init__(self, model: PVEDPModel, precision: Precision = "auto", threads: int | None = None) -> None:
        import openvino as ov

        cfg = model.cfg
        h, w = cfg.image_size
        n_cams = len(cfg.cameras)
        self.precision: str = ("bf16" if cpu_has_bf16() else "fp32") if precision == "auto" else precision
        options: dict[str, Any] = {
            "PERFORMANCE_HINT": "LATENCY",
            "INFERENCE_PRECISION_HINT": "bf16" if self.precision == "bf16" else "f32",
            "INFERENCE_NUM_THREADS": int(threads if threads is not None else torch.get_num_threads()),
        }
        core = ov.Core()
        model = model.eval()
        with torch.no_grad(), warnings.catch_warnings():
            # tracing sees the image size as a constant: it is one (fixed by the config)
            warnings.simplefilter("ignore", torch.jit.TracerWarning)
            # OpenVINO's PyTorch front end converts through torch.jit.trace, which torch deprecates:
            # a notice about the converter's internals, not something a user of the skill can change
            warnings.filterwarnings("ignore", r"`torch\.jit\.trace(_method)?` is deprecated", FutureWarning)
            images = torch.zeros(1, n_cams, 3, h, w)
            enc = ov.convert_model(
                _Encoder(model), example_input=(images,), input=[ov.PartialShape([-1, n_cams, 3, h, w])]
            )
            x = torch.zeros(1, cfg.horizon, cfg.action_dim)
            t = torch.zeros(1, dtype=torch.long)
            cond = torch.zeros(1, cfg.global_cond_dim)
            step = ov.convert_model(_DDIMStep(model), example_input=(x, t, cond, torch.ones(4)))
        self._schedule = model.schedule
        self._lock = threading.Lock()  # one infer request per network; twins of a policy share them
        self._encoder = core.compile_model(enc, "CPU", options).create_infer_request()
        self._step = core.compile_model(step, "CPU", options).create_infer_request()
        log.info(
            "PVE-DP on OpenVINO %s, %s, %d threads", ov.__version__, self.precision, options["INFERENCE_NUM_THREADS"]
        )

    def encode(self, images: Tensor) -> Tensor:
        with self._lock:
            out = self._encoder.infer([np.ascontiguousarray(images.numpy(), dtype=np.float32)])
            return torch.from_numpy(np.array(out[0]))

    def sample(self, noise: Tensor, cond: Tensor) -> Tensor:
        """Ten (or however many) calls of the step graph; the inputs are shared with OpenVINO, not copied."""
        b = noise.shape[0]
        c = np.ascontiguousarray(cond.numpy(), dtype=np.float32)
        x = np.ascontiguousarray(noise.numpy(), dtype=np.float32)
        with self._lock:
            for t, coeffs in self._schedule.steps:
                tt = np.full((b,), t, dtype=np.int64)
                x = np.array(self._step.infer([x, tt, c, np.asarray(coeffs, dtype=np.float32)], share_inputs=True)[0])
        return torch.from_numpy(x)


def make_engine(
    model: PVEDPModel, backend: str = "eager", precision: str = "auto", threads: int | None = None
) -> Engine:
    """The engine ``backend`` for ``model``; eager (with a log line saying why) when it cannot be built."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown PVE-DP backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    if precision not in ("auto", "fp32", "bf16"):
        raise ValueError(f"precision must be auto, fp32 or bf16, got {precision!r}")
    if backend == "openvino":
        try:
            return OpenVINOEngine(model, precision, threads)  # type: ignore[arg-type]
        except ImportError:
            log.warning("backend openvino: the openvino package is not installed (pip install openvino); using eager")
        except Exception as exc:  # a conversion the engine cannot do must not stop the robot from running
            log.warning("backend openvino could not build this model (%s: %s); using eager", type(exc).__name__, exc)
        return EagerEngine(model)
    if backend == "compile":
        if os.environ.get("TORCHDYNAMO_DISABLE") == "1":
            log.warning("backend compile: torch.compile is disabled by TORCHDYNAMO_DISABLE; using eager")
            return EagerEngine(model)
        return EagerEngine(model, torch.compile(model.unet, dynamic=False), name="compile")
    return EagerEngine(model)
