"""Getting the plan object out of a model's reply text, whatever shape the model chose.

Handled: a bare JSON object; JSON in a fenced block (```json or plain ```); reasoning prose around
it; GLM-4.1V-Thinking's ``<think>...</think><answer>...</answer>`` (with or without its box tokens).
Every failure is a list of problems that can be fed back to the model.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from typing import Any

from planners.spec import NODE_SPECS

_THINK = re.compile(r"<think>(.*?)(?:</think>|$)", re.DOTALL | re.IGNORECASE)
_ANSWER = re.compile(r"<answer>(.*?)(?:</answer>|$)", re.DOTALL | re.IGNORECASE)
_FENCE = re.compile(r"```[ \t]*([A-Za-z0-9_+-]*)[ \t]*\n(.*?)```", re.DOTALL)
_BOX_TOKENS = ("<|begin_of_box|>", "<|end_of_box|>")


class ExtractionError(ValueError):
    """No usable JSON plan in a reply; ``problems`` says what was found instead."""

    def __init__(self, problems: list[str]) -> None:
        self.problems = problems
        super().__init__("; ".join(problems))


@dataclass
class Extracted:
    """What a reply contained: the reasoning text and the plan object (``tree`` or ``error``)."""

    reasoning: str
    tree: Any | None
    error: str | None
    answer_text: str
    """The reply without its thinking part (what goes back into the conversation)."""


def split_thinking(text: str) -> tuple[str, str]:
    """Return (thinking, answer) for replies in the ``<think>``/``<answer>`` form; else ("", text)."""
    for token in _BOX_TOKENS:
        text = text.replace(token, "")
    thinking = " ".join(m.group(1).strip() for m in _THINK.finditer(text)).strip()
    answers = [m.group(1).strip() for m in _ANSWER.finditer(text)]
    if answers:
        return thinking, "\n".join(answers)
    if thinking:
        return thinking, _THINK.sub("", text).strip()
    return "", text.strip()


def _json_candidates(text: str) -> tuple[list[tuple[Any, int, int]], list[str]]:
    """Every top-level JSON object in ``text`` (fenced blocks first), with its span; and parse errors."""
    found: list[tuple[Any, int, int]] = []
    errors: list[str] = []
    fenced = list(_FENCE.finditer(text))
    for m in fenced:
        lang, body = m.group(1).lower(), m.group(2).strip()
        if lang not in ("", "json", "jsonc", "json5") or not body.startswith(("{", "[")):
            continue
        try:
            found.append((json.loads(body), m.start(), m.end()))
        except json.JSONDecodeError as exc:
            errors.append(f"the fenced JSON block is not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}")
    if found:
        return found, errors
    decoder = json.JSONDecoder()
    i = text.find("{")
    while i != -1:
        try:
            value, end = decoder.raw_decode(text, i)
        except json.JSONDecodeError as exc:
            if not errors:
                errors.append(f"the JSON object is not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}")
            i = text.find("{", i + 1)
            continue
        if isinstance(value, dict):
            found.append((value, i, end))
        i = text.find("{", end)
    return found, errors


def _looks_like_plan(obj: Any) -> bool:
    if not isinstance(obj, dict):
        return False
    kind = obj.get("type")  # a model may write anything here, a list included (unhashable)
    return "tree" in obj or "error" in obj or (isinstance(kind, str) and kind in NODE_SPECS)


def extract_plan(text: str) -> Extracted:
    """Find the plan object in ``text``; raise ``ExtractionError`` listing what went wrong."""
    if not text or not text.strip():
        raise ExtractionError(["the reply is empty; give the reasoning and then one JSON object"])
    thinking, answer = split_thinking(text)
    candidates, errors = _json_candidates(answer)
    plans = [c for c in candidates if _looks_like_plan(c[0])]
    if not plans:
        if errors:
            raise ExtractionError(errors)
        if candidates:
            keys = sorted(candidates[-1][0]) if isinstance(candidates[-1][0], dict) else []
            raise ExtractionError(
                [
                    f"the JSON object has no 'tree' (its keys: {', '.join(keys) or 'none'}); reply with {{'reasoning': ..., 'tree': ...}}"
                ]
            )
        raise ExtractionError(["no JSON object found in the reply; end the reply with one JSON object"])
    obj, start, _end = plans[-1]
    prose = answer[:start].strip()
    if "tree" in obj or "error" in obj:
        reasoning = obj.get("reasoning")
        reasoning = reasoning if isinstance(reasoning, str) and reasoning.strip() else ""
        tree = obj.get("tree")
        error = obj.get("error") if tree is None else None
        if tree is None and not error:
            raise ExtractionError(["the reply's 'tree' is missing or null; give a tree, or an 'error' saying why not"])
    else:
        reasoning, tree, error = "", obj, None
    reasoning = "\n".join(p for p in (thinking, prose, reasoning) if p)
    return Extracted(
        reasoning=reasoning.strip(),
        tree=tree,
        error=str(error) if error else None,
        answer_text=answer,
    )
