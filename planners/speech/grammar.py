"""The spoken-command grammar: what the offline planner understands, as a JSGF grammar.

Open-vocabulary recognition of short robot commands is poor (pocketsphinx heard "please clean
up the trash" as "please the smash"); constrained to the planner's own vocabulary it is good.
``command_grammar`` builds that grammar from the planner's data, not from a list of sentences:

- per task (``planners.recipes.RECIPES``): the task's verbs and nouns (its cue words and their
  ``SYNONYMS``) in ``verb [particle] noun-phrase [particle] [prepositional phrases]`` form, plus
  the recipe's own example sentence;
- the single-step abilities (home the arms, open a gripper, come back, drive to x .. y ..) in
  the phrasings the planner's patterns accept, with spoken numbers;
- the skill library's names read as words (``grasp_trash`` -> "grasp trash");
- up to three requests joined by ordering words ("then", "and then", "after that", ...), with
  a polite lead ("please", "robot").

Only tasks whose skills the library has are included, so the recogniser never offers what the
robot cannot do. ``spoken_to_text`` writes spoken numbers as the digits the planner reads
("minus zero point five" -> "-0.5"). The grammar is a small tree of nodes, so the same data
renders JSGF (dropping words the pronunciation dictionary lacks) and samples random sentences
(tests check that they are commands the planner maps).
"""

from __future__ import annotations

import logging
import random
import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from planners.recipes import COLOURS, RECIPES, STEP_SKILLS, SYNONYMS, Recipe, StepSkills
from skills.library import SkillLibrary

log = logging.getLogger(__name__)

GRAMMAR_NAME = "robomatch"

TASK_VERBS = frozenset({"throw", "dispose", "clean", "tidy", "handover", "insert", "wipe", "sort", "deliver"})
"""Canonical cue words that are actions; a recipe's other cue words are what it acts on or where."""
PLACE_CUES: dict[str, tuple[str, ...]] = {
    "bin": ("in", "into"),
    "otherhand": ("to",),
    "socket": ("in", "into"),
    "sponge": ("with",),
    "workbench": ("to", "on"),
    "tooltable": ("from",),
}
"""Cue words that name where (or with what) a task's objects go, with the prepositions they take."""
TABLE_PREPOSITIONS = ("on", "off", "from")
"""Every task happens at a table: "get rid of the garbage on the table"."""
_NOT_NOUNS = frozenset({"colour", "bycolour"})
FUNCTION_WORDS = frozenset(
    {"the", "a", "and", "then", "after", "that", "next", "finally", "please", "to", "into", "in", "on", "onto", "off"}
    | {"with", "from", "up", "over", "away", "out", "down", "by"}
)
"""Words that carry no request of their own: a fragment of only these after a whole command is no command."""

GENERIC_VERBS = ("pick up", "take")
"""Verbs any task's objects may take besides the task's own ("pick up the trash")."""
PLACING_VERBS = ("put", "place")
"""Verbs that need a place after the object: "put the peg in the hole", never just "put the peg"."""
SPLIT_PARTICLES = frozenset({"up", "over", "away", "out", "off", "down", "in"})
"""A two-word verb ending in one of these may also go round its object ("hand the cube over")."""
LEADS = ("please", "robot", "robot please", "can you", "could you", "could you please", "now")
JOINS = ("then", "and then", "and", "after that", "and after that", "next", "finally", "and finally")
"""Words between two requests; each is one the planner's grammar splits at (a test checks it)."""

_SMALL = [
    "zero",
    "one",
    "two",
    "three",
    "four",
    "five",
    "six",
    "seven",
    "eight",
    "nine",
    "ten",
    "eleven",
    "twelve",
    "thirteen",
    "fourteen",
    "fifteen",
    "sixteen",
    "seventeen",
    "eighteen",
    "nineteen",
]
_TENS = {"twenty": 20, "thirty": 30, "forty": 40, "fifty": 50, "sixty": 60, "seventy": 70, "eighty": 80, "ninety": 90}
_NUMBER_WORDS = {w: i for i, w in enumerate(_SMALL)}


