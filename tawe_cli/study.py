"""``tawe study SPEC.toml``: a batch study on Dask (docs/studies.md, docs/cli.md)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from tawe_cli.output import EXIT_INPUT, EXIT_OK, EXIT_SIM, clean, cluster_ok, emit
from tawe_lab.progress import progress_bar
from tawe_lab.study import StudyStore, run_study
from tawe_lab.study_spec import expand, load_spec

__all__ = ["run"]


def run(args: argparse.Namespace) -> int:
    if not cluster_ok("tawe study", args.scheduler, args.workers):
        return EXIT_INPUT
    spec, base = load_spec(args.spec)
    cases = expand(spec, base)  # every case validated before a worker starts
    out = Path(args.out or f"results/studies/{spec.study.name}")

    def dashboard(link: str) -> None:
        print(f"tawe study {spec.study.name}: {len(cases)} cases; Dask dashboard: {link}", file=sys.stderr)

    with progress_bar(f"study {spec.study.name}", float(len(cases)), count=True) as update:
        res = run_study(
            spec, cases, out, spec_file=str(args.spec), scheduler=args.scheduler, workers=args.workers, progress=update,
            on_dashboard=dashboard,
        )  # fmt: skip
    from experiments.study_plot import plot_study  # matplotlib only once the cases are done

    store = StudyStore(out, spec.study.name)
    res.summary["plot"] = plot_study(res.rows, list(spec.axes), store.plot, title=spec.study.name)
    store.summary.write_text(_dumps(res.summary), encoding="utf-8")
    emit(res.summary, args.json)
    if res.summary["n_failed"]:
        print(f"tawe study {spec.study.name}: {res.summary['n_failed']} case(s) failed (recorded)", file=sys.stderr)
        return EXIT_SIM
    return EXIT_OK


def _dumps(doc: dict[str, object]) -> str:
    return json.dumps(clean(doc), indent=2, allow_nan=False) + "\n"
