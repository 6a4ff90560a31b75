"""The ``robomatch`` command line. One module per subcommand in this package.

Each subcommand module defines ``register(subparsers)``, which adds its parser and sets
``func`` (taking the parsed namespace, returning an exit code). Modules are found by name,
so adding a subcommand is adding one file.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import pkgutil
import sys
from collections.abc import Sequence

from robomatch_bt._version import __version__


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="robomatch",
        description="RoboMatch-BT: long-horizon robot tasks from one sentence, as behaviour trees of learned skills.",
    )
    parser.add_argument("--version", action="version", version=f"robomatch-bt {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{__name__}.{info.name}")
        register = getattr(module, "register", None)
        if register is not None:
            register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    # no progress bar: a training logs a line per checkpoint instead (skills.train_progress)
    from skills.train_progress import LOGGER as PROGRESS_LOGGER

    no_bar = getattr(args, "no_progress", False)
    logging.getLogger(PROGRESS_LOGGER).setLevel(min(level, logging.INFO) if no_bar else logging.NOTSET)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 2
    from robomatch_bt.cli._signals import exit_code, interrupt_on_sigterm, signal_name

    try:
        with interrupt_on_sigterm():  # SIGTERM unwinds like Ctrl-C: robots stopped, logs closed
            code: int = func(args)
    except KeyboardInterrupt as exc:
        print(f"interrupted by {signal_name(exc)}", file=sys.stderr)
        return exit_code(exc)
    return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
