"""Whisper from a local weights directory: faster-whisper (CTranslate2) or openai-whisper.

Nothing is downloaded: the weights must already be on disk, e.g. a faster-whisper model folder
(``model.bin``, ``config.json``, ``tokenizer.json``, ``vocabulary.*``) or an openai-whisper
checkpoint (``*.pt``; note that openai-whisper checkpoints are torch pickles, loaded by
openai-whisper itself). Whisper is open-vocabulary, so the planner's commands go in as an
initial prompt to bias it toward the robot's words; whatever it writes is still only text that
the planner maps or refuses. Confidence is exp(mean segment ``avg_logprob``).
"""

from __future__ import annotations

import logging
import math
import os
import time
from pathlib import Path
from typing import Any, Literal

import numpy as np

from planners.speech.audio import SAMPLE_RATE, Audio
from planners.speech.base import SpeechError, Transcript
from planners.speech.grammar import command_grammar, spoken_to_text, whisper_prompt
from skills.library import SkillLibrary

log = logging.getLogger(__name__)

ENV_WEIGHTS = "ROBOMATCH_WHISPER_DIR"
Engine = Literal["auto", "faster-whisper", "openai-whisper"]


def detect_engine(weights: Path) -> str:
    """Which package reads ``weights``: a CTranslate2 folder (faster-whisper) or a ``.pt`` checkpoint."""
    if weights.is_dir() and (weights / "model.bin").is_file():
        return "faster-whisper"
    if weights.is_file() and weights.suffix == ".pt":
        return "openai-whisper"
    if weights.is_dir() and any(weights.glob("*.pt")):
        return "openai-whisper"
    raise SpeechError(
        f"{str(weights)!r} holds no whisper weights: expected a faster-whisper model folder (with model.bin, "
        "config.json and the tokenizer) or an openai-whisper checkpoint (*.pt)"
    )


class WhisperRecognizer:
    """Local whisper: ``WhisperRecognizer("models/whisper-small.en")`` or ``$ROBOMATCH_WHISPER_DIR``.

    Args:
        weights: the model folder or ``.pt`` file (default: ``$ROBOMATCH_WHISPER_DIR``).
        engine: ``auto`` (from what ``weights`` holds), ``faster-whisper`` or ``openai-whisper``.
        library: the skill library, for the prompt of the robot's commands.
        language: the spoken language (whisper's code).
        device, compute_type: faster-whisper's ``device`` ("cpu", "cuda") and ``compute_type``.
        beam_size: beam width of the search.
        min_confidence: transcripts below this exp(mean avg_logprob) are refused as unsure.
    """

    name = "whisper"

    def __init__(
        self,
        weights: str | Path | None = None,
        *,
        engine: Engine = "auto",
        library: SkillLibrary | None = None,
        language: str = "en",
        device: str = "cpu",
        compute_type: str = "int8",
        beam_size: int = 5,
        min_confidence: float = 0.4,
        prompt: str | None = None,
    ) -> None:
        where = weights if weights is not None else os.environ.get(ENV_WEIGHTS)
        if not where:
            raise SpeechError(
                f"no whisper weights given: pass --whisper-dir (or set {ENV_WEIGHTS}) to a local faster-whisper "
                "model folder or an openai-whisper .pt checkpoint; nothing is downloaded"
            )
        self.weights = Path(where)
        if not self.weights.exists():
            raise SpeechError(f"the whisper weights {str(self.weights)!r} do not exist")
        self.engine = detect_engine(self.weights) if engine == "auto" else engine
        self.language = language
        self.beam_size = int(beam_size)
        self.min_confidence = float(min_confidence)
        self.prompt = prompt if prompt is not None else whisper_prompt(command_grammar(library))
        self._model = self._load(device, compute_type)
        log.info("whisper ready: %s via %s", self.weights, self.engine)

    def __repr__(self) -> str:
        return f"WhisperRecognizer(weights={str(self.weights)!r}, engine={self.engine!r})"

    def _load(self, device: str, compute_type: str) -> Any:
        if self.engine == "faster-whisper":
            try:
                from faster_whisper import WhisperModel
            except ImportError:
                raise SpeechError(
                    "faster-whisper is not installed: pip install faster-whisper (and a model folder on disk)"
                ) from None
            return WhisperModel(str(self.weights), device=device, compute_type=compute_type, local_files_only=True)
        try:
            import whisper
        except ImportError:
            raise SpeechError("openai-whisper is not installed: pip install openai-whisper") from None
        path = self.weights if self.weights.is_file() else sorted(self.weights.glob("*.pt"))[0]
        return whisper.load_model(str(path), device=device)

    def transcribe(self, audio: Audio) -> Transcript:
        started = time.perf_counter()
        samples = audio.resampled(SAMPLE_RATE).samples.astype(np.float32)
        if self.engine == "faster-whisper":
            segments, _info = self._model.transcribe(
                samples,
                language=self.language,
                beam_size=self.beam_size,
                initial_prompt=self.prompt,
                condition_on_previous_text=False,
                vad_filter=False,
            )
            parts = [(s.text, float(s.avg_logprob), float(s.end - s.start)) for s in segments]
        else:
            result = self._model.transcribe(
                samples, language=self.language, initial_prompt=self.prompt, fp16=False, temperature=0.0
            )
            parts = [
                (str(s["text"]), float(s["avg_logprob"]), float(s["end"] - s["start"]))
                for s in result.get("segments", [])
            ]
        raw = " ".join(t.strip() for t, _, _ in parts).strip()
        confidence = _confidence([(lp, dur) for _, lp, dur in parts])
        elapsed = time.perf_counter() - started
        log.info("whisper heard %r (confidence %s) in %.2f s", raw, confidence, elapsed)
        return Transcript(
            text=spoken_to_text(raw),
            confidence=confidence,
            duration_s=audio.duration_s,
            backend=f"whisper ({self.engine})",
            raw=raw,
            source=audio.source,
            decode_s=elapsed,
        )


def _confidence(parts: list[tuple[float, float]]) -> float | None:
    """exp of the duration-weighted mean ``avg_logprob`` of the segments (None without segments)."""
    if not parts:
        return None
    weights = [max(d, 1e-3) for _, d in parts]
    mean = sum(lp * w for (lp, _), w in zip(parts, weights)) / sum(weights)
    return float(min(1.0, max(0.0, math.exp(mean))))
