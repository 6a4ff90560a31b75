"""Choosing a recogniser by name: ``sphinx`` (offline default), ``whisper`` or ``server``."""

from __future__ import annotations

from pathlib import Path

from planners.speech.base import Recognizer, SpeechError
from skills.library import SkillLibrary

BACKENDS = ("sphinx", "whisper", "server")
ALIASES = {"pocketsphinx": "sphinx", "openai": "server", "faster-whisper": "whisper"}


def make_recognizer(
    name: str = "sphinx",
    *,
    library: SkillLibrary | None = None,
    url: str | None = None,
    model: str | None = None,
    api_key: str | None = None,
    weights: str | Path | None = None,
    timeout_s: float = 30.0,
    min_confidence: float | None = None,
) -> Recognizer:
    """A recogniser by name.

    ``sphinx``: pocketsphinx held to a grammar of what ``library`` can do. ``whisper``: local
    weights (``weights`` or ``$ROBOMATCH_WHISPER_DIR``). ``server``: an OpenAI-compatible
    transcription server (``url`` or ``$ROBOMATCH_STT_BASE_URL``, ``model`` or
    ``$ROBOMATCH_STT_MODEL``, the key from ``$ROBOMATCH_STT_API_KEY``). Raises ``SpeechError``
    when the backend cannot start (package missing, no weights, no URL).
    """
    kind = ALIASES.get(name, name)
    recognizer: Recognizer
    if kind == "sphinx":
        from planners.speech.sphinx import PocketSphinxRecognizer

        recognizer = PocketSphinxRecognizer(library)
    elif kind == "whisper":
        from planners.speech.whisper_local import WhisperRecognizer

        recognizer = WhisperRecognizer(weights, library=library)
    elif kind == "server":
        from planners.speech.server import ServerRecognizer

        recognizer = ServerRecognizer(url, model, api_key, timeout_s=timeout_s, library=library)
    else:
        raise SpeechError(f"unknown speech backend {name!r}; valid: {', '.join(BACKENDS)}")
    if min_confidence is not None:
        recognizer.min_confidence = float(min_confidence)
    return recognizer