# -- a small grammar tree: words, rule references, optional parts, alternatives, sequences --------


@dataclass(frozen=True)
class Word:
    text: str


@dataclass(frozen=True)
class Ref:
    name: str


@dataclass(frozen=True)
class Opt:
    child: Node


@dataclass(frozen=True)
class Seq:
    items: tuple[Node, ...]


@dataclass(frozen=True)
class Alt:
    options: tuple[Node, ...]
    weights: tuple[float, ...] | None = None
    """Prior weights of the options (JSGF ``/w/``); None: all alike."""


Node = Word | Ref | Opt | Seq | Alt

_TOKENS = re.compile(r"<[a-z_0-9]+>|/[0-9.]+/|[\[\]()|]|[a-z']+")


def parse(expr: str) -> Node:
    """A JSGF-style expansion (``a [b] (c | d) <rule>``) as a grammar tree."""
    tokens = _TOKENS.findall(expr.lower())
    node, pos = _alt(tokens, 0)
    if pos != len(tokens):
        raise ValueError(f"cannot parse {expr!r} at token {pos}: {tokens[pos:]}")
    return node


def _alt(tokens: list[str], pos: int) -> tuple[Node, int]:
    options: list[Node] = []
    weights: list[float] = []
    while True:
        weight = 1.0
        if pos < len(tokens) and tokens[pos].startswith("/"):
            weight = float(tokens[pos].strip("/"))
            pos += 1
        seq, pos = _seq(tokens, pos)
        options.append(seq)
        weights.append(weight)
        if pos < len(tokens) and tokens[pos] == "|":
            pos += 1
            continue
        break
    if len(options) == 1:
        return options[0], pos
    return Alt(tuple(options), tuple(weights) if any(w != 1.0 for w in weights) else None), pos


def _seq(tokens: list[str], pos: int) -> tuple[Node, int]:
    items: list[Node] = []
    while pos < len(tokens) and tokens[pos] not in ("|", "]", ")"):
        tok = tokens[pos]
        if tok in ("[", "("):
            inner, pos = _alt(tokens, pos + 1)
            want = "]" if tok == "[" else ")"
            if pos >= len(tokens) or tokens[pos] != want:
                raise ValueError(f"unbalanced {tok!r} in grammar expression")
            items.append(Opt(inner) if tok == "[" else inner)
            pos += 1
        elif tok == "<null>":
            items.append(Seq(()))
            pos += 1
        elif tok.startswith("<"):
            items.append(Ref(tok[1:-1]))
            pos += 1
        else:
            items.append(Word(tok))
            pos += 1
    return (items[0] if len(items) == 1 else Seq(tuple(items))), pos


def _one_of(phrases: Iterable[str]) -> Node:
    """Alternatives of plain phrases (duplicates dropped, order kept)."""
    opts = [parse(p) for p in dict.fromkeys(p.strip().lower() for p in phrases if p.strip())]
    if not opts:
        return Alt(())
    return opts[0] if len(opts) == 1 else Alt(tuple(opts))


def words_of(node: Node) -> set[str]:
    if isinstance(node, Word):
        return {node.text}
    if isinstance(node, Ref):
        return set()
    if isinstance(node, Opt):
        return words_of(node.child)
    parts = node.items if isinstance(node, Seq) else node.options
    return set().union(*(words_of(n) for n in parts)) if parts else set()


