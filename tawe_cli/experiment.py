"""``tawe experiment NAME``: a reproduction of one of the dissertation's studies (docs/cli.md)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from experiments.registry import EXPERIMENTS, ON_DASK, VARIANTS_OF
from tawe_cli.output import EXIT_INPUT, EXIT_OK, EXIT_SIM, cluster_ok, emit
from tawe_lab.progress import progress_bar

__all__ = ["run"]


def run(args: argparse.Namespace) -> int:
    if args.name not in EXPERIMENTS:
        known = ", ".join(sorted(EXPERIMENTS))
        print(f"tawe experiment: unknown experiment {args.name!r}; available: {known}", file=sys.stderr)
        return EXIT_INPUT
    variant = getattr(args, "variant", None)
    extra: dict[str, Any] = {}
    if variant is not None:
        if args.name not in VARIANTS_OF:
            print(f"tawe experiment: {args.name} has no --variant (only {', '.join(VARIANTS_OF)})", file=sys.stderr)
            return EXIT_INPUT
        if variant not in VARIANTS_OF[args.name]:
            print(
                f"tawe experiment {args.name}: unknown variant {variant!r}; available: {', '.join(VARIANTS_OF[args.name])}",
                file=sys.stderr,
            )
            return EXIT_INPUT
        extra["variant"] = variant
    scheduler, workers = getattr(args, "scheduler", None), getattr(args, "workers", None)
    if scheduler is not None or workers is not None:
        if args.name not in ON_DASK:
            print(
                f"tawe experiment: {args.name} runs in one process (--scheduler/--workers: {', '.join(sorted(ON_DASK))})",
                file=sys.stderr,
            )
            return EXIT_INPUT
        if not cluster_ok("tawe experiment", scheduler, workers):
            return EXIT_INPUT
        extra.update(scheduler=scheduler, workers=workers)
    out_dir = Path(args.out_dir or f"results/{args.name}")
    with progress_bar(f"experiment {args.name}", 1.0) as update:
        doc = EXPERIMENTS[args.name](out_dir, quick=args.quick, progress=update, **extra)
    emit(doc, args.json)
    if doc.get("complete") is False:  # a study that could not finish (a protocol stopped by a trip)
        print(f"tawe experiment {args.name}: did not complete: {doc.get('stopped_by')}", file=sys.stderr)
        return EXIT_SIM
    return EXIT_OK
