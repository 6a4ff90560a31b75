"""Audio as the recognisers take it: mono float32 samples in [-1, 1] at a known rate.

``read_wav`` reads PCM WAV files (8/16/24/32-bit, any channel count, any rate); ``Audio``
resamples (a windowed-sinc low-pass, then interpolation: plenty for speech), pads with silence
and writes 16-bit PCM, the form every backend here accepts. Only numpy and the standard library.
"""

from __future__ import annotations

import io
import wave
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from planners.speech.errors import SpeechError

SAMPLE_RATE = 16_000
"""What the recognisers decode: 16 kHz mono."""


@dataclass(frozen=True)
class Audio:
    """Mono samples (float32, -1..1) at ``sample_rate`` Hz; ``source`` names where they came from."""

    samples: NDArray[np.float32]
    sample_rate: int = SAMPLE_RATE
    source: str = ""

    def __post_init__(self) -> None:
        if self.sample_rate <= 0:
            raise SpeechError(f"sample rate must be positive, got {self.sample_rate}")
        if np.ndim(self.samples) != 1:
            raise SpeechError(f"audio must be mono (one dimension), got shape {np.shape(self.samples)}")

    @property
    def duration_s(self) -> float:
        return len(self.samples) / float(self.sample_rate)

    def resampled(self, rate: int = SAMPLE_RATE) -> Audio:
        """The same sound at ``rate`` Hz."""
        if rate == self.sample_rate:
            return self
        return Audio(resample(self.samples, self.sample_rate, rate), rate, self.source)

    def padded(self, lead_s: float = 0.0, trail_s: float = 0.0) -> Audio:
        """Silence added before and after (a recogniser needs some around the speech)."""
        lead = np.zeros(int(round(lead_s * self.sample_rate)), np.float32)
        trail = np.zeros(int(round(trail_s * self.sample_rate)), np.float32)
        return Audio(np.concatenate([lead, self.samples, trail]).astype(np.float32), self.sample_rate, self.source)

    def pcm16(self) -> bytes:
        """Little-endian signed 16-bit samples."""
        return (np.clip(self.samples, -1.0, 1.0) * 32767.0).round().astype("<i2").tobytes()

    def wav_bytes(self) -> bytes:
        """A 16-bit mono PCM WAV file in memory."""
        buf = io.BytesIO()
        with wave.open(buf, "wb") as w:
            w.setnchannels(1)
            w.setsampwidth(2)
            w.setframerate(self.sample_rate)
            w.writeframes(self.pcm16())
        return buf.getvalue()

    def rms(self) -> float:
        return float(np.sqrt(np.mean(np.square(self.samples, dtype=np.float64)))) if len(self.samples) else 0.0


def read_wav(path: str | Path) -> Audio:
    """A PCM WAV file as mono ``Audio`` (channels averaged), at its own rate."""
    p = Path(path)
    if not p.is_file():
        raise SpeechError(f"no audio file {str(p)!r}")
    try:
        with wave.open(str(p), "rb") as w:
            channels, width, rate, n = w.getnchannels(), w.getsampwidth(), w.getframerate(), w.getnframes()
            data = w.readframes(n)
    except (wave.Error, EOFError) as exc:
        raise SpeechError(
            f"cannot read {str(p)!r} as a WAV file ({exc}); expected uncompressed PCM WAV, e.g. "
            "16 kHz mono 16-bit (convert with: ffmpeg -i IN -ar 16000 -ac 1 OUT.wav)"
        ) from None
    return Audio(_decode_pcm(data, width, channels, str(p)), rate, str(p))


def _decode_pcm(data: bytes, width: int, channels: int, name: str) -> NDArray[np.float32]:
    if width == 1:
        x = (np.frombuffer(data, np.uint8).astype(np.float32) - 128.0) / 128.0
    elif width == 2:
        x = np.frombuffer(data, "<i2").astype(np.float32) / 32768.0
    elif width == 3:
        b = np.frombuffer(data, np.uint8).reshape(-1, 3).astype(np.int32)
        v = b[:, 0] | (b[:, 1] << 8) | (b[:, 2] << 16)
        v = np.where(v >= 1 << 23, v - (1 << 24), v)
        x = v.astype(np.float32) / float(1 << 23)
    elif width == 4:
        x = np.frombuffer(data, "<i4").astype(np.float32) / float(1 << 31)
    else:
        raise SpeechError(f"{name}: {8 * width}-bit samples are not supported; use 16-bit PCM")
    if channels > 1:
        usable = len(x) - len(x) % channels
        x = x[:usable].reshape(-1, channels).mean(axis=1)
    if len(x) == 0:
        raise SpeechError(f"{name} holds no audio samples")
    return x.astype(np.float32)


def write_wav(path: str | Path, audio: Audio) -> Path:
    """Write ``audio`` as 16-bit mono PCM WAV."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_bytes(audio.wav_bytes())
    return p


def resample(x: NDArray[np.floating], src: int, dst: int) -> NDArray[np.float32]:
    """``x`` sampled at ``src`` Hz, resampled to ``dst`` Hz (anti-aliased when going down)."""
    y: NDArray[np.float64] = np.asarray(x, dtype=np.float64)
    if src == dst or len(y) == 0:
        return y.astype(np.float32)
    if dst < src:
        y = _lowpass(y, 0.5 * dst / src * 0.92)
    n = int(round(len(y) * dst / src))
    t = np.arange(n) * (src / dst)
    return np.interp(t, np.arange(len(y)), y).astype(np.float32)


def _lowpass(x: NDArray[np.float64], cutoff: float, taps: int = 101) -> NDArray[np.float64]:
    """Windowed-sinc FIR low-pass; ``cutoff`` as a fraction of the sampling rate (0 < cutoff < 0.5)."""
    k = np.arange(taps) - (taps - 1) / 2
    h = 2 * cutoff * np.sinc(2 * cutoff * k) * np.hamming(taps)
    h /= h.sum()
    return np.convolve(x, h, mode="same")