@dataclass
class CommandGrammar:
    """Named rules (``command`` is the public one), rendered as JSGF or sampled as sentences."""

    rules: dict[str, Node] = field(default_factory=dict)
    public: str = "command"
    examples: list[str] = field(default_factory=list)
    """Example commands (the recipes' and steps' own), e.g. as a prompt for whisper."""
    kinds: dict[str, list[str]] = field(default_factory=dict)
    """What each request can be, by the planner's intent kind (a task or a step): kind -> rule names."""
    max_requests: int = 2
    compose_weight: float = 1.0
    solo: list[str] = field(default_factory=list)
    """Rules said only on their own, never inside a composition (the skill names)."""

    def variant(
        self, exclude: Iterable[str] = (), max_requests: int | None = None, solo: bool = True
    ) -> CommandGrammar:
        """The same grammar with the requests of the ``exclude`` kinds left out, or fewer requests.

        The recogniser decodes such variants: with single requests when the full grammar's search
        stopped inside a command, and without the kinds it heard to find the best rival reading.
        ``solo=False`` also leaves out the rules said only alone (the skill names), which name
        the same tasks as the requests.
        """
        if not self.kinds:
            return self
        drop = set(exclude)
        refs = [f"<{r}>" for kind, names in self.kinds.items() if kind not in drop for r in names]
        rules = {k: v for k, v in self.rules.items() if k not in ("request", "command")}
        if not refs:
            rules["request"] = Alt(())
        else:
            rules["request"] = parse(" | ".join(refs))
        n = self.max_requests if max_requests is None else max_requests
        more = ""
        for _ in range(max(0, n - 1)):
            more = f"(/{_weight(self.compose_weight)}/ <join> <request> {more} | /1/ <NULL>)"
        alone_refs = [f"<{r}>" for r in self.solo if r in rules] if solo else []
        alone = f" | {' | '.join(alone_refs)}" if alone_refs else ""
        rules["command"] = parse(f"[<lead>] (<request> {more}{alone}) [please]")
        return CommandGrammar(
            rules=rules,
            public=self.public,
            examples=list(self.examples),
            kinds={k: v for k, v in self.kinds.items() if k not in drop},
            max_requests=n,
            compose_weight=self.compose_weight,
            solo=list(self.solo) if solo else [],
        )

    def words(self) -> set[str]:
        """Every word any rule can produce."""
        return set().union(*(words_of(n) for n in self.rules.values())) if self.rules else set()

    def restricted(self, known: Callable[[str], bool]) -> CommandGrammar:
        """The grammar without every alternative that needs a word ``known`` rejects."""
        memo: dict[str, Node | None] = {}

        def rule(name: str) -> Node | None:
            if name not in memo:
                memo[name] = None  # rules are not recursive; guard anyway
                memo[name] = walk(self.rules[name])
            return memo[name]

        def walk(node: Node) -> Node | None:
            if isinstance(node, Word):
                return node if known(node.text) else None
            if isinstance(node, Ref):
                return node if node.name in self.rules and rule(node.name) is not None else None
            if isinstance(node, Opt):
                inner = walk(node.child)
                return Opt(inner) if inner is not None else Seq(())
            if isinstance(node, Seq):
                items = [walk(n) for n in node.items]
                if any(i is None for i in items):
                    return None
                return Seq(tuple(i for i in items if i is not None))
            kept = [(o, w) for o, w in zip((walk(n) for n in node.options), node.weights or [1.0] * len(node.options))]
            kept = [(o, w) for o, w in kept if o is not None]
            if not kept:
                return None
            if len(kept) == 1:
                return kept[0][0]
            weights = tuple(w for _, w in kept) if node.weights else None
            return Alt(tuple(o for o, _ in kept if o is not None), weights)

        dropped = sorted(w for w in self.words() if not known(w))
        if dropped:
            log.debug("grammar: no pronunciation for %s; phrases using them are left out", ", ".join(dropped))
        out = {name: n for name in self.rules if (n := rule(name)) is not None}
        if self.public not in out:
            raise ValueError("no command of the grammar survives the word filter")
        kinds = {k: [r for r in names if r in out] for k, names in self.kinds.items()}
        return CommandGrammar(
            rules=out,
            public=self.public,
            examples=list(self.examples),
            kinds={k: v for k, v in kinds.items() if v},
            max_requests=self.max_requests,
            compose_weight=self.compose_weight,
            solo=[r for r in self.solo if r in out],
        )

    def accepts(self, sentence: str) -> bool:
        """Whether ``sentence`` (grammar words, space-separated) is a complete command of the grammar.

        A decoder that reaches no final state returns its best partial path ("please" for
        "please clean up the trash"); such a cut-off hypothesis is not a command.
        """
        words = tuple(sentence.split())
        if not words or self.public not in self.rules:
            return False
        return len(words) in self._ends(self.rules[self.public], words, 0, {})

    def longest_command(self, sentence: str) -> int:
        """How many leading words of ``sentence`` form the longest whole command (0: none)."""
        words = tuple(sentence.split())
        if not words or self.public not in self.rules:
            return 0
        ends = self._ends(self.rules[self.public], words, 0, {})
        return max(ends, default=0)

    def _ends(
        self, node: Node, words: tuple[str, ...], i: int, memo: dict[tuple[int, int], frozenset[int]]
    ) -> frozenset[int]:
        """Every position at which ``node`` can finish when it starts at ``words[i]``."""
        key = (id(node), i)
        if key in memo:
            return memo[key]
        out: frozenset[int]
        if isinstance(node, Word):
            out = frozenset({i + 1}) if i < len(words) and words[i] == node.text else frozenset()
        elif isinstance(node, Ref):
            rule = self.rules.get(node.name)
            out = self._ends(rule, words, i, memo) if rule is not None else frozenset()
        elif isinstance(node, Opt):
            out = frozenset({i}) | self._ends(node.child, words, i, memo)
        elif isinstance(node, Seq):
            here = frozenset({i})
            for item in node.items:
                here = frozenset().union(*(self._ends(item, words, j, memo) for j in here)) if here else here
            out = here
        else:
            out = (
                frozenset().union(*(self._ends(o, words, i, memo) for o in node.options))
                if node.options
                else frozenset()
            )
        memo[key] = out
        return out

    def to_jsgf(self) -> str:
        """The grammar as JSGF V1.0 text (pocketsphinx reads it)."""
        lines = ["#JSGF V1.0;", f"grammar {GRAMMAR_NAME};"]
        for name, node in self.rules.items():
            prefix = "public " if name == self.public else ""
            lines.append(f"{prefix}<{name}> = {_render(node, top=True)};")
        return "\n".join(lines) + "\n"

    def sample(self, rng: random.Random, rule: str | None = None) -> str:
        """One random sentence the grammar accepts."""
        out: list[str] = []
        self._expand(self.rules[rule or self.public], rng, out)
        return " ".join(out)

    def _expand(self, node: Node, rng: random.Random, out: list[str]) -> None:
        if isinstance(node, Word):
            out.append(node.text)
        elif isinstance(node, Ref):
            self._expand(self.rules[node.name], rng, out)
        elif isinstance(node, Opt):
            if rng.random() < 0.5:
                self._expand(node.child, rng, out)
        elif isinstance(node, Seq):
            for n in node.items:
                self._expand(n, rng, out)
        elif node.options:
            self._expand(rng.choices(node.options, weights=node.weights)[0], rng, out)


