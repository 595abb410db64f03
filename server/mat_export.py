"""MATLAB exports (issue #22): a run, or a protocol's runs, as a MAT-file (level 5, through
``scipy.io.savemat``) that ``load('run-7.mat')`` opens directly.

One variable per telemetry channel, named as in docs/engine.md (``t_s``, ``rho_rad`` (n × 2),
``u_out_nm`` ...; a name MATLAB would not take is made a valid identifier), plus ``units`` (a
struct: channel → unit) and ``run`` (a struct: id, state, reason, mode, created_at,
sample_count, the scenario as JSON text, the parameters as JSON text). A protocol's file has one
struct per block (``block_1`` ...: ``condition``, ``run_id``, ``state``, ``metrics`` as JSON,
and that run's channels) and ``protocol`` (id, state, seed, blind, order, summary as JSON).

Memory: the rows arrive chunk by chunk; each channel's columns are spilled to a temporary file
of its own as they come, then each channel is read back and written as one variable — so memory
holds one channel at a time (a 2-channel float64 of a 2 h run is 29 MB), never the whole run. A
protocol's block is one struct, so it holds one block's run (minutes) at a time.
"""

from __future__ import annotations

import json
import re
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import IO, Any

import numpy as np
import scipy.io

from tawe_engine.telemetry import TELEMETRY

__all__ = ["mat_name", "write_protocol_mat", "write_run_mat"]


def mat_name(name: str) -> str:
    """A valid MATLAB identifier (letters, digits, '_'; a letter first; at most 63 characters)."""
    s = re.sub(r"\W", "_", name)
    if not s or not s[0].isalpha():
        s = "x" + s
    return s[:63]


def _channels(chunks: Iterable[np.ndarray], tmp: Path) -> tuple[dict[str, np.ndarray], int]:
    """Spill every channel's columns to ``tmp/<channel>.f64`` (row-major float64); then memory-map
    them back: {channel: (n, width) array}, n."""
    files = {c.name: open(tmp / f"{c.name}.f64", "wb") for c in TELEMETRY.channels}
    n = 0
    try:
        for rows in chunks:
            for c in TELEMETRY.channels:
                np.ascontiguousarray(rows[:, TELEMETRY.slices[c.name]], dtype=np.float64).tofile(files[c.name])
            n += rows.shape[0]
    finally:
        for f in files.values():
            f.close()
    out = {}
    for c in TELEMETRY.channels:
        path = tmp / f"{c.name}.f64"
        out[c.name] = np.memmap(path, dtype=np.float64, mode="r", shape=(n, c.width)) if n else np.zeros((0, c.width))
    return out, n


def _run_vars(chunks: Iterable[np.ndarray], run: dict[str, Any], tmp: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    chans, n = _channels(chunks, tmp)
    meta = {
        "id": run["id"],
        "state": str(run["state"]),
        "reason": run.get("reason", ""),
        "mode": run.get("mode", ""),
        "created_at": str(run.get("created_at", "")),
        "sample_count": n,
        "scenario_json": json.dumps(run.get("scenario", {})),
        "parameters_json": json.dumps((run.get("snapshot") or {}).get("parameters", {})),
    }
    return chans, meta


def _put(f: IO[bytes], name: str, value: Any) -> None:
    scipy.io.savemat(f, {name: value}, do_compression=True, oned_as="column", long_field_names=True)


def write_run_mat(f: IO[bytes], run: dict[str, Any], chunks: Iterable[np.ndarray]) -> None:
    """The run ``run`` (its row as a dict) with its rows from ``chunks`` into the open file ``f``."""
    with tempfile.TemporaryDirectory() as d:
        chans, meta = _run_vars(chunks, run, Path(d))
        for c in TELEMETRY.channels:
            _put(f, mat_name(c.name), np.asarray(chans[c.name]))  # one channel in memory at a time
            del chans[c.name]
        _put(f, "units", {mat_name(c.name): c.unit for c in TELEMETRY.channels})
        _put(f, "run", meta)


def write_protocol_mat(
    f: IO[bytes], protocol: dict[str, Any], blocks: list[tuple[dict[str, Any], dict[str, Any] | None, Iterable[np.ndarray]]]
) -> None:
    """The protocol (its public dict) and, per block, (block, run dict or None, its chunks)."""
    for b, run, chunks in blocks:
        with tempfile.TemporaryDirectory() as d:
            entry: dict[str, Any] = {
                "condition": str(b["condition"]),
                "run_id": -1 if b.get("run_id") is None else int(b["run_id"]),
                "state": str(b["state"]),
                "metrics_json": json.dumps(b.get("metrics")),
            }
            if run is not None:
                chans, meta = _run_vars(chunks, run, Path(d))
                entry["run"] = meta
                entry.update({mat_name(c.name): np.asarray(chans[c.name]) for c in TELEMETRY.channels})
            _put(f, f"block_{int(b['index']) + 1}", entry)
    _put(f, "units", {mat_name(c.name): c.unit for c in TELEMETRY.channels})
    _put(
        f,
        "protocol",
        {
            "id": protocol["id"],
            "state": str(protocol["state"]),
            "seed": -1 if protocol.get("seed") is None else int(protocol["seed"]),
            "blind": bool(protocol.get("blind")),
            "order": np.array([str(b["condition"]) for b in protocol["blocks"]], dtype=object),
            "summary_json": json.dumps(protocol.get("summary")),
        },
    )
