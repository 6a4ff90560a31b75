"""Min-max normalisation of proprioception and actions to [-1, 1], kept outside the network.

The statistics are plain lists in the checkpoint's JSON, so they are visible, diffable and
never pickled. A dimension that never varied in the data (e.g. the base velocity of a static
task, or the idle arm of a one-arm subtask) maps to 0, and un-normalising returns its constant
value whatever the network says: a sampled chunk's residual noise in such a dimension must not
become a command (with a unit scale it would move an idle arm by up to 1 rad).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

MIN_HALF_RANGE = 1e-4


class MinMaxNormalizer:
    """x -> (x - centre) / half_range per key ("state", "action")."""

    def __init__(self, stats: dict[str, dict[str, list[float]]]) -> None:
        self.stats = {
            k: {"min": list(map(float, v["min"])), "max": list(map(float, v["max"]))} for k, v in stats.items()
        }
        self._centre: dict[str, FloatArray] = {}
        self._half: dict[str, FloatArray] = {}
        self._constant: dict[str, NDArray[np.bool_]] = {}
        for key, v in self.stats.items():
            lo, hi = np.asarray(v["min"]), np.asarray(v["max"])
            if lo.shape != hi.shape:
                raise ValueError(f"normalisation stats for {key!r}: min and max differ in length")
            half = (hi - lo) / 2
            self._centre[key] = (hi + lo) / 2
            self._constant[key] = half < MIN_HALF_RANGE
            self._half[key] = np.where(self._constant[key], 1.0, half)

    @classmethod
    def fit(cls, arrays: dict[str, FloatArray]) -> MinMaxNormalizer:
        """Statistics from (N, D) arrays per key."""
        stats = {k: {"min": a.min(axis=0).tolist(), "max": a.max(axis=0).tolist()} for k, a in arrays.items()}
        return cls(stats)

    def dim(self, key: str) -> int:
        return len(self.stats[key]["min"])

    def normalize(self, key: str, x: Any) -> FloatArray:
        arr = np.asarray(x, dtype=np.float64)
        if arr.shape[-1] != self.dim(key):
            raise ValueError(f"{key} has {arr.shape[-1]} dimensions; the normaliser was fitted on {self.dim(key)}")
        out: FloatArray = (arr - self._centre[key]) / self._half[key]
        return out

    def unnormalize(self, key: str, x: Any) -> FloatArray:
        arr = np.asarray(x, dtype=np.float64)
        if arr.shape[-1] != self.dim(key):
            raise ValueError(f"{key} has {arr.shape[-1]} dimensions; the normaliser was fitted on {self.dim(key)}")
        out: FloatArray = np.where(self._constant[key], self._centre[key], arr * self._half[key] + self._centre[key])
        return out

    def constant_dims(self, key: str) -> list[int]:
        """Dimensions that never varied in the data (un-normalised to their constant)."""
        return [int(i) for i in np.flatnonzero(self._constant[key])]

    def to_json(self) -> dict[str, dict[str, list[float]]]:
        return {k: {"min": list(v["min"]), "max": list(v["max"])} for k, v in self.stats.items()}
