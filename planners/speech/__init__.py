"""Speech front end: spoken audio -> instruction text for a planner (it knows nothing of trees).

Backends share one small interface (``Recognizer.transcribe(audio) -> Transcript``):
``PocketSphinxRecognizer`` (the offline default: pocketsphinx held to a grammar of the offline
planner's own commands), ``WhisperRecognizer`` (faster-whisper or openai-whisper from a local
weights directory) and ``ServerRecognizer`` (any server speaking the OpenAI
``/v1/audio/transcriptions`` protocol). ``make_recognizer`` picks one by name. Everything loads
lazily: importing ``planners.speech`` pulls in no recogniser.
"""

from __future__ import annotations

import importlib
from typing import Any

from planners.speech.base import NotUnderstood, Recognizer, SpeechError, Transcript, check_transcript, refusal

_LAZY = {
    "Audio": "planners.speech.audio",
    "read_wav": "planners.speech.audio",
    "write_wav": "planners.speech.audio",
    "CommandGrammar": "planners.speech.grammar",
    "command_grammar": "planners.speech.grammar",
    "spoken_to_text": "planners.speech.grammar",
    "PocketSphinxRecognizer": "planners.speech.sphinx",
    "WhisperRecognizer": "planners.speech.whisper_local",
    "ServerRecognizer": "planners.speech.server",
    "Endpointer": "planners.speech.microphone",
    "listen": "planners.speech.microphone",
    "make_recognizer": "planners.speech.backends",
}

__all__ = [
    "Audio",
    "CommandGrammar",
    "Endpointer",
    "NotUnderstood",
    "PocketSphinxRecognizer",
    "Recognizer",
    "ServerRecognizer",
    "SpeechError",
    "Transcript",
    "WhisperRecognizer",
    "check_transcript",
    "command_grammar",
    "listen",
    "make_recognizer",
    "read_wav",
    "refusal",
    "spoken_to_text",
    "write_wav",
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'planners.speech' has no attribute {name!r}")
