"""``robomatch tree``: look at tree files. ``show FILE.json [--dot]``, ``validate FILE.json [--task T]``,
``schema``."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser("tree", help="show, validate or describe behaviour-tree files")
    actions = parser.add_subparsers(dest="tree_action", metavar="ACTION")
    show = actions.add_parser("show", help="print a tree file as an outline (or Graphviz DOT)")
    show.add_argument("file", help="a tree JSON file")
    show.add_argument("--dot", action="store_true", help="print Graphviz DOT instead of an outline")
    show.set_defaults(func=_show)
    val = actions.add_parser("validate", help="check a tree file against the simulated-expert skill library")
    val.add_argument("file", help="a tree JSON file")
    val.add_argument("--task", default=None, help="only this task's skills (default: every task)")
    val.set_defaults(func=_validate)
    schema = actions.add_parser("schema", help="print the JSON Schema of tree files")
    schema.set_defaults(func=_schema)
    parser.set_defaults(func=lambda args: _usage(parser))


def _usage(parser: argparse.ArgumentParser) -> int:
    parser.print_help()
    return 2


def _load(path: str) -> Any:
    from robomatch_bt.compose import load_tree

    return load_tree(path)


def outline(tree: Any) -> str:
    """A tree as an indented outline, one node per line with its path."""
    from planners.spec import ConditionSpec, ParallelSpec, RetrySpec, SkillNodeSpec, iter_nodes

    lines = []
    for path, node, depth in iter_nodes(tree):
        indent = "  " * (depth - 1)
        label = f' "{node.label}"' if node.label else ""
        if isinstance(node, SkillNodeSpec):
            args = f" {json.dumps(node.args)}" if node.args else ""
            timeout = f" timeout={node.timeout_s:g}s" if node.timeout_s is not None else ""
            text = f"skill {node.name}{args}{timeout}"
        elif isinstance(node, ConditionSpec):
            args = f" {json.dumps(node.args)}" if node.args else ""
            text = f"condition {node.checker}?{args}"
        elif isinstance(node, ParallelSpec):
            text = f"parallel (succeed on {node.policy})"
        elif isinstance(node, RetrySpec):
            text = f"retry (up to {node.attempts} attempts)"
        else:
            text = node.type
        lines.append(f"{indent}{text}{label}  [{path}]")
    return "\n".join(lines)


def dot(tree: Any) -> str:
    """A tree as Graphviz DOT (``robomatch tree show FILE --dot | dot -Tpng > tree.png``)."""
    from planners.spec import ConditionSpec, FallbackSpec, ParallelSpec, RetrySpec, SequenceSpec, SkillNodeSpec
    from planners.spec import iter_nodes as walk

    shapes = {SequenceSpec: ("box", "->"), FallbackSpec: ("box", "?"), ParallelSpec: ("box", "=>")}
    out = ["digraph tree {", '  node [fontname="Helvetica"];']
    ids: dict[str, str] = {}
    for i, (path, node, _) in enumerate(walk(tree)):
        ids[path] = f"n{i}"
        if isinstance(node, SkillNodeSpec):
            text, shape = node.label or node.name, "ellipse"
        elif isinstance(node, ConditionSpec):
            text, shape = f"{node.label or node.checker}?", "diamond"
        elif isinstance(node, RetrySpec):
            text, shape = f"retry x{node.attempts}", "hexagon"
        else:
            shape, sym = shapes[type(node)]
            text = f"{sym} {node.label or node.type}"
        out.append(f"  n{i} [label={json.dumps(text)}, shape={shape}];")
        parent = path.rsplit("/", 1)[0] if "/" in path else None
        if parent is not None:
            out.append(f"  {ids[parent]} -> n{i};")
    out.append("}")
    return "\n".join(out)


def _show(args: argparse.Namespace) -> int:
    from planners.spec import TreeSpecError

    try:
        tree = _load(args.file)
    except TreeSpecError as exc:
        print(f"{args.file}: {exc}", file=sys.stderr)
        return 1
    print(dot(tree) if args.dot else outline(tree))
    return 0


def _validate(args: argparse.Namespace) -> int:
    from planners.spec import TreeSpecError, problems
    from skills.sim_experts import sim_expert_library

    try:
        tree = _load(args.file)
        library = sim_expert_library([args.task] if args.task else None)
    except (TreeSpecError, KeyError, ImportError) as exc:
        print(f"{args.file}: {exc}", file=sys.stderr)
        return 1
    found = problems(tree, library)
    if found:
        print(f"{args.file}: invalid tree:", file=sys.stderr)
        for p in found:
            print(f"  - {p}", file=sys.stderr)
        return 1
    print(f"{args.file}: valid ({len(library)} skills checked)")
    return 0


def _schema(args: argparse.Namespace) -> int:
    from planners.spec import tree_json_schema

    print(json.dumps(tree_json_schema(), indent=2))
    return 0
