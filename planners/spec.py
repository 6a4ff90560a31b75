"""TreeSpec: a validated, serialisable behaviour tree (a pydantic discriminated union on ``type``).

This is what planners produce and what the executive builds into py_trees behaviours. It is
plain data: JSON in and out, a JSON Schema for constrained decoding, and ``validate(library)``
that names every unknown skill or bad argument with the valid choices.
"""

from __future__ import annotations

import json
from typing import Annotated, Any, ClassVar, Literal, Self, get_args

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from skills.library import SkillLibrary, nearest

MAX_DEPTH = 12
MAX_NODES = 256
TREE_FORMAT_VERSION = 1
CHILD_STEP = "child"
"""The path step of a one-child node's child: ``root/0/child``."""


class TreeSpecError(ValueError):
    """A tree that cannot run: every problem found, one per line, each naming where it is."""

    def __init__(self, problems: list[str]) -> None:
        self.problems = problems
        super().__init__("invalid tree:\n" + "\n".join(f"  - {p}" for p in problems))


class NodeSpec(BaseModel):
    """What every node type declares beside its fields: how a planner prompt explains it
    (``guide``), how many children it has (``arity``: ``leaf``, ``one`` in ``child``, ``many`` in
    ``children``), and how an outline and a DOT drawing show it. Everything that walks, rebuilds,
    explains or draws trees reads these, so a node type is defined here and nowhere else."""

    model_config = ConfigDict(extra="forbid")
    label: str | None = Field(default=None, description="Optional human-readable name of this node.")

    guide: ClassVar[str]
    arity: ClassVar[Literal["leaf", "one", "many"]] = "leaf"
    dot_shape: ClassVar[str] = "box"

    def children_of(self) -> list[tuple[str, AnyNode]]:
        """The children with their path steps: ``("0", c0), ("1", c1), ...`` or ``("child", c)``."""
        if self.arity == "many":
            return [(str(i), c) for i, c in enumerate(getattr(self, "children"))]  # noqa: B009
        if self.arity == "one":
            return [(CHILD_STEP, getattr(self, "child"))]  # noqa: B009
        return []

    def with_children(self, children: list[AnyNode]) -> Self:
        """A copy with ``children`` in place of this node's children (exactly one for ``arity`` one)."""
        if self.arity == "many":
            return self.model_copy(update={"children": list(children)})
        if self.arity == "one":
            if len(children) != 1:
                raise ValueError(f"a {self.type_name()} node has exactly one child, not {len(children)}")
            return self.model_copy(update={"child": children[0]})
        if children:
            raise ValueError(f"a {self.type_name()} node has no children")
        return self

    @classmethod
    def type_name(cls) -> str:
        """The ``type`` tag of this node type (``skill``, ``sequence``, ...)."""
        return str(cls.model_fields["type"].default)

    def summary(self) -> str:
        """The node on one line, as ``robomatch tree show`` prints it (without label and path)."""
        return self.type_name()

    def dot_text(self) -> str:
        """The node's text in a Graphviz drawing."""
        return self.label or self.type_name()


class SkillNodeSpec(NodeSpec):
    """Run one library skill until its checker says done (SUCCESS) or it fails/times out."""

    guide: ClassVar[str] = """\
- "skill": run one library skill: {"type": "skill", "name": <skill name>, "args": {...}}; args must satisfy
  that skill's args_schema (use {} when it has no properties). Optional "timeout_s" (seconds)."""

    type: Literal["skill"] = "skill"
    name: str = Field(description="A skill name from the library.")
    args: dict[str, Any] = Field(default_factory=dict, description="Arguments of the skill.")
    timeout_s: float | None = Field(
        default=None, gt=0, allow_inf_nan=False, description="Overrides the skill's timeout (finite seconds)."
    )

    dot_shape = "ellipse"

    def summary(self) -> str:
        args = f" {json.dumps(self.args)}" if self.args else ""
        timeout = f" timeout={self.timeout_s:g}s" if self.timeout_s is not None else ""
        return f"skill {self.name}{args}{timeout}"

    def dot_text(self) -> str:
        return self.label or self.name


class SequenceSpec(NodeSpec):
    """Run children in order; fails as soon as one fails."""

    guide: ClassVar[str] = """\
- "sequence": {"type": "sequence", "children": [...]}: children in order; fails when one fails."""

    type: Literal["sequence"] = "sequence"
    children: list[TreeSpec] = Field(min_length=1)

    arity = "many"

    def dot_text(self) -> str:
        return f"-> {self.label or self.type}"


class FallbackSpec(NodeSpec):
    """Try children in order until one succeeds."""

    guide: ClassVar[str] = """\
- "fallback": {"type": "fallback", "children": [...]}: tries children in order until one succeeds."""

    type: Literal["fallback"] = "fallback"
    children: list[TreeSpec] = Field(min_length=1)

    arity = "many"

    def dot_text(self) -> str:
        return f"? {self.label or self.type}"


