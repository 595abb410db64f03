"""``tawe sim SCENARIO``: a headless run with its exo-off baseline (docs/cli.md)."""

from __future__ import annotations

import argparse
from pathlib import Path

from tawe_cli.output import EXIT_OK, emit
from tawe_lab.progress import progress_bar
from tawe_lab.scenario import load_scenario
from tawe_lab.sim import run_simulation

__all__ = ["run"]


def run(args: argparse.Namespace) -> int:
    sc = load_scenario(args.scenario, duration_s=args.duration)
    total = sc.run.duration_s * (1 if sc.controller.kind == "off" else 2)
    with progress_bar(f"sim {Path(args.scenario).name}", total) as update:
        res = run_simulation(sc, progress=update)
    if args.samples:
        res.save_samples(args.samples)
        res.summary["samples_file"] = str(args.samples)
    if args.plot:
        from experiments.sim_plot import plot_simulation  # matplotlib: only when a plot is asked for

        res.summary["plot_file"] = plot_simulation(res, args.plot, title=Path(args.scenario).name)
    emit(res.summary, args.json)
    return EXIT_OK
