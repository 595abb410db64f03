"""The ``tawe`` command (DESIGN.md §9).

Every command that produces results prints one JSON object on stdout (and writes it to
``--json OUT`` when given); progress and messages go to stderr. Exit codes: 0 success,
2 bad input or unavailable command, 3 the simulation failed.
"""

from __future__ import annotations

import os

# Limit BLAS/OpenMP threads before numpy loads (DESIGN.md §8): the engine is single-threaded.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
from collections.abc import Callable, Sequence  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

__all__ = ["main"]

EXIT_OK, EXIT_INPUT, EXIT_SIM = 0, 2, 3
PLANNED: dict[str, str] = {}


def _experiments() -> dict[str, Callable[..., dict[str, Any]]]:
    from experiments import (
        arm4d,
        crosscheck,
        hardware_passive,
        plant_checks,
        protocol_blocks,
        tawe_control,
        vme_studies,
        wki_studies,
        workspace,
    )

    return {
        "workspace": workspace.run,
        "crosscheck": crosscheck.run,
        "plant-checks": plant_checks.run,
        "wki-classify": wki_studies.run_classify,
        "wki-full": wki_studies.run_full,
        "wki-wkmt": wki_studies.run_wkmt,
        "wki-exo": wki_studies.run_exo,
        "vme-synth": vme_studies.run_synth,
        "vme-horizon": vme_studies.run_horizon,
        "vme-noise": vme_studies.run_noise,
        "vme-transient": vme_studies.run_transient,
        "vme-offband": vme_studies.run_offband,
        "vme-tune": vme_studies.run_tune,
        "arm4d": arm4d.run,
        "tawe-control": tawe_control.run,
        "hardware-passive": hardware_passive.run,
        "protocol-blocks": protocol_blocks.run,
    }


