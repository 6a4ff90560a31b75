"""VLMPlanner: plans with any server speaking the OpenAI chat-completions protocol, over httpx.

That covers vLLM or SGLang serving GLM-4.1V or Qwen-VL, Ollama, and hosted APIs. The reply is
validated against the skill library; validation problems go back to the model as a new user turn
for a bounded number of retries. Transport trouble (429, 5xx, connection errors, timeouts) is
retried with capped exponential backoff that honours ``Retry-After``. The API key is sent only in
the ``Authorization`` header and is redacted from logs, exceptions and everything kept in a ``Plan``.
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Callable
from typing import Any

import httpx

from planners.base import Image, Plan, PlanContext, PlanError, check_instruction, check_tree
from planners.extract import ExtractionError, extract_plan, split_thinking
from planners.openai_http import REDACTED, RETRY_NOW, OpenAIEndpoint, endpoint_url
from planners.prompts import encode_image, feedback_message, response_format, system_prompt, user_message
from planners.spec import AnyNode, TreeSpecError, tree_from_json, tree_to_json
from skills.library import SkillLibrary

log = logging.getLogger(__name__)

ENV_BASE_URL = "ROBOMATCH_VLM_BASE_URL"
ENV_MODEL = "ROBOMATCH_VLM_MODEL"
ENV_API_KEY = "ROBOMATCH_VLM_API_KEY"


def chat_completions_url(base_url: str) -> str:
    """``http://host:8000`` / ``.../v1`` / ``.../v1/chat/completions`` -> the chat-completions endpoint."""
    return endpoint_url(base_url, "chat/completions")


