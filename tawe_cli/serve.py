"""``tawe serve``: the lab service (docs/server.md), on the simulated plant or the devices."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace

import uvicorn

from server.app import Settings, create_app
from server.guard import MAX_BODY_BYTES
from tawe_cli.output import EXIT_INPUT, EXIT_OK
from tawe_engine.runtime.scheduling import raise_priority
from tawe_lab.hardware import hardware_worker_factory

__all__ = ["run"]


def run(args: argparse.Namespace) -> int:
    hardware: tuple[str, str] | None = None
    if args.hardware is not None:
        ports = [p for p in args.hardware.split(",") if p]
        if len(ports) != 2:
            print("tawe serve: --hardware needs SERVO_PORT,BOARD_PORT (e.g. /dev/ttyUSB0,/dev/ttyACM0)", file=sys.stderr)
            return EXIT_INPUT
        hardware = (ports[0], ports[1])

    def show_token(tok: str) -> None:
        # the first start: this code names the first admin (user name and password) in the
        # dashboard, once; until then it is also an admin API token. The link's code sits after
        # '#', which the browser never sends over the network.
        host = f"[{args.host}]" if ":" in args.host else args.host
        print(
            "tawe serve: first start. Set up the first admin (user name and password) at\n"
            f"  http://{host}:{args.port}/ui/#/setup?code={tok}\n"
            "  (the set-up code is shown once; until it is used it is also an admin API token; set TAWE_ADMIN_TOKEN to choose your own)",
            file=sys.stderr,
            flush=True,
        )

    settings = Settings.from_env(
        db_url=args.db,
        on_admin_token=show_token,
        viewer=args.viewer,
        viewer_port=args.viewer_port,
        estop_relay=args.estop_relay,
        host=args.host,
        port=args.port,
        session_hours=args.session_hours,
        token_days=args.token_days,
    )
    if hardware is not None:
        settings = replace(settings, mode="hardware", ports=hardware, worker_factory=hardware_worker_factory(*hardware))
    app = create_app(settings)
    print(
        f"tawe serve: TAWE Lab in {settings.mode} mode on http://{args.host}:{args.port}/ (dashboard: /ui/, API docs: /docs"
        + (", 3D view: /viewer/" if settings.viewer else "")
        + f"), database {settings.db_url}",
        file=sys.stderr,
        flush=True,
    )
    if args.nice:
        # the E-STOP's path and the engine's heartbeat go through this process: a browser on the
        # same machine must not starve it (Chromium raises its own display threads to -8 when
        # permitted; docs/dashboard.md); the engine worker stays above it at -10
        raise_priority(args.nice)
    # every socket of the service takes small messages from browsers: 1 MiB like a request body
    uvicorn.run(app, host=args.host, port=args.port, log_level="warning", ws_max_size=MAX_BODY_BYTES)
    return EXIT_OK
