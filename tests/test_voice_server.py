"""The transcription-server backend against a real HTTP server on 127.0.0.1 that parses the upload.

The server reads the multipart form as a transcription server would (``file``, ``model``,
``response_format``, ...), records what it got, and answers with a scripted reply per request:
a transcription, an error status, malformed JSON, or nothing for longer than the client waits.
"""

from __future__ import annotations

import io
import json
import logging
import threading
import time
import wave
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from email.parser import BytesParser
from email.policy import HTTP
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from planners.speech import Audio, NotUnderstood, ServerRecognizer, SpeechError, check_transcript, read_wav

VOICE = Path(__file__).parent / "data" / "voice"
KEY = "sk-test-secret-0123456789"


@dataclass
class Reply:
    status: int = 200
    body: bytes = b""
    delay_s: float = 0.0
    headers: dict[str, str] = field(default_factory=dict)


@dataclass
class Upload:
    """What the server parsed out of one request."""

    path: str
    headers: dict[str, str]
    fields: dict[str, str]
    file_name: str
    file_type: str
    wav: bytes


class TranscriptionServer:
    """A threaded ``/v1/audio/transcriptions`` server answering scripted replies in order."""

    def __init__(self) -> None:
        self.replies: deque[Reply] = deque()
        self.uploads: list[Upload] = []
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args: Any) -> None:
                pass

            def do_POST(self) -> None:
                length = int(self.headers.get("Content-Length", "0"))
                body = self.rfile.read(length)
                msg = BytesParser(policy=HTTP).parsebytes(
                    f"Content-Type: {self.headers['Content-Type']}\r\n\r\n".encode() + body
                )
                fields: dict[str, str] = {}
                file_name, file_type, wav = "", "", b""
                for part in msg.iter_parts():
                    name = part.get_param("name", header="content-disposition")
                    payload = part.get_payload(decode=True) or b""
                    if part.get_filename():
                        file_name, file_type, wav = part.get_filename() or "", part.get_content_type(), payload
                    else:
                        fields[str(name)] = payload.decode()
                outer.uploads.append(Upload(self.path, dict(self.headers), fields, file_name, file_type, wav))
                reply = outer.replies.popleft() if outer.replies else Reply(500, b"no reply scripted")
                if reply.delay_s:
                    time.sleep(reply.delay_s)
                try:
                    self.send_response(reply.status)
                    for k, v in reply.headers.items():
                        self.send_header(k, v)
                    self.send_header("Content-Type", "application/json")
                    self.send_header("Content-Length", str(len(reply.body)))
                    self.end_headers()
                    self.wfile.write(reply.body)
                except (BrokenPipeError, ConnectionResetError):
                    pass

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)
        self.thread.start()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture
def server() -> Iterator[TranscriptionServer]:
    s = TranscriptionServer()
    yield s
    s.close()


@pytest.fixture
def audio() -> Audio:
    return read_wav(VOICE / "clean_trash_please_us.wav")


def _recognizer(server: TranscriptionServer, **kw: Any) -> ServerRecognizer:
    kw.setdefault("timeout_s", 5.0)
    kw.setdefault("sleep", lambda s: None)
    return ServerRecognizer(server.url, "whisper-1", KEY, prompt="Robot commands.", **kw)


def _verbose(text: str, logprob: float = -0.1) -> bytes:
    return json.dumps(
        {
            "text": text,
            "language": "english",
            "duration": 1.5,
            "segments": [{"start": 0.0, "end": 1.5, "avg_logprob": logprob}],
        }
    ).encode()


def test_uploads_a_16k_mono_wav_as_multipart_and_reads_verbose_json(
    server: TranscriptionServer, audio: Audio, caplog: pytest.LogCaptureFixture
) -> None:
    server.replies.append(Reply(body=_verbose(" Please clean up the trash.")))
    rec = _recognizer(server)
    with caplog.at_level(logging.DEBUG):
        t = rec.transcribe(audio)
    assert t.text == "Please clean up the trash."
    assert t.confidence == pytest.approx(np.exp(-0.1), abs=1e-3)
    assert t.duration_s == pytest.approx(audio.duration_s)
    up = server.uploads[0]
    assert up.path == "/v1/audio/transcriptions"
    assert up.fields["model"] == "whisper-1"
    assert up.fields["response_format"] == "verbose_json"
    assert up.fields["language"] == "en" and up.fields["prompt"] == "Robot commands."
    assert up.headers["Authorization"] == f"Bearer {KEY}"
    assert up.file_name.endswith(".wav") and up.file_type == "audio/wav"
    with wave.open(io.BytesIO(up.wav)) as w:
        assert (w.getframerate(), w.getnchannels(), w.getsampwidth()) == (16000, 1, 2)
        assert w.getnframes() == len(audio.samples)
    assert KEY not in caplog.text and KEY not in repr(rec) and KEY not in json.dumps(t.to_dict())


