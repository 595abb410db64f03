"""What every verb shares: exit codes, the one JSON document on stdout, argument bounds."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from tawe_lab.jsonable import clean
from tawe_lab.machine import MAX_LOAD_PROCESSES

__all__ = ["EXIT_INPUT", "EXIT_OK", "EXIT_SIM", "clean", "cluster_ok", "emit", "load_ok"]

EXIT_OK, EXIT_INPUT, EXIT_SIM = 0, 2, 3


def emit(doc: dict[str, Any], json_out: str | None) -> None:
    """Print ``doc`` as JSON on stdout (and write it to ``json_out`` when given)."""
    text = json.dumps(clean(doc), indent=2, sort_keys=False, allow_nan=False)
    if json_out:
        p = Path(json_out)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text + "\n", encoding="utf-8")
    sys.stdout.write(text + "\n")


def load_ok(command: str, n: int) -> bool:
    """``--load N`` within its bound, else a message on stderr."""
    if 0 <= n <= MAX_LOAD_PROCESSES:
        return True
    print(f"{command}: --load must be 0..{MAX_LOAD_PROCESSES} processes", file=sys.stderr)
    return False


MAX_WORKERS = 256


def cluster_ok(command: str, scheduler: str | None, workers: int | None) -> bool:
    """``--scheduler`` / ``--workers`` (Dask) consistent and in bounds, else a message on stderr."""
    if scheduler is not None and workers is not None:
        print(f"{command}: --workers sizes the LocalCluster; an existing scheduler has its own workers", file=sys.stderr)
        return False
    if workers is not None and not 1 <= workers <= MAX_WORKERS:
        print(f"{command}: --workers must be 1..{MAX_WORKERS}, not {workers}", file=sys.stderr)
        return False
    return True
