"""``tawe bench NAME``: a benchmark, printed as JSON (docs/cli.md, docs/benchmarks.md)."""

from __future__ import annotations

import argparse
import sys

from benchmarks import BENCHES, bench_function
from tawe_cli.output import EXIT_INPUT, EXIT_OK, emit, load_ok
from tawe_lab.progress import progress_bar

__all__ = ["run"]


def run(args: argparse.Namespace) -> int:
    if args.name not in BENCHES:
        print(f"tawe bench: unknown benchmark {args.name!r}; available: {', '.join(sorted(BENCHES))}", file=sys.stderr)
        return EXIT_INPUT
    kw: dict[str, float] = {}
    if args.seconds is not None:
        if args.name != "rt":
            print("tawe bench: --seconds applies to `tawe bench rt` only", file=sys.stderr)
            return EXIT_INPUT
        if not args.seconds > 0:
            print("tawe bench: --seconds must be positive", file=sys.stderr)
            return EXIT_INPUT
        kw["seconds"] = args.seconds
    if args.load is not None:
        if args.name not in ("rt", "estop"):
            print("tawe bench: --load applies to `tawe bench rt` and `tawe bench estop` only", file=sys.stderr)
            return EXIT_INPUT
        if not load_ok("tawe bench", args.load):
            return EXIT_INPUT
        kw["load"] = args.load
    if args.no_relay:
        if args.name != "estop":
            print("tawe bench: --no-relay applies to `tawe bench estop` only", file=sys.stderr)
            return EXIT_INPUT
        kw["relay"] = False
    with progress_bar(f"bench {args.name}", 1.0) as update:
        doc = bench_function(args.name)(quick=args.quick, progress=update, **kw)
    emit(doc, args.json)
    return EXIT_OK