class ParallelSpec(NodeSpec):
    """Tick children together; succeed when all (or one) succeed."""

    guide: ClassVar[str] = """\
- "parallel": {"type": "parallel", "children": [...], "policy": "all" | "one"}: ticks children together."""

    type: Literal["parallel"] = "parallel"
    children: list[TreeSpec] = Field(min_length=1)
    policy: Literal["all", "one"] = "all"

    arity = "many"

    def summary(self) -> str:
        return f"parallel (succeed on {self.policy})"

    def dot_text(self) -> str:
        return f"=> {self.label or self.type}"


class RetrySpec(NodeSpec):
    """Run the child again after a failure, up to ``attempts`` tries in all."""

    guide: ClassVar[str] = """\
- "retry": {"type": "retry", "child": {...}, "attempts": 2}: runs the child again after a failure."""

    type: Literal["retry"] = "retry"
    child: TreeSpec
    attempts: int = Field(default=2, ge=1, le=20)

    arity = "one"
    dot_shape = "hexagon"

    def summary(self) -> str:
        return f"retry (up to {self.attempts} attempts)"

    def dot_text(self) -> str:
        return f"retry x{self.attempts}"


class ConditionSpec(NodeSpec):
    """SUCCESS when the named checker says done, else FAILURE (one tick, no action)."""

    guide: ClassVar[str] = """\
- "condition": {"type": "condition", "checker": <checker or skill name>}: succeeds when that check holds."""

    type: Literal["condition"] = "condition"
    checker: str = Field(description="A named checker or a skill name (its success checker).")
    args: dict[str, Any] = Field(default_factory=dict)

    dot_shape = "diamond"

    def summary(self) -> str:
        args = f" {json.dumps(self.args)}" if self.args else ""
        return f"condition {self.checker}?{args}"

    def dot_text(self) -> str:
        return f"{self.label or self.checker}?"


AnyNode = SkillNodeSpec | SequenceSpec | FallbackSpec | ParallelSpec | RetrySpec | ConditionSpec
"""The node vocabulary, defined once: every node type of a tree. A new type is a ``NodeSpec``
model above and one more member here; the JSON Schema, the parser, the prompts' node guide, the
reply extractor, replanning and ``robomatch tree`` follow from it (the executive's builder for it
goes in ``robomatch_bt.compose``)."""

TreeSpec = Annotated[AnyNode, Field(discriminator="type")]

NODE_SPECS: dict[str, type[NodeSpec]] = {cls.type_name(): cls for cls in get_args(AnyNode)}
"""``type`` -> its model, in the order of ``AnyNode``: what the prompts, the reply extractor, the
error messages, the executive's builders and ``robomatch tree`` read (at call time)."""

for _m in NODE_SPECS.values():
    _m.model_rebuild()

_ADAPTER: TypeAdapter[Any] = TypeAdapter(TreeSpec)


def node_guide() -> str:
    """The node types as a planner prompt explains them (one line or two per type)."""
    lines = ['Node types (field "type"):']
    lines += [cls.guide for cls in NODE_SPECS.values()]
    lines.append('Every node may carry a short "label". No other fields exist.')
    return "\n".join(lines)


def _no_duplicate_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    seen: dict[str, Any] = {}
    for key, value in pairs:
        if key in seen:
            raise TreeSpecError([f"duplicate key {key!r} in one JSON object (which one is meant?)"])
        seen[key] = value
    return seen


def _no_special_numbers(name: str) -> float:
    raise TreeSpecError([f"{name} is not a number JSON allows (use a finite value)"])


def _depth(raw: Any) -> int:
    """Nesting depth of JSON containers, without recursion (a hostile file cannot overflow it)."""
    deepest, stack = 0, [(raw, 1)]
    while stack:
        item, d = stack.pop()
        if isinstance(item, dict):
            deepest = max(deepest, d)
            stack.extend((v, d + 1) for v in item.values())
        elif isinstance(item, list):
            deepest = max(deepest, d)
            stack.extend((v, d + 1) for v in item)
    return deepest


MAX_JSON_DEPTH = 4 * MAX_DEPTH + 8
"""Containers a tree of ``MAX_DEPTH`` levels needs at most (a node, its children list, args)."""


def tree_from_json(text: str | bytes) -> AnyNode:
    """Parse a tree from JSON text; raise ``TreeSpecError`` naming every problem.

    Refused with a one-line reason: bytes that are not UTF-8, invalid JSON, duplicate keys,
    NaN / Infinity, nesting deeper than any valid tree, and an unknown file format version."""
    if isinstance(text, bytes | bytearray):
        try:
            text = bytes(text).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise TreeSpecError([f"not UTF-8 text: byte 0x{exc.object[exc.start]:02x} at offset {exc.start}"]) from None
    try:
        raw = json.loads(text, object_pairs_hook=_no_duplicate_keys, parse_constant=_no_special_numbers)
    except json.JSONDecodeError as exc:
        raise TreeSpecError([f"not valid JSON: {exc}"]) from exc
    except RecursionError:
        raise TreeSpecError([f"nested too deeply (a tree has at most {MAX_DEPTH} levels)"]) from None
    return tree_from_dict(raw)