def _render(node: Node, top: bool = False) -> str:
    if isinstance(node, Word):
        return node.text
    if isinstance(node, Ref):
        return f"<{node.name}>"
    if isinstance(node, Opt):
        return f"[{_render(node.child, top=True)}]"
    if isinstance(node, Seq):
        if not node.items:
            return "<NULL>"
        return " ".join(_render(n) for n in node.items)
    if not node.options:
        return "<VOID>"
    weights = node.weights or (None,) * len(node.options)
    body = " | ".join(
        (f"/{_weight(w)}/ " if w is not None else "") + _render(n, top=True) for n, w in zip(node.options, weights)
    )
    return body if top else f"({body})"


# -- building it from the planner's knowledge ---------------------------------------------------


def _phrases(canon: str, synonyms: int | None = None) -> list[str]:
    """A cue word and its first ``synonyms`` synonyms (all with None)."""
    more = SYNONYMS.get(canon, ())
    return [canon, *(more if synonyms is None else more[:synonyms])]


def _recipe_usable(recipe: Recipe, library: SkillLibrary | None) -> bool:
    if library is None:
        return True
    from planners.offline import OfflinePlanner

    return not OfflinePlanner(recipes=(recipe,))._missing(recipe, library)


def _plans(text: str, library: SkillLibrary | None) -> bool:
    """Whether the offline planner maps ``text`` with ``library`` (always assumed without one)."""
    if library is None:
        return True
    from planners.base import PlanError
    from planners.offline import OfflinePlanner

    try:
        OfflinePlanner().plan(text, None, library)
    except PlanError:
        return False
    return True


