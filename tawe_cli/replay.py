"""``tawe replay RUN_ID --db URL [--set ID] [--json OUT]``: a stored run's recorded inputs through
the pipeline again, open loop, into a new run linked to it (server.replays, tawe_lab.replay)."""

from __future__ import annotations

import argparse
import sys

from db.engine import init_db, make_engine
from server.replays import REPLAY_TOLERANCE, ReplayError, new_replay_row, replay_into
from server.run_factory import code_version
from tawe_cli.output import EXIT_INPUT, EXIT_OK, EXIT_SIM, emit

__all__ = ["run"]


def run(args: argparse.Namespace) -> int:
    db = make_engine(args.db)
    init_db(db)
    try:
        new_id, params = new_replay_row(db, args.run_id, args.set, by="tawe replay", code_version=code_version())
    except (LookupError, ReplayError) as err:
        print(f"tawe replay: {err}", file=sys.stderr)
        return EXIT_INPUT
    print(f"tawe replay: run {args.run_id} into run {new_id} ...", file=sys.stderr, flush=True)
    try:
        timing = replay_into(db, args.run_id, new_id, params)
    except Exception as err:  # recorded in the new run as failed
        print(f"tawe replay: failed: {err}", file=sys.stderr)
        return EXIT_SIM
    finally:
        db.dispose()
    emit(
        {
            "run_id": new_id,
            "replay_of": args.run_id,
            "parameter_set_id": args.set,
            "parameters": params,
            "tolerance": REPLAY_TOLERANCE,
            **timing,
        },
        args.json,
    )
    return EXIT_OK
