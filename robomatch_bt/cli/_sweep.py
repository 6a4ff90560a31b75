"""The flags every seed-sweeping command shares (``--workers``, ``--ray``) and a report file that
is rewritten atomically after every seed, so an interrupted sweep can ``--resume``."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import Any


def add_sweep_arguments(p: argparse.ArgumentParser) -> None:
    from hardware.sim.sweep import default_workers

    p.add_argument(
        "--workers",
        default=None,
        metavar="N",
        help=f"local worker processes, one seed each at a time (default: the number of cores, {default_workers()} "
        "here; 1 runs in this process)",
    )
    p.add_argument(
        "--ray",
        default=None,
        metavar="auto|ADDRESS|local",
        help="run the seeds on a Ray cluster: 'local' starts one for this command, 'auto' or an address joins a "
        "running one (needs pip install 'robomatch-bt[cluster]')",
    )


def workers_from(args: argparse.Namespace) -> int:
    """``--workers``, or the number of cores; ``ValueError`` with the flag's name when bad."""
    from hardware.sim.sweep import default_workers, parse_workers

    return default_workers() if args.workers is None else parse_workers(str(args.workers))


def load_resumable(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """The per-seed outcomes of an earlier (possibly interrupted) sweep's report; [] if none."""
    target = Path(path)
    if not target.exists():
        return []
    try:
        report = json.loads(target.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"--resume: {target} is not a readable report ({exc})") from exc
    outcomes = report.get("outcomes") if isinstance(report, dict) else None
    if not isinstance(outcomes, list):
        raise ValueError(f"--resume: {target} has no per-seed 'outcomes' to resume from")
    return outcomes
