"""``tawe devices scan | selftest``: the servo bus and the sensor board (docs/hardware.md)."""

from __future__ import annotations

import argparse
import sys

from tawe_cli.output import EXIT_INPUT, EXIT_OK, EXIT_SIM, emit, load_ok
from tawe_lab import selftest
from tawe_lab.progress import progress_bar

__all__ = ["run"]


def run(args: argparse.Namespace) -> int:
    if args.action == "scan":
        if not args.port:
            print("tawe devices scan: --port is required (the U2D2, e.g. /dev/ttyUSB0)", file=sys.stderr)
            return EXIT_INPUT
        emit(selftest.scan(args.port, args.baud), args.json)
        return EXIT_OK
    if not load_ok("tawe devices selftest", args.load):
        return EXIT_INPUT
    with progress_bar("devices selftest", 1.0) as update:
        doc = selftest.selftest(
            emulate=args.emulate, port=args.port, board_port=args.board, quick=args.quick, progress=update, load=args.load
        )
    emit(doc, args.json)
    if not doc["passed"]:
        print("tawe devices selftest: FAILED — " + "; ".join(doc["problems"]), file=sys.stderr)
    return EXIT_OK if doc["passed"] else EXIT_SIM