def _spoken_name(name: str) -> str:
    """A skill name read aloud: ``deliver_tool.return_to_start`` -> "return to start", digits as words."""
    base = name.rsplit(".", 1)[-1]
    words = []
    for part in re.split(r"[_\W]+", base):
        if part.isdigit():
            words.append(" ".join(_SMALL[int(d)] for d in part) if int(part) >= 20 else _SMALL[int(part)])
        elif part:
            words.append(part.lower())
    return " ".join(words)


def _weight(w: float) -> str:
    """A JSGF weight in plain decimals (the parser reads no exponents)."""
    return f"{w:.9f}".rstrip("0").rstrip(".") or "0"


def _plural(phrase: str) -> str:
    words = phrase.split()
    last = words[-1]
    if last.endswith(("s", "x", "ch", "sh")):
        last += "es"
    elif last.endswith("y") and last[-2:-1] not in "aeiou":
        last = last[:-1] + "ies"
    else:
        last += "s"
    return " ".join([*words[:-1], last])


def command_grammar(
    library: SkillLibrary | None = None,
    recipes: tuple[Recipe, ...] = RECIPES,
    steps: StepSkills = STEP_SKILLS,
    max_requests: int = 2,
    synonyms: int | None = None,
    generic_verbs: tuple[str, ...] = GENERIC_VERBS,
    compose_weight: float = 1.0,
    joins: tuple[str, ...] | None = None,
) -> CommandGrammar:
    """The grammar of commands the offline planner maps, limited to what ``library`` can do.

    Per task: ``verb [the] objects [place] [by colour]``, where the verbs are the task's action
    cue words (and their synonyms, the first ``synonyms`` of each; all with None) plus a few
    generic ones, the objects its other cue words (singular or plural, "the X and the Y"), and
    the place a cue word that says where things go, with the prepositions it takes ("in the
    bin", "to the other hand", "with the sponge") or "on the table". A two-word verb may go round
    its object ("hand the cube over"). Up to ``max_requests`` requests joined by an ordering
    word; ``compose_weight`` is the prior weight of one more request against ending.
    """
    rules: dict[str, Node] = {}
    examples: list[str] = []
    rules["colour"] = _one_of(COLOURS)
    rules["colours"] = parse("<colour> [and <colour>]")
    rules["table_pp"] = parse(f"({' | '.join(TABLE_PREPOSITIONS)}) the table")
    kinds: dict[str, list[str]] = {}
    for recipe in recipes:
        if not _recipe_usable(recipe, library):
            continue
        key = recipe.name
        verbs = [p for c in recipe.cues if c in TASK_VERBS for p in _phrases(c, synonyms)]
        objects = [
            p
            for c in recipe.cues
            if c not in TASK_VERBS and c not in PLACE_CUES and c not in _NOT_NOUNS
            for p in _phrases(c, synonyms)
        ]
        objects += [_plural(p) for p in objects]
        places = [
            f"({' | '.join(PLACE_CUES[c])}) the ({' | '.join(_phrases(c, synonyms)[0 if c != 'otherhand' else 1 :])})"
            for c in recipe.cues
            if c in PLACE_CUES
        ]
        example_plans = _plans(recipe.example, library)
        # colour words only where the library sorts by colour (the example names colours and plans)
        named = any(c in recipe.example.split() for c in COLOURS)
        colours = "[<colours>]" if "colour" in recipe.cues and named and example_plans else ""
        rules[f"{key}_obj"] = _one_of(objects)
        rules[f"{key}_np"] = parse(f"[the] {colours} <{key}_obj> [and the {colours} <{key}_obj>]")
        rules[f"{key}_pp"] = parse(" | ".join([*places, "<table_pp>"]))
        tail = f" [<{key}_pp>]"
        if "bycolour" in recipe.cues:
            rules[f"{key}_tail"] = _one_of(_phrases("bycolour", synonyms)[1:])
            tail += f" [<{key}_tail>]"
        all_verbs = list(dict.fromkeys([*verbs, *generic_verbs]))
        forms = [f"({' | '.join(all_verbs)}) <{key}_np>{tail}"]
        if places or key != "":
            forms.append(f"({' | '.join(PLACING_VERBS)}) <{key}_np> <{key}_pp>" + tail.replace(f" [<{key}_pp>]", ""))
        for v in all_verbs:
            head, _, particle = v.partition(" ")
            if particle in SPLIT_PARTICLES:
                forms.append(f"{head} <{key}_np> {particle}{tail}")
        if example_plans:
            examples.append(recipe.example)
            forms.append(_words_only(recipe.example))
        rules[key] = parse(" | ".join(forms))
        kinds[key] = [key]
    for ref in _step_rules(rules, steps, library, examples):
        name = ref.strip("<>")
        kinds.setdefault(name, []).append(name)
    solo: list[str] = []
    if library is not None:
        # a skill's name said alone ("grasp trash") plans its task; never part of a composition,
        # where two short names would be cheap for noise to match
        names = [n for n in sorted({_spoken_name(n) for n in library.names()} - {""}) if _plans(n, library)]
        if names:
            rules["skill_name"] = _one_of(names)
            solo.append("skill_name")
    if not kinds:
        raise ValueError("the library supports none of the planner's tasks or steps; nothing to recognise")
    rules["lead"] = _one_of(LEADS)
    rules["join"] = _one_of(JOINS if joins is None else joins)
    grammar = CommandGrammar(
        rules=rules,
        examples=examples,
        kinds=kinds,
        max_requests=max_requests,
        compose_weight=compose_weight,
        solo=solo,
    )
    return grammar.variant()


