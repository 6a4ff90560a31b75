"""The speech front end's error, in a module of its own at the bottom of the package: the audio
reader and every recogniser raise it, and ``planners.speech.base`` (which knows ``Audio``)
re-exports it, so no two modules of the package import each other."""

from __future__ import annotations


class SpeechError(RuntimeError):
    """Audio that cannot be read or a recogniser that cannot run (missing package, server down)."""