def _clean(obj: Any) -> Any:
    """JSON-safe copy: NaN/inf become null, numpy scalars become floats."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if hasattr(obj, "item") and not isinstance(obj, str):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _emit(doc: dict[str, Any], json_out: str | None) -> None:
    text = json.dumps(_clean(doc), indent=2, sort_keys=False, allow_nan=False)
    if json_out:
        p = Path(json_out)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text + "\n", encoding="utf-8")
    sys.stdout.write(text + "\n")


def _cmd_sim(args: argparse.Namespace) -> int:
    from tawe_lab.progress import progress_bar
    from tawe_lab.scenario import load_scenario
    from tawe_lab.sim import run_simulation

    sc = load_scenario(args.scenario, duration_s=args.duration)
    total = sc.run.duration_s * (1 if sc.controller.kind == "off" else 2)
    with progress_bar(f"sim {Path(args.scenario).name}", total) as update:
        res = run_simulation(sc, progress=update)
    if args.samples:
        res.save_samples(args.samples)
        res.summary["samples_file"] = str(args.samples)
    if args.plot:
        from tawe_lab.sim_plot import plot_simulation

        res.summary["plot_file"] = plot_simulation(res, args.plot, title=Path(args.scenario).name)
    _emit(res.summary, args.json)
    return EXIT_OK


def _cmd_experiment(args: argparse.Namespace) -> int:
    from tawe_lab.progress import progress_bar

    registry = _experiments()
    if args.name not in registry:
        known = ", ".join(sorted(registry))
        print(f"tawe experiment: unknown experiment {args.name!r}; available: {known}", file=sys.stderr)
        return EXIT_INPUT
    out_dir = Path(args.out_dir or f"results/{args.name}")
    with progress_bar(f"experiment {args.name}", 1.0) as update:
        doc = registry[args.name](out_dir, quick=args.quick, progress=update)
    _emit(doc, args.json)
    if doc.get("complete") is False:  # a study that could not finish (a protocol stopped by a trip)
        print(f"tawe experiment {args.name}: did not complete: {doc.get('stopped_by')}", file=sys.stderr)
        return EXIT_SIM
    return EXIT_OK


def _load_ok(command: str, n: int) -> bool:
    """``--load N`` within its bound, else a message on stderr."""
    from tawe_lab.machine import MAX_LOAD_PROCESSES

    if 0 <= n <= MAX_LOAD_PROCESSES:
        return True
    print(f"{command}: --load must be 0..{MAX_LOAD_PROCESSES} processes", file=sys.stderr)
    return False


def _cmd_bench(args: argparse.Namespace) -> int:
    from tawe_lab.bench import BENCHES
    from tawe_lab.progress import progress_bar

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
        if not _load_ok("tawe bench", args.load):
            return EXIT_INPUT
        kw["load"] = args.load
    if args.no_relay:
        if args.name != "estop":
            print("tawe bench: --no-relay applies to `tawe bench estop` only", file=sys.stderr)
            return EXIT_INPUT
        kw["relay"] = False
    with progress_bar(f"bench {args.name}", 1.0) as update:
        doc = BENCHES[args.name](quick=args.quick, progress=update, **kw)
    _emit(doc, args.json)
    return EXIT_OK


def _cmd_serve(args: argparse.Namespace) -> int:
    import uvicorn

    from server.app import Settings, create_app

    hardware: tuple[str, str] | None = None
    if args.hardware is not None:
        ports = [p for p in args.hardware.split(",") if p]
        if len(ports) != 2:
            print("tawe serve: --hardware needs SERVO_PORT,BOARD_PORT (e.g. /dev/ttyUSB0,/dev/ttyACM0)", file=sys.stderr)
            return EXIT_INPUT
        hardware = (ports[0], ports[1])

    def show_token(tok: str) -> None:
        print(
            f"tawe serve: generated the admin API token (shown once; set TAWE_ADMIN_TOKEN to choose your own):\n  {tok}",
            file=sys.stderr,
            flush=True,
        )

    settings = Settings.from_env(
        db_url=args.db,
        on_admin_token=show_token,
        viewer_port=args.viewer_port or None,
        estop_relay=args.estop_relay,
        host=args.host,
        port=args.port,
    )
    if hardware is not None:
        from dataclasses import replace

        from tawe_lab.hardware import hardware_worker_factory

        settings = replace(settings, mode="hardware", ports=hardware, worker_factory=hardware_worker_factory(*hardware))
    app = create_app(settings)
    print(
        f"tawe serve: TAWE Lab in {settings.mode} mode on http://{args.host}:{args.port}/ (dashboard: /ui/, API docs: /docs"
        + (f", 3D view on port {settings.viewer_port}" if settings.viewer_port else "")
        + f"), database {settings.db_url}",
        file=sys.stderr,
        flush=True,
    )
    if args.nice:
        # the E-STOP's path and the engine's heartbeat go through this process: a browser on the
        # same machine must not starve it (Chromium raises its own display threads to -8 when
        # permitted; docs/dashboard.md); the engine worker stays above it at -10
        from tawe_engine.runtime.scheduling import raise_priority

        raise_priority(args.nice)
    uvicorn.run(app, host=args.host, port=args.port, log_level="warning")
    return EXIT_OK


def _cmd_devices(args: argparse.Namespace) -> int:
    from tawe_lab import devices_cli
    from tawe_lab.progress import progress_bar

    if args.action == "scan":
        if not args.port:
            print("tawe devices scan: --port is required (the U2D2, e.g. /dev/ttyUSB0)", file=sys.stderr)
            return EXIT_INPUT
        _emit(devices_cli.scan(args.port, args.baud), args.json)
        return EXIT_OK
    if not _load_ok("tawe devices selftest", args.load):
        return EXIT_INPUT
    with progress_bar("devices selftest", 1.0) as update:
        doc = devices_cli.selftest(
            emulate=args.emulate, port=args.port, board_port=args.board, quick=args.quick, progress=update, load=args.load
        )
    _emit(doc, args.json)
    if not doc["passed"]:
        print("tawe devices selftest: FAILED — " + "; ".join(doc["problems"]), file=sys.stderr)
    return EXIT_OK if doc["passed"] else EXIT_SIM


def _cmd_planned(args: argparse.Namespace) -> int:
    print(f"tawe {args.command}: not available yet — {PLANNED[args.command]} is not built in this version", file=sys.stderr)
    return EXIT_INPUT


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="tawe", description="TAWE Lab: tremor-suppression experiments on the TAWE wrist exoskeleton")
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("sim", help="headless run of a scenario")
    s.add_argument("scenario", help="scenario TOML file (see docs/scenario.md)")
    s.add_argument("--duration", type=float, default=None, help="override [run].duration_s (s)")
    s.add_argument("--json", metavar="OUT", help="also write the JSON summary to OUT")
    s.add_argument("--samples", metavar="OUT.npz", help="write the per-cycle arrays")
    s.add_argument("--plot", metavar="OUT.png", help="write a figure: wrist angles on/off, torques, spectra")
    s.set_defaults(func=_cmd_sim)
    e = sub.add_parser("experiment", help="a dissertation reproduction")
    e.add_argument("name")
    e.add_argument("--quick", action="store_true", help="reduced version (same JSON keys), well under a minute")
    e.add_argument("--json", metavar="OUT")
    e.add_argument("--out-dir", metavar="DIR", help="where PNGs go (default results/NAME)")
    e.set_defaults(func=_cmd_experiment)
    b = sub.add_parser("bench", help="a benchmark (prints JSON)")
    b.add_argument("name")
    b.add_argument("--quick", action="store_true")
    b.add_argument("--json", metavar="OUT")
    b.add_argument("--seconds", type=float, default=None, metavar="S", help="duration of each wall-clock run (bench rt)")
    b.add_argument("--no-relay", action="store_true", help="bench estop: the service without its E-STOP relay (REST only)")
    b.add_argument(
        "--load", type=int, default=None, metavar="N", help="N CPU-burning processes beside it all (bench rt, bench estop)"
    )
    b.set_defaults(func=_cmd_bench)
    v = sub.add_parser("serve", help="the lab service (REST API, live telemetry)")
    mode = v.add_mutually_exclusive_group()
    mode.add_argument("--sim", action="store_true", help="simulated plant (the default)")
    mode.add_argument("--hardware", metavar="SERVO,BOARD", default=None, help="real devices: the U2D2 and the sensor board ports")
    v.add_argument("--host", default="127.0.0.1")
    v.add_argument("--port", type=int, default=8000)
    v.add_argument("--db", default=None, metavar="URL", help="SQLAlchemy URL (default: TAWE_DB_URL or sqlite:///tawe.db)")
    v.add_argument("--viewer-port", type=int, default=8081, metavar="P", help="the viser 3D view's port (0: none)")
    v.add_argument(
        "--estop-relay",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="the dashboard's E-STOP through a real-time relay process on a free port of --host (default: on)",
    )
    v.add_argument(
        "--nice",
        type=int,
        default=-9,
        metavar="N",
        help="run the service at this niceness when permitted (default -9: above a browser on the same machine, "
        "below the engine's -10; 0 to leave it)",
    )
    v.set_defaults(func=_cmd_serve)
    d = sub.add_parser("devices", help="servo bus and sensor board: scan, self-test (with --emulate: byte-level emulators)")
    d.add_argument("action", choices=("scan", "selftest"))
    d.add_argument("--port", help="servo bus serial port (U2D2)")
    d.add_argument("--board", help="sensor board serial port (Teensy)")
    d.add_argument("--baud", type=int, default=1_000_000)
    d.add_argument("--emulate", action="store_true", help="run against the emulators on ptys")
    d.add_argument("--quick", action="store_true", help="4 s of bus cycles and 5 s of sensor stream instead of 60 s each")
    d.add_argument("--load", type=int, default=0, metavar="N", help="selftest: N CPU-burning processes beside it")
    d.add_argument("--json", metavar="OUT")
    d.set_defaults(func=_cmd_devices)
    for name, what in PLANNED.items():
        q = sub.add_parser(name, help=f"{what} — not available yet")
        q.add_argument("rest", nargs=argparse.REMAINDER)
        q.set_defaults(func=_cmd_planned)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    from tawe_engine.errors import ConfigError, SimulationError, TaweError

    try:
        return int(args.func(args))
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