def tree_from_dict(raw: Any) -> AnyNode:
    depth = _depth(raw)
    if depth > MAX_JSON_DEPTH:
        raise TreeSpecError([f"nested {depth} levels deep; a tree has at most {MAX_DEPTH} levels"])
    if isinstance(raw, dict) and "tree" in raw and "type" not in raw:
        # a tree file: {"version": 1, "tree": {...}}
        extra = sorted(set(raw) - {"version", "tree", "instruction", "reasoning"})
        if extra:
            raise TreeSpecError([f"unknown key(s) {extra} in the tree file (expected version and tree)"])
        version = raw.get("version", TREE_FORMAT_VERSION)
        if version != TREE_FORMAT_VERSION:
            raise TreeSpecError(
                [f"tree file format version {version!r}; this library reads version {TREE_FORMAT_VERSION}"]
            )
        raw = raw["tree"]
    try:
        node: AnyNode = _ADAPTER.validate_python(raw)
    except ValidationError as exc:
        raise TreeSpecError([_format_error(e) for e in exc.errors()]) from exc
    return node


def _format_error(err: Any) -> str:
    loc = "/".join(str(p) for p in err.get("loc", ())) or "(root)"
    msg = err.get("msg", "invalid")
    if err.get("type") == "union_tag_invalid" or err.get("type") == "union_tag_not_found":
        msg += f" (type must be one of: {', '.join(NODE_SPECS)})"
    return f"at {loc}: {msg}"


def tree_to_dict(tree: AnyNode) -> dict[str, Any]:
    return tree.model_dump(mode="json", exclude_none=True)


def tree_to_json(tree: AnyNode, indent: int | None = 2) -> str:
    return json.dumps(tree_to_dict(tree), indent=indent)


def tree_json_schema() -> dict[str, Any]:
    """The JSON Schema of a tree (for constrained decoding and documentation)."""
    schema: dict[str, Any] = _ADAPTER.json_schema()
    schema.setdefault("title", "TreeSpec")
    # ``type`` has a default in the models but is the discriminator, so parsing needs it: say so.
    for definition in schema.get("$defs", {}).values():
        if "type" in definition.get("properties", {}):
            required = definition.setdefault("required", [])
            if "type" not in required:
                required.insert(0, "type")
    return schema


def iter_nodes(tree: AnyNode, path: str = "") -> list[tuple[str, AnyNode, int]]:
    """Every node with its path (``root/0/1``) and depth (root = 1), depth-first."""
    here = path or "root"
    out: list[tuple[str, AnyNode, int]] = []

    def walk(node: AnyNode, p: str, depth: int) -> None:
        out.append((p, node, depth))
        for step, c in node.children_of():
            walk(c, f"{p}/{step}", depth + 1)

    walk(tree, here, 1)
    return out


def skill_names(tree: AnyNode) -> list[str]:
    """The skills a tree runs, in depth-first order."""
    return [n.name for _, n, _ in iter_nodes(tree) if isinstance(n, SkillNodeSpec)]


def problems(tree: AnyNode, library: SkillLibrary) -> list[str]:
    """Every reason ``tree`` cannot run against ``library`` (empty when it can)."""
    found: list[str] = []
    nodes = iter_nodes(tree)
    if len(nodes) > MAX_NODES:
        found.append(f"the tree has {len(nodes)} nodes; at most {MAX_NODES} are allowed")
    depth = max(d for _, _, d in nodes)
    if depth > MAX_DEPTH:
        found.append(f"the tree is {depth} levels deep; at most {MAX_DEPTH} are allowed")
    names = library.names()
    for path, node, _ in nodes:
        if isinstance(node, SkillNodeSpec):
            if node.name not in library:
                close = nearest(node.name, names)
                hint = f" (did you mean {', '.join(close)}?)" if close else ""
                found.append(f"at {path}: unknown skill {node.name!r}{hint}; valid skills: {', '.join(sorted(names))}")
                continue
            model = library.get(node.name).spec.args
            try:
                model.model_validate(node.args)
            except ValidationError as exc:
                for e in exc.errors():
                    field = ".".join(str(p) for p in e.get("loc", ())) or "(args)"
                    allowed = ", ".join(model.model_fields) or "none"
                    found.append(
                        f"at {path}: skill {node.name!r} argument {field}: {e.get('msg')} (its arguments: {allowed})"
                    )
        elif isinstance(node, ConditionSpec) and node.checker not in library.checker_names():
            valid = library.checker_names()
            close = nearest(node.checker, valid)
            hint = f" (did you mean {', '.join(close)}?)" if close else ""
            found.append(
                f"at {path}: unknown checker {node.checker!r}{hint}; valid checkers: {', '.join(sorted(valid))}"
            )
    return found


def validate(tree: AnyNode, library: SkillLibrary) -> AnyNode:
    """Return ``tree`` if it can run against ``library``; else raise ``TreeSpecError`` with all problems."""
    found = problems(tree, library)
    if found:
        raise TreeSpecError(found)
    return tree