def _step_rules(
    rules: dict[str, Node], steps: StepSkills, library: SkillLibrary | None, examples: list[str]
) -> list[str]:
    """The single-step abilities, phrased as the planner's patterns accept them."""
    have = (lambda name: True) if library is None else (lambda name: name in library)
    out: list[str] = []
    for kind, text in steps.summaries.items():
        if have(getattr(steps, kind)):
            examples.append(text.split("e.g. ", 1)[-1].strip("'"))
    if have(steps.home_arms):
        rules["home_arms"] = parse(
            "(home | park | reset | stow) [the | both] arms"
            " | (move | bring | put) [the | both] arms back to the (start | initial | home) (pose | position)"
        )
        out.append("<home_arms>")
    if have(steps.open_gripper):
        rules["open_gripper"] = parse(
            "(open | release) the (left | right) (gripper | hand) | (open | release) both [the] (grippers | hands)"
        )
        out.append("<open_gripper>")
    if have(steps.return_to_start):
        rules["return_to_start"] = parse(
            "(come | go | drive | head | move) back [to the (start | starting point | beginning)]"
            " | return to [the] start | go home"
        )
        out.append("<return_to_start>")
    if have(steps.move_base):
        units = " | ".join(_SMALL[1:10])
        tens = " | ".join(_TENS)
        small = " | ".join(_SMALL)
        rules["int"] = parse(f"{small} | ({tens}) [{units}] | one hundred [and] ({small} | {tens})")
        rules["digit"] = parse(" | ".join(_SMALL[:10]))
        # one decimal: "one point eight five" heard for "one point five" would be a wrong pose
        rules["number"] = parse("[minus] <int> [point <digit>]")
        rules["move_base"] = parse(
            "(drive | move | go | navigate) to x <number> y <number> [(facing | heading) <number> [degrees]]"
        )
        out.append("<move_base>")
    return out