def test_spoken_numbers_become_digits_for_the_planner(server: TranscriptionServer, audio: Audio) -> None:
    server.replies.append(
        Reply(body=json.dumps({"text": "drive to x one point five y minus zero point five"}).encode())
    )
    t = _recognizer(server).transcribe(audio)
    assert t.text == "drive to x 1.5 y -0.5"
    assert t.confidence is None  # plain json carries no log-probabilities


def test_a_server_that_refuses_verbose_json_is_asked_for_json(server: TranscriptionServer, audio: Audio) -> None:
    server.replies.extend(
        [Reply(400, b'{"error": "unsupported response_format"}'), Reply(body=b'{"text": "wipe the table"}')]
    )
    t = _recognizer(server).transcribe(audio)
    assert t.text == "wipe the table"
    assert [u.fields["response_format"] for u in server.uploads] == ["verbose_json", "json"]


def test_transient_errors_are_retried_then_reported(server: TranscriptionServer, audio: Audio) -> None:
    server.replies.extend([Reply(503, b"busy", headers={"Retry-After": "0"}), Reply(body=_verbose("home the arms"))])
    assert _recognizer(server).transcribe(audio).text == "home the arms"
    server.replies.extend([Reply(500, b"boom")] * 3)
    with pytest.raises(SpeechError, match=r"HTTP 500.*gave up after 3 tries"):
        _recognizer(server, http_retries=2).transcribe(audio)


def test_a_wrong_key_is_a_clear_error_without_the_key(server: TranscriptionServer, audio: Audio) -> None:
    server.replies.append(Reply(401, json.dumps({"error": f"invalid key {KEY}"}).encode()))
    with pytest.raises(SpeechError, match="HTTP 401: check the API key") as info:
        _recognizer(server).transcribe(audio)
    assert KEY not in str(info.value) and "***" in str(info.value)


@pytest.mark.parametrize(
    "body",
    [b'{"text": "wipe the ta', b"[1, 2, 3]", b'{"transcript": "wipe the table"}', b"<html>bad gateway</html>"],
)
def test_malformed_replies_are_refused_with_what_came_back(
    server: TranscriptionServer, audio: Audio, body: bytes
) -> None:
    server.replies.append(Reply(body=body))
    with pytest.raises(SpeechError, match="not a transcription|no 'text' field"):
        _recognizer(server).transcribe(audio)


def test_a_slow_server_times_out_with_a_clear_error(server: TranscriptionServer, audio: Audio) -> None:
    server.replies.extend([Reply(body=_verbose("wipe the table"), delay_s=2.0)] * 2)
    started = time.monotonic()
    with pytest.raises(SpeechError, match=r"did not answer within 0.5 s \(gave up after 2 tries\)"):
        _recognizer(server, timeout_s=0.5, http_retries=1).transcribe(audio)
    assert time.monotonic() - started < 1.9


def test_an_unreachable_server_and_a_missing_url_are_clear_errors(
    audio: Audio, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("ROBOMATCH_STT_BASE_URL", raising=False)
    with pytest.raises(SpeechError, match="ROBOMATCH_STT_BASE_URL"):
        ServerRecognizer()
    rec = ServerRecognizer("http://127.0.0.1:9/v1", prompt="", http_retries=0, timeout_s=1.0)
    with pytest.raises(SpeechError, match="could not reach the transcription server"):
        rec.transcribe(audio)


def test_url_model_and_key_come_from_the_environment(
    server: TranscriptionServer, audio: Audio, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("ROBOMATCH_STT_BASE_URL", server.url + "/audio/transcriptions")
    monkeypatch.setenv("ROBOMATCH_STT_MODEL", "large-v3")
    monkeypatch.setenv("ROBOMATCH_STT_API_KEY", KEY)
    server.replies.append(Reply(body=b'{"text": "come back to the start"}'))
    rec = ServerRecognizer(prompt="")
    assert rec.transcribe(audio).text == "come back to the start"
    assert server.uploads[0].fields["model"] == "large-v3"
    assert server.uploads[0].headers["Authorization"] == f"Bearer {KEY}"
    assert "***" in repr(rec) and KEY not in repr(rec)


def test_an_empty_transcript_is_refused_not_planned(server: TranscriptionServer, audio: Audio) -> None:
    server.replies.append(Reply(body=b'{"text": "  "}'))
    t = _recognizer(server).transcribe(audio)
    with pytest.raises(NotUnderstood, match="heard nothing") as info:
        check_transcript(t, 0.4, ["clean up the trash"])
    assert info.value.abilities == ["clean up the trash"]
