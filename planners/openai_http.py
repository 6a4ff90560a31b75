"""What every OpenAI-compatible HTTP client here shares (the VLM planner, the transcription
backend): endpoint URLs, key redaction, replies read under a size and time cap, and the retry
loop (transient statuses and transport errors retried with capped exponential backoff that
honours ``Retry-After``; 401/403 explained; anything else an error of the caller's type)."""

from __future__ import annotations

import email.utils
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import httpx

log = logging.getLogger(__name__)

REDACTED = "***"
TRANSIENT_STATUS = frozenset({408, 425, 429, 500, 502, 503, 504})

RETRY_NOW = object()
"""Returned by an attempt that changed its own request (e.g. dropped an option the server refused)
and wants to be sent again at once, without counting as a failed try."""


class TransientHTTPError(Exception):
    """A failure worth retrying after a pause (``delay`` from Retry-After when the server gave one)."""

    def __init__(self, message: str, delay: float | None = None) -> None:
        super().__init__(message)
        self.delay = delay


def endpoint_url(base_url: str, path: str) -> str:
    """``http://host:port`` / ``.../v1`` / ``.../v1/<path>`` -> the full ``/v1/<path>`` endpoint."""
    url = base_url.strip().rstrip("/")
    if url.endswith("/" + path):
        return url
    if url.endswith("/v1"):
        return f"{url}/{path}"
    return f"{url}/v1/{path}"


def parse_retry_after(value: str | None) -> float | None:
    """Seconds to wait from a ``Retry-After`` header (delta-seconds or an HTTP date); None if absent."""
    if not value:
        return None
    value = value.strip()
    try:
        return max(0.0, float(value))
    except ValueError:
        pass
    try:
        when = email.utils.parsedate_to_datetime(value)
    except (TypeError, ValueError):
        return None
    return max(0.0, when.timestamp() - time.time())


@dataclass
class OpenAIEndpoint:
    """One server endpoint as a client sees it. ``what`` names it in messages ("the VLM server"),
    ``error`` is the exception type the caller's users catch, ``key_env`` where the key came from."""

    url: str
    what: str
    error: type[Exception]
    key_env: str
    api_key: str | None = None
    timeout_s: float = 60.0
    max_reply_bytes: int = 4_000_000
    http_retries: int = 2
    backoff_s: float = 1.0
    backoff_max_s: float = 16.0
    retry_after_max_s: float = 30.0
    transport: httpx.BaseTransport | None = None
    sleep: Callable[[float], None] = field(default=time.sleep)

    def redact(self, text: str) -> str:
        """``text`` with the API key replaced by ``***`` (for every message and log line)."""
        return text.replace(self.api_key, REDACTED) if self.api_key else text

    def snippet(self, data: bytes, n: int = 300) -> str:
        return self.redact(data[:n].decode("utf-8", errors="replace")).strip()

    def headers(self) -> dict[str, str]:
        headers = {"Accept": "application/json"}
        if self.api_key:
            headers["Authorization"] = f"Bearer {self.api_key}"
        return headers

    def client(self) -> httpx.Client:
        return httpx.Client(timeout=httpx.Timeout(self.timeout_s), transport=self.transport, follow_redirects=False)

    def post_once(self, client: httpx.Client, **request: Any) -> tuple[int, httpx.Headers, bytes]:
        """One POST (``request``: httpx's ``json=`` or ``data=``/``files=``): status, headers and
        the body, read under the size cap and the time limit."""
        started = time.monotonic()
        try:
            with client.stream("POST", self.url, headers=self.headers(), **request) as response:
                declared = response.headers.get("content-length")
                if declared and declared.isdigit() and int(declared) > self.max_reply_bytes:
                    raise self.error(
                        f"{self.what}'s reply is {int(declared)} bytes, over the {self.max_reply_bytes}-byte cap "
                        "(raise max_reply_bytes if a reply that large is expected)"
                    )
                chunks: list[bytes] = []
                size = 0
                for chunk in response.iter_bytes():
                    size += len(chunk)
                    if size > self.max_reply_bytes:
                        raise self.error(
                            f"{self.what}'s reply exceeded the {self.max_reply_bytes}-byte cap; stopped reading "
                            "(raise max_reply_bytes if a reply that large is expected)"
                        )
                    if time.monotonic() - started > self.timeout_s:
                        raise TransientHTTPError(f"{self.what} took longer than {self.timeout_s:g} s to send its reply")
                    chunks.append(chunk)
                return response.status_code, response.headers, b"".join(chunks)
        except httpx.TimeoutException:
            raise TransientHTTPError(f"{self.what} did not answer within {self.timeout_s:g} s") from None
        except httpx.TransportError as exc:
            raise TransientHTTPError(
                f"could not reach {self.what} at {self.redact(self.url)}: {self.redact(str(exc))}"
            ) from None

    def refuse(self, status: int, headers: httpx.Headers, data: bytes) -> None:
        """Raise for a non-200 reply: transient (retried), 401/403 (check the key), else final."""
        if status in (401, 403):
            raise self.error(
                f"{self.what} refused the request with HTTP {status}: check the API key ({self.key_env}) "
                f"and the model name; server said: {self.snippet(data)}"
            )
        if status in TRANSIENT_STATUS or status >= 500:
            delay = parse_retry_after(headers.get("retry-after"))
            raise TransientHTTPError(f"{self.what} answered HTTP {status}: {self.snippet(data, 160)}", delay)
        raise self.error(f"{self.what} answered HTTP {status}: {self.snippet(data)}")

    def with_retries(self, attempt: Callable[[], Any]) -> Any:
        """Call ``attempt`` until it returns something other than ``RETRY_NOW``; a
        ``TransientHTTPError`` is retried ``http_retries`` times after a pause, then given up."""
        failures = 0
        while True:
            try:
                result = attempt()
            except TransientHTTPError as exc:
                if failures >= self.http_retries:
                    raise self.error(f"{exc} (gave up after {failures + 1} tries)") from None
                if exc.delay is not None:
                    pause = min(exc.delay, self.retry_after_max_s)
                else:
                    pause = min(self.backoff_s * (2**failures), self.backoff_max_s)
                log.warning("%s; retrying in %.2f s (try %d of %d)", exc, pause, failures + 2, self.http_retries + 1)
                self.sleep(pause)
                failures += 1
                continue
            if result is not RETRY_NOW:
                return result