def _words_only(text: str) -> str:
    """A sentence as grammar words (lower case, no punctuation; digits spoken)."""
    words = re.findall(r"[a-z']+|\d+", text.lower())
    return " ".join(_SMALL[int(w)] if w.isdigit() and int(w) < 20 else w for w in words)


def whisper_prompt(grammar: CommandGrammar) -> str:
    """A short initial prompt that biases whisper toward the robot's commands."""
    return "Robot commands: " + "; ".join(grammar.examples[:10]) + "."


# -- spoken numbers to digits -------------------------------------------------------------------

_TOKEN = re.compile(r"[A-Za-z]+(?:'[A-Za-z]+)?|-?\d+(?:\.\d+)?|[^\sA-Za-z\d]")
_NUMBER_CONTEXT = frozenset({"x", "y", "theta", "heading", "yaw", "angle", "facing", "piece", "at", "is", "of", "="})
_UNIT_AFTER = frozenset({"degrees", "degree", "deg", "radians", "radian", "rad"})
_NO_SPACE_BEFORE = frozenset(".,;:!?)")


def _parse_int(low: list[str], k: int) -> tuple[int | None, int]:
    """A spoken whole number below 1000 at ``low[k]``: (value, index after it), or (None, k)."""
    if k >= len(low):
        return None, k
    if low[k] in _TENS:
        value = _TENS[low[k]]
        k += 1
        if k < len(low) and low[k] in _NUMBER_WORDS and 0 < _NUMBER_WORDS[low[k]] < 10:
            value += _NUMBER_WORDS[low[k]]
            k += 1
        return value, k
    if low[k] not in _NUMBER_WORDS:
        return None, k
    value = _NUMBER_WORDS[low[k]]
    k += 1
    if k < len(low) and low[k] == "hundred" and 0 < value < 10:
        value *= 100
        k += 1
        j = k + 1 if k < len(low) and low[k] == "and" else k
        rest, j2 = _parse_int(low, j)
        if rest is not None and rest < 100:
            value += rest
            k = j2
    return value, k


def _parse_number(tokens: list[str], i: int) -> tuple[float | None, int]:
    """A spoken number starting at ``tokens[i]``: (value, index after it), or (None, i)."""
    low = [t.lower() for t in tokens]
    k = i
    sign = 1.0
    if k < len(low) and low[k] in ("minus", "negative"):
        sign, k = -1.0, k + 1
    whole, k = _parse_int(low, k)
    value = float(whole) if whole is not None else None
    if k + 1 < len(low) and low[k] == "point" and low[k + 1] in _NUMBER_WORDS and _NUMBER_WORDS[low[k + 1]] < 10:
        k += 1
        digits = ""
        while k < len(low) and low[k] in _NUMBER_WORDS and _NUMBER_WORDS[low[k]] < 10:
            digits += str(_NUMBER_WORDS[low[k]])
            k += 1
        value = (value or 0.0) + float("0." + digits)
    if value is None:
        return None, i
    return sign * value, k


def _fmt(value: float) -> str:
    return str(int(value)) if value == int(value) else f"{value:g}"


def spoken_to_text(text: str) -> str:
    """A transcript with spoken numbers as digits: "x one point five y minus zero point five" -> "x 1.5 y -0.5".

    A lone "one" or "zero" is converted only beside a number's label ("x one", "piece one",
    "one degrees"), so "pick one up" stays words.
    """
    tokens = _TOKEN.findall(text)
    out: list[str] = []
    i = 0
    while i < len(tokens):
        value, j = _parse_number(tokens, i)
        if value is not None:
            lone = j == i + 1 and tokens[i].lower() in ("one", "zero")
            before = tokens[i - 1].lower() if i > 0 else ""
            after = tokens[j].lower() if j < len(tokens) else ""
            if not lone or before in _NUMBER_CONTEXT or after in _UNIT_AFTER:
                out.append(_fmt(value))
                i = j
                continue
        out.append(tokens[i])
        i += 1
    text_out = ""
    for tok in out:
        if text_out and tok not in _NO_SPACE_BEFORE and not text_out.endswith("("):
            text_out += " "
        text_out += tok
    return text_out
