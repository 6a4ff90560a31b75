"""Any server speaking the OpenAI audio transcription protocol: ``POST /v1/audio/transcriptions``.

That covers whisper.cpp's server (``--inference-path /v1/audio/transcriptions``), vLLM serving a
whisper model, speaches / faster-whisper-server, LocalAI and hosted APIs. Chosen like the VLM
server: base URL, model and API key from arguments or the environment
(``ROBOMATCH_STT_BASE_URL``, ``ROBOMATCH_STT_MODEL``, ``ROBOMATCH_STT_API_KEY``). The audio goes
up as a 16 kHz mono WAV in a multipart form (``file``, ``model``, ``language``, ``prompt``,
``response_format``, ``temperature``). ``verbose_json`` is asked for first (it carries segment
log-probabilities, the confidence); a server that refuses it with 400/422 gets ``json``.
Transport trouble (408/425/429/5xx, connection errors, timeouts) is retried with capped
exponential backoff honouring ``Retry-After``. The key is sent only in the ``Authorization``
header and never appears in logs, errors or ``repr``.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from collections.abc import Callable
from typing import Any

import httpx

from planners.openai_http import REDACTED, RETRY_NOW, OpenAIEndpoint, endpoint_url
from planners.speech.audio import SAMPLE_RATE, Audio
from planners.speech.base import SpeechError, Transcript
from planners.speech.grammar import command_grammar, spoken_to_text, whisper_prompt
from skills.library import SkillLibrary

log = logging.getLogger(__name__)

ENV_BASE_URL = "ROBOMATCH_STT_BASE_URL"
ENV_MODEL = "ROBOMATCH_STT_MODEL"
ENV_API_KEY = "ROBOMATCH_STT_API_KEY"


def transcriptions_url(base_url: str) -> str:
    """``http://host:8080`` / ``.../v1`` / ``.../v1/audio/transcriptions`` -> the transcription endpoint."""
    return endpoint_url(base_url, "audio/transcriptions")


