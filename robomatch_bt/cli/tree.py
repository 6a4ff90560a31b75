"""``robomatch tree``: look at tree files. ``show FILE.json [--dot]``, ``validate FILE.json [--task T]``,
``schema``, ``types``. Every node type's fields, text and drawing come from ``planners.spec``."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from robomatch_bt.cli._skill_flags import add_plugin_argument, library_from_args


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser("tree", help="show, validate or describe behaviour-tree files")
    actions = parser.add_subparsers(dest="tree_action", metavar="ACTION")
    show = actions.add_parser("show", help="print a tree file as an outline (or Graphviz DOT)")
    show.add_argument("file", help="a tree JSON file")
    show.add_argument("--dot", action="store_true", help="print Graphviz DOT instead of an outline")
    show.set_defaults(func=_show)
    val = actions.add_parser(
        "validate", help="check a tree file against the skill library run-tree would have (default: sim experts)"
    )
    val.add_argument("file", help="a tree JSON file")
    val.add_argument("--task", default=None, help="only this task's skills (default: every task)")
    val.add_argument(
        "--skills", default="sim-experts", help="'sim-experts' or a directory of trained skills (default sim-experts)"
    )
    add_plugin_argument(val)
    val.set_defaults(func=_validate)
    schema = actions.add_parser("schema", help="print the JSON Schema of tree files")
    schema.set_defaults(func=_schema)
    types = actions.add_parser("types", help="list the node types a tree may use (as planners are told them)")
    types.set_defaults(func=_types)
    parser.set_defaults(func=lambda args: _usage(parser))


def _usage(parser: argparse.ArgumentParser) -> int:
    parser.print_help()
    return 2


def _load(path: str) -> Any:
    from robomatch_bt.compose import load_tree

    return load_tree(path)


def outline(tree: Any) -> str:
    """A tree as an indented outline, one node per line with its path."""
    from planners.spec import iter_nodes

    lines = []
    for path, node, depth in iter_nodes(tree):
        indent = "  " * (depth - 1)
        label = f' "{node.label}"' if node.label else ""
        lines.append(f"{indent}{node.summary()}{label}  [{path}]")
    return "\n".join(lines)


def dot(tree: Any) -> str:
    """A tree as Graphviz DOT (``robomatch tree show FILE --dot | dot -Tpng > tree.png``)."""
    from planners.spec import iter_nodes

    out = ["digraph tree {", '  node [fontname="Helvetica"];']
    ids: dict[str, str] = {}
    for i, (path, node, _) in enumerate(iter_nodes(tree)):
        ids[path] = f"n{i}"
        out.append(f"  n{i} [label={json.dumps(node.dot_text())}, shape={node.dot_shape}];")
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

    try:
        tree = _load(args.file)
        library = library_from_args(args, args.task)
    except (TreeSpecError, KeyError, ImportError, ValueError, FileNotFoundError) as exc:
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


def _types(args: argparse.Namespace) -> int:
    from planners.spec import node_guide

    print(node_guide())
    return 0
