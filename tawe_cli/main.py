"""The ``tawe`` command (DESIGN.md §9).

Every command that produces results prints one JSON object on stdout (and writes it to
``--json OUT`` when given); progress and messages go to stderr. Exit codes: 0 success,
2 bad input or unavailable command, 3 the simulation failed.

The parser is built here; each verb's work is in its own module (:data:`VERBS`), loaded by name
once the command line is parsed, as pip loads its commands: ``tawe --help`` and ``tawe sim``
never import the service, the benchmarks or the experiments.
"""

from __future__ import annotations

import os

# Limit BLAS/OpenMP threads before numpy loads (DESIGN.md §8): the engine is single-threaded.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import importlib  # noqa: E402
import sys  # noqa: E402
from collections.abc import Sequence  # noqa: E402

from tawe_cli.output import EXIT_INPUT, EXIT_SIM  # noqa: E402
from tawe_engine.errors import ConfigError, SimulationError, TaweError  # noqa: E402

__all__ = ["VERBS", "main"]

VERBS = {verb: f"tawe_cli.{verb}" for verb in ("sim", "experiment", "study", "bench", "serve", "devices", "replay")}


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="tawe", description="TAWE Lab: tremor-suppression experiments on the TAWE wrist exoskeleton")
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("sim", help="headless run of a scenario")
    s.add_argument("scenario", help="scenario TOML file (see docs/scenario.md)")
    s.add_argument("--duration", type=float, default=None, help="override [run].duration_s (s)")
    s.add_argument("--json", metavar="OUT", help="also write the JSON summary to OUT")
    s.add_argument("--samples", metavar="OUT.npz", help="write the per-cycle arrays")
    s.add_argument("--plot", metavar="OUT.png", help="write a figure: wrist angles on/off, torques, spectra")
    s.set_defaults(verb="sim")
    rp = sub.add_parser("replay", help="a stored run's inputs through the pipeline again, into a new run")
    rp.add_argument("run_id", type=int, metavar="RUN_ID")
    rp.add_argument("--db", required=True, metavar="URL", help="the service's database (SQLAlchemy URL)")
    rp.add_argument("--set", type=int, default=None, metavar="ID", help="replay with this parameter set (default: the run's own)")
    rp.add_argument("--json", metavar="OUT", help="also write the JSON summary to OUT")
    rp.set_defaults(verb="replay")
    e = sub.add_parser("experiment", help="a dissertation reproduction")
    e.add_argument("name")
    e.add_argument("--quick", action="store_true", help="reduced version (same JSON keys), well under a minute")
    e.add_argument("--json", metavar="OUT")
    e.add_argument("--out-dir", metavar="DIR", help="where PNGs go (default results/NAME)")
    e.add_argument("--variant", metavar="NAME", help="robustness: the controller under test (shipped, wide_band, shaped, auto)")
    e.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="robustness, tawe-control, vme-synth, wki-full: run the cases on this Dask scheduler",
    )
    e.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="robustness, tawe-control, vme-synth, wki-full: LocalCluster workers",
    )
    e.set_defaults(verb="experiment")
    st = sub.add_parser("study", help="a batch study on Dask: axes over scenario keys (docs/studies.md)")
    st.add_argument("spec", help="study TOML file")
    st.add_argument(
        "--scheduler", metavar="ADDRESS", help="an existing Dask scheduler (tcp://HOST:PORT); default: a LocalCluster"
    )
    st.add_argument("--workers", type=int, default=None, metavar="N", help="LocalCluster workers (default: the usable cores)")
    st.add_argument("--out", metavar="DIR", help="where the study's files go (default results/studies/NAME)")
    st.add_argument("--json", metavar="OUT", help="also write the JSON summary to OUT")
    st.set_defaults(verb="study")
    b = sub.add_parser("bench", help="a benchmark (prints JSON)")
    b.add_argument("name")
    b.add_argument("--quick", action="store_true")
    b.add_argument("--json", metavar="OUT")
    b.add_argument("--seconds", type=float, default=None, metavar="S", help="duration of each wall-clock run (bench rt)")
    b.add_argument("--no-relay", action="store_true", help="bench estop: the service without its E-STOP relay (REST only)")
    b.add_argument(
        "--load", type=int, default=None, metavar="N", help="N CPU-burning processes beside it all (bench rt, bench estop)"
    )
    b.set_defaults(verb="bench")
    v = sub.add_parser("serve", help="the lab service (REST API, live telemetry)")
    mode = v.add_mutually_exclusive_group()
    mode.add_argument("--sim", action="store_true", help="simulated plant (the default)")
    mode.add_argument("--hardware", metavar="SERVO,BOARD", default=None, help="real devices: the U2D2 and the sensor board ports")
    v.add_argument("--host", default="127.0.0.1")
    v.add_argument("--port", type=int, default=8000)
    v.add_argument("--db", default=None, metavar="URL", help="SQLAlchemy URL (default: TAWE_DB_URL or sqlite:///tawe.db)")
    v.add_argument(
        "--no-viewer", dest="viewer", action="store_false", help="no 3D view (default: viser behind the service at /viewer/)"
    )
    v.add_argument(
        "--viewer-port", type=int, default=0, metavar="P", help="the loopback port viser binds privately (default 0: a free one)"
    )
    v.add_argument(
        "--estop-relay",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="the dashboard's E-STOP through a real-time relay process on a free port of --host (default: on)",
    )
    v.add_argument(
        "--session-hours", type=float, default=None, metavar="H", help="how long a sign-in with a password lasts (default 12)"
    )
    v.add_argument(
        "--token-days", type=float, default=None, metavar="D", help="scripts' tokens from POST /tokens: default lifetime (90)"
    )
    v.add_argument(
        "--nice",
        type=int,
        default=-9,
        metavar="N",
        help="run the service at this niceness when permitted (default -9: above a browser on the same machine, "
        "below the engine's -10; 0 to leave it)",
    )
    v.set_defaults(verb="serve")
    d = sub.add_parser("devices", help="servo bus and sensor board: scan, self-test (with --emulate: byte-level emulators)")
    d.add_argument("action", choices=("scan", "selftest"))
    d.add_argument("--port", help="servo bus serial port (U2D2)")
    d.add_argument("--board", help="sensor board serial port (Teensy)")
    d.add_argument("--baud", type=int, default=1_000_000)
    d.add_argument("--emulate", action="store_true", help="run against the emulators on ptys")
    d.add_argument("--quick", action="store_true", help="4 s of bus cycles and 5 s of sensor stream instead of 60 s each")
    d.add_argument("--load", type=int, default=0, metavar="N", help="selftest: N CPU-burning processes beside it")
    d.add_argument("--json", metavar="OUT")
    d.set_defaults(verb="devices")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    verb = importlib.import_module(VERBS[args.verb])
    try:
        return int(verb.run(args))
    except ConfigError as err:
        print(f"tawe {args.command}: {err}", file=sys.stderr)
        return EXIT_INPUT
    except SimulationError as err:
        print(f"tawe {args.command}: simulation failed: {err}", file=sys.stderr)
        return EXIT_SIM
    except TaweError as err:
        print(f"tawe {args.command}: {err}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print("tawe: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