class ServerRecognizer:
    """Transcription over HTTP by any OpenAI-compatible ``/v1/audio/transcriptions`` server."""

    name = "server"

    def __init__(
        self,
        base_url: str | None = None,
        model: str | None = None,
        api_key: str | None = None,
        *,
        timeout_s: float = 30.0,
        http_retries: int = 2,
        backoff_s: float = 0.5,
        backoff_max_s: float = 8.0,
        retry_after_max_s: float = 30.0,
        language: str | None = "en",
        prompt: str | None = None,
        library: SkillLibrary | None = None,
        response_format: str = "verbose_json",
        max_reply_bytes: int = 1_000_000,
        min_confidence: float = 0.4,
        transport: httpx.BaseTransport | None = None,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        base = base_url or os.environ.get(ENV_BASE_URL)
        if not base:
            raise SpeechError(
                f"no transcription server given: pass --stt-url or set {ENV_BASE_URL}, e.g. "
                "http://127.0.0.1:8080/v1 for whisper.cpp's server or http://127.0.0.1:8000/v1 for vLLM"
            )
        if timeout_s <= 0:
            raise ValueError(f"timeout_s must be > 0, got {timeout_s}")
        if http_retries < 0:
            raise ValueError("http_retries must be >= 0")
        self.http = OpenAIEndpoint(
            url=transcriptions_url(base),
            what="the transcription server",
            error=SpeechError,
            key_env=ENV_API_KEY,
            api_key=api_key if api_key is not None else os.environ.get(ENV_API_KEY) or None,
            timeout_s=float(timeout_s),
            max_reply_bytes=int(max_reply_bytes),
            http_retries=int(http_retries),
            backoff_s=float(backoff_s),
            backoff_max_s=float(backoff_max_s),
            retry_after_max_s=float(retry_after_max_s),
            transport=transport,
            sleep=sleep,
        )
        self.url = self.http.url
        self.model = model or os.environ.get(ENV_MODEL) or None
        self.timeout_s = float(timeout_s)
        self.language = language
        self.prompt = prompt if prompt is not None else whisper_prompt(command_grammar(library))
        self.response_format = response_format
        self.min_confidence = float(min_confidence)

    def __repr__(self) -> str:
        key = REDACTED if self.http.api_key else None
        return f"ServerRecognizer(url={self.redact(self.url)!r}, model={self.model!r}, api_key={key!r})"

    def redact(self, text: str) -> str:
        """``text`` with the API key replaced by ``***``."""
        return self.http.redact(text)

    # -- HTTP -----------------------------------------------------------------------------------
    def _form(self, response_format: str) -> dict[str, str]:
        form = {"response_format": response_format, "temperature": "0"}
        if self.model:
            form["model"] = self.model
        if self.language:
            form["language"] = self.language
        if self.prompt:
            form["prompt"] = self.prompt
        return form

    def _request(self, wav: bytes) -> bytes:
        with self.http.client() as client:

            def attempt() -> object:
                files = {"file": ("speech.wav", wav, "audio/wav")}
                status, headers, data = self.http.post_once(client, data=self._form(self.response_format), files=files)
                if status == 200:
                    return data
                if status in (400, 422) and self.response_format == "verbose_json":
                    log.warning(
                        "the transcription server refused verbose_json (HTTP %d: %s); asking for json",
                        status,
                        self.http.snippet(data, 160),
                    )
                    self.response_format = "json"
                    return RETRY_NOW
                self.http.refuse(status, headers, data)
                return None  # not reached: refuse always raises

            reply: bytes = self.http.with_retries(attempt)
            return reply

    # -- transcription --------------------------------------------------------------------------
    def transcribe(self, audio: Audio) -> Transcript:
        started = time.perf_counter()
        data = self._request(audio.resampled(SAMPLE_RATE).wav_bytes())
        raw, confidence, details = self._parse(data)
        elapsed = time.perf_counter() - started
        log.info("transcription server heard %r in %.2f s", self.redact(raw), elapsed)
        return Transcript(
            text=spoken_to_text(self.redact(raw)),
            confidence=confidence,
            duration_s=audio.duration_s,
            backend=f"server {self.redact(self.url)}",
            raw=self.redact(raw),
            source=audio.source,
            decode_s=elapsed,
            details=details,
        )

    def _parse(self, data: bytes) -> tuple[str, float | None, dict[str, Any]]:
        """The text, a confidence (from ``verbose_json`` segments) and what else the reply said."""
        try:
            payload = json.loads(data)
        except (json.JSONDecodeError, UnicodeDecodeError):
            text = data.decode("utf-8", errors="replace").strip()
            if text and not text.startswith(("{", "[", "<")):
                return text, None, {}  # response_format=text servers
            raise SpeechError(
                "the transcription server's reply is not a transcription (expected JSON with 'text'): "
                + self.http.snippet(data, 200)
            ) from None
        if not isinstance(payload, dict) or not isinstance(payload.get("text"), str):
            raise SpeechError(
                "the transcription server's reply has no 'text' field (expected {'text': ...}): "
                + self.http.snippet(data, 200)
            )
        details: dict[str, Any] = {}
        if isinstance(payload.get("duration"), int | float):
            details["server_duration_s"] = float(payload["duration"])
        if isinstance(payload.get("language"), str):
            details["language"] = payload["language"]
        confidence = None
        segments = payload.get("segments")
        if isinstance(segments, list):
            scored = []
            for seg in segments:
                if not isinstance(seg, dict) or not isinstance(seg.get("avg_logprob"), int | float):
                    continue
                start, end = seg.get("start", 0.0), seg.get("end", 0.0)
                dur = (
                    float(end) - float(start) if isinstance(start, int | float) and isinstance(end, int | float) else 0
                )
                scored.append((float(seg["avg_logprob"]), max(dur, 1e-3)))
            if scored:
                mean = sum(lp * w for lp, w in scored) / sum(w for _, w in scored)
                confidence = min(1.0, max(0.0, math.exp(mean)))
        return payload["text"].strip(), confidence, details
