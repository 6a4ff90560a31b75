"""``robomatch bench [NAME ...]``: list or run the benchmark scripts in ``benchmarks/``.

Each benchmark runs its own baseline in the same process and prints a ratio against it, because
absolute times drift between runs on shared machines.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path
from typing import Any


def benchmarks_dir() -> Path:
    """The repository's ``benchmarks/`` folder (benchmarks ship with a checkout, not a wheel)."""
    import robomatch_bt

    return Path(robomatch_bt.__file__).resolve().parents[1] / "benchmarks"


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("bench", help="list or run the benchmarks", description=__doc__)
    p.add_argument("names", nargs="*", help="benchmarks to run (default: list them); 'all' runs every one")
    p.set_defaults(func=_bench)


def _summary(path: Path) -> str:
    text = path.read_text()
    if text.startswith('"""'):
        return text[3:].split("\n", 1)[0].strip().rstrip('"')
    return ""


def _bench(args: argparse.Namespace) -> int:
    root = benchmarks_dir()
    scripts = {p.stem: p for p in sorted(root.glob("*.py")) if not p.name.startswith("_")} if root.is_dir() else {}
    if not scripts:
        print(f"error: no benchmarks found in {root} (they ship with a source checkout)", file=sys.stderr)
        return 2
    if not args.names:
        for name, path in scripts.items():
            print(f"{name:<22} {_summary(path)}")
        return 0
    names = list(scripts) if args.names == ["all"] else args.names
    unknown = [n for n in names if n not in scripts]
    if unknown:
        print(f"error: unknown benchmark(s) {unknown}; valid: {', '.join(scripts)}", file=sys.stderr)
        return 2
    code = 0
    for name in names:
        print(f"== {name}", flush=True)
        code = subprocess.call([sys.executable, str(scripts[name])]) or code
    return code
