"""``robomatch skills``: the skill catalogue (``list [--json] [--task T]``) and policy cost
(``cost --config NAME``)."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from robomatch_bt.cli._skill_flags import add_plugin_argument, library_from_args


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser("skills", help="list the available skills, or show policy compute cost")
    actions = parser.add_subparsers(dest="skills_action", metavar="ACTION")
    lst = actions.add_parser("list", help="list the skills a command would have (experts, classical, trained, plugins)")
    lst.add_argument("--json", action="store_true", help="print the planner catalogue as JSON")
    lst.add_argument("--task", default=None, help="only this simulated task's skills (plus the classical ones)")
    lst.add_argument(
        "--skills", default="sim-experts", help="'sim-experts' or a directory of trained skills (default sim-experts)"
    )
    add_plugin_argument(lst)
    lst.set_defaults(func=_list)
    cost = actions.add_parser("cost", help="parameters and GFLOPs of the PVE-DP variants of a config preset")
    cost.add_argument("--config", required=True, help="a PVE-DP config preset name")
    cost.set_defaults(func=_cost)
    parser.set_defaults(func=lambda args: _usage(parser))


def _usage(parser: argparse.ArgumentParser) -> int:
    parser.print_help()
    return 2


def _list(args: argparse.Namespace) -> int:
    try:
        library = library_from_args(args, args.task)
    except (KeyError, ImportError, ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    catalogue = library.describe()
    if args.json:
        print(json.dumps(catalogue, indent=2))
        return 0
    rows = [
        (e["name"], e.get("arms", "-"), e.get("task") or "-", f"{e['timeout_s']:g}s" if "timeout_s" in e else "-")
        for e in catalogue
    ]
    widths = [max(len(str(r[i])) for r in [*rows, ("name", "arms", "task", "timeout")]) for i in range(4)]
    header = ("name", "arms", "task", "timeout")
    print("  ".join(h.ljust(w) for h, w in zip(header, widths)) + "  description")
    for entry, row in zip(catalogue, rows):
        kind = " (checker)" if entry.get("kind") == "checker" else ""
        print("  ".join(str(c).ljust(w) for c, w in zip(row, widths)) + f"  {entry['description']}{kind}")
    return 0


def _cost(args: argparse.Namespace) -> int:
    try:
        from skills.pvedp.cost import cost_table
    except ImportError as exc:
        print(f"error: the PVE-DP cost table is not available ({exc})", file=sys.stderr)
        return 1
    try:
        rows: list[dict[str, Any]] = cost_table(args.config)
    except (KeyError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(f"{'variant':<28} {'params':>14} {'GFLOPs':>10}")
    for r in rows:
        params = int(r.get("params", 0))
        print(f"{r.get('variant', '?')!s:<28} {params:>14,} {float(r.get('gflops', 0.0)):>10.3f}")
    return 0
