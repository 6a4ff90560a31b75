"""``robomatch hardware scan --port P [--baud B]``: list the servos on a Dynamixel chain.

One broadcast ping (about a second) finds every servo that answers at that baud rate and prints
its ID, model number, model name and firmware version. Use it to check a chain's wiring and IDs
before a config names them: the Interbotix arms RoboMatch uses answer with IDs 1-9.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "hardware", help="check the real robot's devices (scan a Dynamixel chain)", description=__doc__
    )
    sub = p.add_subparsers(dest="hardware_command", metavar="ACTION")
    scan = sub.add_parser(
        "scan",
        help="list the servo IDs and model numbers on a Dynamixel chain",
        description="Broadcast-ping a Dynamixel Protocol 2.0 chain and list every servo that answers.",
    )
    scan.add_argument("--port", required=True, help="the U2D2's serial device (e.g. /dev/ttyDXL_puppet_left)")
    scan.add_argument("--baud", type=int, default=1_000_000, help="baud rate (default 1000000; factory 57600)")
    scan.add_argument("--latency-ms", type=float, default=16.0, help="the adapter's USB latency timer (default 16 ms)")
    scan.add_argument("--json", action="store_true", help="print one JSON list instead of a table")
    scan.set_defaults(func=_scan)

    def _help(args: argparse.Namespace) -> int:
        p.print_help()
        return 2

    p.set_defaults(func=_help)


def _scan(args: argparse.Namespace) -> int:
    from hardware.real.dynamixel import MODEL_NAMES, DynamixelBus, DynamixelError

    bus = DynamixelBus(args.port, args.baud, latency_ms=args.latency_ms)
    try:
        bus.open()
        found = bus.scan()
    except DynamixelError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    finally:
        bus.close()
    rows = [
        {"id": i, "model": model, "name": MODEL_NAMES.get(model, "unknown"), "firmware": fw}
        for i, (model, fw) in found.items()
    ]
    if args.json:
        print(json.dumps(rows))
    elif rows:
        print(f"{'ID':>3}  {'model':>5}  {'name':<12} firmware")
        for r in rows:
            print(f"{r['id']:>3}  {r['model']:>5}  {r['name']:<12} {r['firmware']}")
    if not rows:
        print(
            f"no servo answered on {args.port} at {args.baud} baud: check the servos' power supply and cable, "
            "and try the other baud rate (RoboMatch uses 1000000, new servos 57600)",
            file=sys.stderr,
        )
        return 1
    return 0