class VLMPlanner:
    """A planner backed by a vision-language model behind an OpenAI-compatible HTTP API."""

    name = "vlm"

    def __init__(
        self,
        base_url: str | None = None,
        model: str | None = None,
        api_key: str | None = None,
        timeout_s: float = 60.0,
        max_retries: int = 3,
        *,
        http_retries: int = 3,
        backoff_s: float = 1.0,
        backoff_max_s: float = 16.0,
        retry_after_max_s: float = 30.0,
        max_reply_bytes: int = 1_000_000,
        max_tokens: int = 8192,
        temperature: float = 0.0,
        use_response_format: bool = True,
        image_max_side: int = 768,
        image_max_bytes: int = 350_000,
        transport: httpx.BaseTransport | None = None,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        base = base_url or os.environ.get(ENV_BASE_URL)
        if not base:
            raise PlanError(
                f"no VLM server given: pass base_url (or --vlm-url) or set {ENV_BASE_URL}, "
                "e.g. http://127.0.0.1:8000/v1 for vLLM or http://127.0.0.1:11434/v1 for Ollama"
            )
        if max_retries < 0 or http_retries < 0:
            raise ValueError("max_retries and http_retries must be >= 0")
        if timeout_s <= 0:
            raise ValueError(f"timeout_s must be > 0, got {timeout_s}")
        self.http = OpenAIEndpoint(
            url=chat_completions_url(base),
            what="the VLM server",
            error=PlanError,
            key_env=ENV_API_KEY,
            api_key=api_key if api_key is not None else os.environ.get(ENV_API_KEY) or None,
            timeout_s=float(timeout_s),
            max_reply_bytes=max_reply_bytes,
            http_retries=http_retries,
            backoff_s=backoff_s,
            backoff_max_s=backoff_max_s,
            retry_after_max_s=retry_after_max_s,
            transport=transport,
            sleep=sleep,
        )
        self.url = self.http.url
        self.model = model or os.environ.get(ENV_MODEL) or None
        self.timeout_s = float(timeout_s)
        self.max_retries = max_retries
        self.max_tokens = max_tokens
        self.temperature = temperature
        self.use_response_format = use_response_format
        self.image_max_side = image_max_side
        self.image_max_bytes = image_max_bytes
        self._last_finish = ""

    def __repr__(self) -> str:
        key = REDACTED if self.http.api_key else None
        return f"VLMPlanner(url={self.redact(self.url)!r}, model={self.model!r}, api_key={key!r})"

    # -- secrets ------------------------------------------------------------------------------
    def redact(self, text: str) -> str:
        """``text`` with the API key replaced by ``***``."""
        return self.http.redact(text)

    def _redact_tree(self, tree: AnyNode) -> AnyNode:
        text = tree_to_json(tree, indent=None)
        clean = self.redact(text)
        return tree if clean == text else tree_from_json(clean)

    # -- HTTP -----------------------------------------------------------------------------------
    def _complete(self, client: httpx.Client, messages: list[dict[str, Any]]) -> tuple[str, str]:
        """One chat completion: (content, server-side reasoning text), with transport retries."""
        body: dict[str, Any] = {
            "model": self.model,
            "messages": messages,
            "temperature": self.temperature,
            "max_tokens": self.max_tokens,
        }
        if self.use_response_format:
            body["response_format"] = response_format()

        def attempt() -> object:
            status, headers, data = self.http.post_once(client, json=body)
            if status == 200:
                return self._content(data)
            if status in (400, 422) and "response_format" in body:
                log.warning(
                    "the VLM server refused response_format (HTTP %d: %s); retrying without it",
                    status,
                    self.http.snippet(data, 160),
                )
                body.pop("response_format")
                self.use_response_format = False
                return RETRY_NOW
            self.http.refuse(status, headers, data)
            return None  # not reached: refuse always raises

        content: tuple[str, str] = self.http.with_retries(attempt)
        return content

    def _content(self, data: bytes) -> tuple[str, str]:
        try:
            payload = json.loads(data)
            message = payload["choices"][0]["message"]
        except (json.JSONDecodeError, UnicodeDecodeError, KeyError, IndexError, TypeError):
            raise PlanError(
                "the VLM server's reply is not a chat completion (expected choices[0].message.content): "
                + self.http.snippet(data, 200)
            ) from None
        content = message.get("content") if isinstance(message, dict) else None
        if isinstance(content, list):  # content parts
            content = "".join(p.get("text", "") for p in content if isinstance(p, dict))
        thinking = ""
        if isinstance(message, dict):
            extra = message.get("reasoning_content") or message.get("reasoning")
            thinking = extra if isinstance(extra, str) else ""
        try:
            self._last_finish = str(payload["choices"][0].get("finish_reason") or "")
        except (AttributeError, TypeError):
            self._last_finish = ""
        return (content if isinstance(content, str) else ""), thinking

    def _resolve_model(self, client: httpx.Client) -> str:
        """The configured model, or the first one the server lists (vLLM serves one)."""
        if self.model:
            return self.model
        url = self.url.rsplit("/chat/completions", 1)[0] + "/models"
        try:
            response = client.get(url, headers=self.http.headers())
            ids = [m["id"] for m in response.json().get("data", [])] if response.status_code == 200 else []
        except (httpx.HTTPError, ValueError, KeyError, TypeError, AttributeError):
            ids = []
        if not ids:
            raise PlanError(f"no model given and the server lists none: pass model (or --vlm-model) or set {ENV_MODEL}")
        self.model = str(ids[0])
        log.info("using the server's model %s", self.model)
        return self.model

    # -- planning -------------------------------------------------------------------------------
    def plan(
        self,
        instruction: str,
        image: Image | None,
        library: SkillLibrary,
        context: PlanContext | None = None,
    ) -> Plan:
        """Ask the model; validate; feed problems back up to ``max_retries`` times; return a Plan."""
        text = check_instruction(instruction)
        image_url = None
        if image is not None:
            image_url = encode_image(image, self.image_max_side, self.image_max_bytes)
        messages: list[dict[str, Any]] = [
            {"role": "system", "content": system_prompt(library)},
            user_message(text, image_url, context),
        ]
        raws: list[str] = []
        last: list[str] = []
        with self.http.client() as client:
            self._resolve_model(client)
            for turn in range(self.max_retries + 1):
                log.info("asking %s (model %s), reply %d", self.redact(self.url), self.model, turn + 1)
                content, server_thinking = self._complete(client, messages)
                raw = self.redact(content if not server_thinking else f"<think>{server_thinking}</think>{content}")
                raws.append(raw)
                try:
                    got = extract_plan(raw)
                    if got.error is not None:
                        raise PlanError(
                            self.redact(f"the model declined to plan {text!r}: {got.error}"),
                            abilities=sorted(library.names()),
                        )
                    tree = self._redact_tree(check_tree(got.tree, library))
                except (ExtractionError, TreeSpecError) as exc:
                    last = list(exc.problems)
                    if self._last_finish == "length":
                        last.append(
                            f"the reply was cut off at max_tokens ({self.max_tokens}); keep the reasoning short"
                        )
                    log.warning("reply %d unusable: %s", turn + 1, "; ".join(last)[:500])
                    answer = split_thinking(raw)[1][:8000]
                    messages.append({"role": "assistant", "content": answer})
                    messages.append(feedback_message(last, library))
                    continue
                return Plan(tree=tree, reasoning=got.reasoning, raw="\n\n".join(raws), planner=self.name)
        raise PlanError(
            self.redact(f"the model gave no valid tree for {text!r} in {self.max_retries + 1} replies; the last one:"),
            problems=[self.redact(p) for p in last],
        )
