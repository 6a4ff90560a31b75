"""The offline planner's instruction grammar: a sentence -> an ordered list of intents.

Ordering: sentences, then clauses split at ordering words ("then", "and then", "after that",
"afterwards", "next", "finally", "first ... then", "followed by"), with "before" / "after" /
"once" reordering their two sides. Inside a clause, pieces split at "and" and commas; a piece
that names nothing joins its neighbour when it only refers back ("throw it away"). Each piece is
matched either to a single-step ability by pattern (drive to a pose, home the arms, open a
gripper, come back) or to the task whose cue words score highest (``recipes.RECIPES``).
Consecutive pieces of the same task merge into one intent.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any

from planners.recipes import COLOURS, MIN_SCORE, RECIPES, SYNONYMS, Recipe

FILLER = frozenset(
    {
        "a",
        "an",
        "the",
        "to",
        "of",
        "on",
        "in",
        "into",
        "onto",
        "from",
        "with",
        "up",
        "it",
        "its",
        "them",
        "they",
        "their",
        "this",
        "that",
        "these",
        "those",
        "please",
        "robot",
        "now",
        "for",
        "me",
        "my",
        "you",
        "your",
        "can",
        "could",
        "would",
        "will",
        "kindly",
        "just",
        "go",
        "ahead",
        "and",
        "then",
        "also",
        "all",
        "each",
        "every",
        "one",
        "ones",
        "some",
        "there",
        "here",
        "over",
        "off",
        "out",
        "away",
        "down",
        "at",
        "by",
        "is",
        "are",
        "be",
        "do",
        "thing",
        "things",
        "quickly",
        "carefully",
        "gently",
        "slowly",
        "nicely",
        "again",
        "too",
        "as",
        "well",
        "sure",
        "ok",
        "okay",
        "hey",
        "let",
        "us",
        "lets",
        "let's",
        "i",
        "want",
        "need",
        "like",
    }
)
_PRONOUNS = frozenset({"it", "them", "they", "one", "ones", "those", "these", "that", "this", "everything"})

_ORDER_WORDS = (
    "and then",
    "and after that",
    "after that",
    "after this",
    "afterwards",
    "afterward",
    "and finally",
    "finally",
    "lastly",
    "and next",
    "next",
    "subsequently",
    "followed by",
    "and when done",
    "when done",
    "when you are done",
    "once done",
    "once that is done",
    "then",
)
_SPLIT_ORDER = re.compile(r"\s*,?\s*\b(?:" + "|".join(re.escape(w) for w in _ORDER_WORDS) + r")\b\s*,?\s*")
_FIRST = re.compile(r"^(?:first(?:ly)?|to begin with|to start(?: with)?|start by|begin by)\b[\s,]*")
_LEADING_BEFORE = re.compile(r"^before\s+(.+?)\s*,\s*(.+)$")
_LEADING_AFTER = re.compile(r"^(?:after|once|when)\s+(.+?)\s*,\s*(.+)$")
_MID_BEFORE = re.compile(r"^(.+?)\s+before\s+(?:you\s+)?(.+)$")
_MID_AFTER = re.compile(r"^(.+?)\s+after\s+(?:you\s+(?:have\s+)?)?(.+)$")
_NUMBER = r"-?\d+(?:\.\d+)?"
_LABELLED = re.compile(
    r"\b(x|y|theta|heading|yaw|angle|facing)\s*(?:=|:|is|of|at)?\s*("
    + _NUMBER
    + r")\s*(degrees|degree|deg|rad|radians)?\b"
)
_HAND_X_OVER = re.compile(r"\b(?:hand|handing|hands|pass|passing)\s+(?:\w+\s+){0,3}?over\b")


def _phrase_table() -> list[tuple[re.Pattern[str], str]]:
    pairs = [(p, canon) for canon, words in SYNONYMS.items() for p in words]
    pairs.sort(key=lambda pc: -len(pc[0]))
    return [(re.compile(r"\b" + re.escape(p) + r"(?:s|es)?\b"), canon) for p, canon in pairs]


_PHRASES = _phrase_table()


def normalise(text: str) -> str:
    """Lower case, plain quotes, ``(1.0, 2.0)`` and ``x=1`` kept intact, other punctuation spaced out."""
    t = text.lower().replace("\u2019", "'").replace("\u00b0", " degrees ")
    t = re.sub(r"\((\s*" + _NUMBER + r")\s*,\s*(" + _NUMBER + r")(?:\s*,\s*(" + _NUMBER + r"))?\s*\)", _tuple, t)
    t = re.sub(r"(?<=\d)\s*,\s*(?=-?\d)", " ", t)  # "1.0, 2.0" -> "1.0 2.0"
    t = re.sub(r"[^a-z0-9.,;:!?=\-' ]", " ", t)
    t = re.sub(r"(?<![\d])\.(?!\d)", " . ", t)
    t = re.sub(r"\s+", " ", t)
    return t.strip()


def _tuple(m: re.Match[str]) -> str:
    return " ".join(g.strip() for g in m.groups() if g)


def canonical_words(text: str) -> list[str]:
    """Words of a piece with synonyms replaced by their canonical word (plurals folded)."""
    t = _HAND_X_OVER.sub(" handover ", text)
    for pattern, canon in _PHRASES:
        t = pattern.sub(f" {canon} ", t)
    out = []
    for w in re.findall(r"[a-z]+|" + _NUMBER, t):
        out.append(_singular(w))
    return out


_CANON = set(SYNONYMS) | {w for r in RECIPES for w in r.cues}
_VOCAB = _CANON | {"arm", "gripper", "hand", "finger", "claw", "pose", "position"}


def _singular(w: str) -> str:
    if w in _VOCAB or len(w) <= 3:
        return w
    for suffix, repl in (("ches", "ch"), ("shes", "sh"), ("ies", "y"), ("es", ""), ("s", "")):
        if w.endswith(suffix) and (w[: -len(suffix)] + repl) in _VOCAB:
            return w[: -len(suffix)] + repl
    return w


@dataclass
class Intent:
    """One thing the instruction asks for: a task (a recipe) or a single step with arguments."""

    kind: str
    """A recipe name, or one of the single-step kinds: move_base, home_arms, open_gripper, return_to_start."""
    text: str
    args: dict[str, Any] = field(default_factory=dict)
    colours: list[str] = field(default_factory=list)
    rivals: list[str] = field(default_factory=list)
    """Other recipes that scored close to this one (for scene-based disambiguation)."""
    tied: list[str] = field(default_factory=list)
    """Rivals that scored exactly as high: without the scene to decide, the piece is ambiguous."""
    scores: dict[str, float] = field(default_factory=dict)

    @property
    def is_task(self) -> bool:
        return any(r.name == self.kind for r in RECIPES)


@dataclass
class Parsed:
    """What the grammar made of an instruction: intents in order, and the parts it could not use."""

    intents: list[Intent]
    unmatched: list[str]
    clauses: list[str]
    negated: list[str] = field(default_factory=list)
    """Clauses that say what not to do; the grammar plans only what to do, so these are refused."""

    def hints(self) -> dict[str, list[str]]:
        """For each unmatched part, the tasks its words point to without naming one clearly."""
        out: dict[str, list[str]] = {}
        for part in self.unmatched:
            words = canonical_words(part)
            near = [r.name for r in RECIPES if score(words, r) > 0]
            if near:
                out[part] = near
        return out


def split_clauses(text: str) -> list[str]:
    """Sentences and ordering words -> clauses in execution order."""
    out: list[str] = []
    for sentence in re.split(r"\s*(?:(?<!\d)\.(?!\d)|[;!?])+\s*", text):
        sentence = sentence.strip(" ,")
        if sentence:
            out.extend(_order(sentence, depth=0))
    return [c for c in out if c]


def _order(sentence: str, depth: int) -> list[str]:
    s = _FIRST.sub("", sentence.strip(" ,"))
    if depth > 4 or not s:
        return [s] if s else []
    m = _LEADING_BEFORE.match(s)
    if m:
        return _order(m.group(2), depth + 1) + _order(m.group(1), depth + 1)
    m = _LEADING_AFTER.match(s)
    if m and not m.group(1).startswith(("that", "this")):
        return _order(m.group(1), depth + 1) + _order(m.group(2), depth + 1)
    parts = [p.strip(" ,") for p in _SPLIT_ORDER.split(s)]
    parts = [p for p in parts if p]
    if parts != [s]:
        return [c for p in parts for c in _order(p, depth + 1)]
    m = _MID_BEFORE.match(s)
    if m:
        return _order(m.group(1), depth + 1) + _order(m.group(2), depth + 1)
    m = _MID_AFTER.match(s)
    if m:
        return _order(m.group(2), depth + 1) + _order(m.group(1), depth + 1)
    return [s]


def _numbers(text: str) -> list[float]:
    return [float(v) for v in re.findall(r"(?<![a-z])" + _NUMBER, text)]


def _pose_args(text: str) -> dict[str, float] | None:
    labelled: dict[str, float] = {}
    rest = text
    for m in _LABELLED.finditer(text):
        key = m.group(1)
        value = float(m.group(2))
        if key in ("theta", "heading", "yaw", "angle", "facing"):
            if (m.group(3) or "").startswith("deg") or (m.group(3) is None and abs(value) > 2 * math.pi):
                value = math.radians(value)
            key = "theta"
        labelled[key] = value
        rest = rest.replace(m.group(0), " ")
    loose = _numbers(rest)
    for key in ("x", "y", "theta"):
        if key not in labelled and loose:
            labelled[key] = loose.pop(0)
    if "x" not in labelled or "y" not in labelled:
        return None
    return labelled


def _step_intent(piece: str, words: list[str]) -> Intent | None:
    """Single-step abilities recognised by pattern; None when the piece is not one of them."""
    ws = set(words)
    if "arm" in ws and ws & {"home", "park", "retract", "reset", "rest", "neutral", "start", "initial", "stow", "tuck"}:
        return Intent(kind="home_arms", text=piece)
    if ws & {"open", "release"} and ws & {"gripper", "hand", "claw", "finger", "fingers", "grippers", "hands"}:
        arms = [a for a in ("left", "right") if a in ws] or ["left", "right"]
        if "both" in ws:
            arms = ["left", "right"]
        return Intent(kind="open_gripper", text=piece, args={"arms": arms})
    motion = {"move", "drive", "go", "navigate", "roll", "head", "travel", "base", "position"}
    if ws & motion and len(_numbers(piece)) >= 2:
        pose = _pose_args(piece)
        if pose is not None:
            return Intent(kind="move_base", text=piece, args=pose)
    if re.search(
        r"\b(?:come|go|head|drive|move|get|roll)\s+(?:straight\s+)?back\b|\breturn(?:\s+to\b|\s*$)|"
        r"\bback\s+to\s+(?:the\s+)?(?:start|starting|initial|home|origin|beginning)|\bgo\s+home\b",
        piece,
    ):
        return Intent(kind="return_to_start", text=piece)
    return None


def score(words: list[str], recipe: Recipe) -> float:
    total = 0.0
    seen: set[str] = set()
    for w in words:
        key = "colour" if w in COLOURS else w
        if key in recipe.cues and (key not in seen or key == "colour"):
            total += recipe.cues[key]
            seen.add(key)
    return total


def _task_intent(piece: str, words: list[str]) -> Intent | None:
    scores = {r.name: score(words, r) for r in RECIPES}
    best = max(scores, key=lambda k: scores[k])
    if scores[best] < MIN_SCORE:
        return None
    rivals = [k for k, v in scores.items() if k != best and v >= MIN_SCORE and scores[best] - v < 1.0]
    tied = [k for k in rivals if scores[k] == scores[best]]
    colours = [w for w in words if w in COLOURS]
    return Intent(kind=best, text=piece, colours=colours, rivals=rivals, tied=tied, scores=scores)


def _content(words: list[str]) -> list[str]:
    return [w for w in words if w not in FILLER and not w.endswith("ly")]


def parse_piece(piece: str) -> Intent | None:
    words = canonical_words(piece)
    return _step_intent(piece, words) or _task_intent(piece, words)


def _pieces(clause: str) -> list[str]:
    return [p.strip() for p in re.split(r"\s*,\s*|\s+and\s+|\s+as well as\s+|\s+plus\s+", clause) if p.strip()]


def parse_clause(clause: str) -> tuple[list[Intent], list[str]]:
    """Intents of one clause in order, and the pieces of it that name nothing."""
    whole = parse_piece(clause)
    pieces = _pieces(clause)
    if len(pieces) <= 1:
        if whole is None and _content(canonical_words(clause)):
            return [], [clause]
        return ([whole] if whole else []), []
    intents: list[Intent] = []
    pending: list[str] = []  # leading pieces that refer forward ("pick it up and ...")
    unmatched: list[str] = []
    for piece in pieces:
        got = parse_piece(piece)
        words = canonical_words(piece)
        if got is None:
            content = _content(words)
            if not content:
                continue
            if set(words) & _PRONOUNS or len(content) <= 2:
                if intents:
                    intents[-1].text += f" and {piece}"
                    intents[-1].colours += [w for w in words if w in COLOURS and w not in intents[-1].colours]
                else:
                    pending.append(piece)
                continue
            if intents and intents[-1].is_task and not (set(content) - _CANON - FILLER - set(COLOURS)):
                intents[-1].text += f" and {piece}"
                continue
            unmatched.append(piece)
            continue
        if pending:
            got.text = " and ".join([*pending, got.text])
            pending = []
        intents.append(got)
    if pending and not intents:
        if whole is not None:
            return [whole], []
        return [], [" and ".join(pending)]
    if not intents and whole is not None:
        return [whole], []
    return intents, unmatched


def merge(intents: list[Intent]) -> list[Intent]:
    """Consecutive pieces of the same task become one intent (colours pooled)."""
    out: list[Intent] = []
    for it in intents:
        prev = out[-1] if out else None
        if prev is not None and prev.kind == it.kind and (it.is_task or prev.args == it.args):
            prev.text += f", {it.text}"
            prev.colours += [c for c in it.colours if c not in prev.colours]
            continue
        if prev is not None and it.kind != prev.kind and it.is_task and prev.is_task and prev.kind in it.rivals:
            # "clean the table" after "clean up the trash": a close call resolves toward the task already named
            prev.text += f", {it.text}"
            continue
        out.append(it)
    return out


def parse_instruction(text: str) -> Parsed:
    """The intents an instruction asks for, in execution order."""
    norm = normalise(text)
    clauses = split_clauses(norm)
    intents: list[Intent] = []
    unmatched: list[str] = []
    negated: list[str] = []
    for clause in clauses:
        if _NEGATION.search(clause):
            negated.append(clause)
            continue
        got, missed = parse_clause(clause)
        intents.extend(got)
        unmatched.extend(missed)
    return Parsed(intents=merge(intents), unmatched=unmatched, clauses=clauses, negated=negated)


_NEGATION = re.compile(r"\b(?:not|never|don't|dont|do not|no need to|avoid|stop|skip)\b|n't\b")


STEP_KINDS = ("move_base", "home_arms", "open_gripper", "return_to_start")
