"""An example scripted protocol over the REST API: a block design on one simulated subject —
exoskeleton off, then passive and active suppression alternating — with a summary table.

Against a running service::

    python -m experiments.protocol_blocks --url http://127.0.0.1:8000 --token $TOKEN

or self-contained (an in-process service on a free port with a temporary database)::

    tawe experiment protocol-blocks [--quick]

Each block is one run of the same scenario (examples/active_fixed.toml) with the controller of
that block; the first 2 s after start (the ramp-in and transients) are left out of the metrics.

A block that ends aborted (an E-STOP or a safety trip) latches the E-STOP, and the protocol stops
there: a script never clears an E-STOP, an operator does. The result then has ``complete`` false
and ``stopped_by`` naming the block and its reason, and the command exits 3.

The self-contained command runs on whatever host it is given, often a shared or virtual one, so
it records ``tawe_lab.protocols.SHARED_HOST_SAFETY`` as the new subject's safety-limits version
(reported under ``safety`` and ``safety_limits``) and runs every block with it; against a lab
service the subject's own latest limits apply (DESIGN.md §6: limits belong to a subject).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from server.client import LabClient
from server.process import service_process
from tawe_engine.signals import band_power
from tawe_lab.protocols import BLOCKS, SETTLE_S, SHARED_HOST_SAFETY, block_kinds, block_scenario

__all__ = ["BLOCKS", "run", "run_protocol"]


def run_protocol(
    lab: LabClient,
    *,
    block_s: float = 20.0,
    subject_code: str | None = None,
    safety: dict[str, Any] | None = None,
    progress: Any = None,
    blocks: tuple[str, ...] = BLOCKS,
) -> dict[str, Any]:
    """The block design on a new subject. ``safety`` (a limits document) becomes that subject's
    first safety-limits version and every block runs with it; without it the service applies the
    subject's latest version (none for a new subject: the scenario's [safety])."""
    prog = progress or (lambda d, t: None)
    subj = lab.create_subject(subject_code or f"SIM-{int(time.time())}", notes="simulated subject, block design")
    limits = lab.create_safety_limits(subj["id"], safety) if safety else None
    ses = lab.create_session(subj["id"], notes="passive/active block design")
    rows_out: list[dict[str, Any]] = []
    stopped_by: dict[str, Any] | None = None
    for i, kind in enumerate(blocks):
        run = lab.create_run(ses["id"], block_scenario(kind, block_s), safety_limits_id=limits["id"] if limits else None)
        rid = run["id"]
        lab.marker(rid, f"block {i + 1}: {kind}")
        if kind == "off":
            time.sleep(block_s)
            final = lab.stop(rid)
        else:
            lab.arm(rid)
            lab.start(rid)
            final = lab.wait_until_final(rid, timeout_s=block_s + 60)
        data = lab.samples(rid)
        cols = data["columns"]
        a = np.array([[np.nan if v is None else v for v in r] for r in data["rows"]], dtype=float)
        ci = {c: k for k, c in enumerate(cols)}
        t = a[:, ci["t_s"]]
        started = a[:, ci["engine_state"]] == 2.0
        t0 = (t[started][0] if started.any() else t[0]) + SETTLE_S
        seg = t >= t0
        rho = a[seg][:, [ci["sim_rho_true_rad[0]"], ci["sim_rho_true_rad[1]"]]]
        intended = a[seg][:, [ci["sim_rho_intended_rad[0]"], ci["sim_rho_intended_rad[1]"]]]
        u = a[:, [ci["u_out_nm[0]"], ci["u_out_nm[1]"]]]
        rows_out.append(
            {
                "block": i + 1,
                "kind": kind,
                "run_id": rid,
                "state": final["state"],
                "reason": final.get("reason", ""),
                "samples": int(final["sample_count"]),
                "analysed_s": float(seg.sum() / 250.0),
                "tremor_band_power_rad2": [band_power(rho[:, j], 250.0) for j in range(2)] if seg.sum() > 64 else [None, None],
                "voluntary_tracking_rms_deg": [
                    float(np.degrees(np.sqrt(np.mean((rho[:, j] - intended[:, j]) ** 2)))) for j in range(2)
                ],
                "max_abs_u_exo_nm": float(np.nanmax(np.abs(u))) if u.size else 0.0,
            }
        )
        prog(i + 1, len(blocks))
        if final["state"] in ("aborted", "failed"):
            stopped_by = {"block": i + 1, "run_id": rid, "state": final["state"], "reason": final.get("reason", "")}
            break
    off = rows_out[0]["tremor_band_power_rad2"]
    for r in rows_out:
        p = r["tremor_band_power_rad2"]
        r["reduction_vs_off"] = [None if (p[j] is None or not off[j]) else 1.0 - p[j] / off[j] for j in range(2)]
    return {
        "subject_id": subj["id"],
        "session_id": ses["id"],
        "safety_limits": None if limits is None else {k: limits[k] for k in ("id", "version", "limits")},
        "block_s": block_s,
        "complete": stopped_by is None,
        "stopped_by": stopped_by,
        "blocks": rows_out,
        "table": _table(rows_out, stopped_by),
    }


def _table(rows: list[dict[str, Any]], stopped_by: dict[str, Any] | None = None) -> str:
    def pct(v: float | None) -> str:
        return "—" if v is None else f"{100 * v:.1f} %"

    lines = [
        "| block | kind | state | reduction vs off (wfe / rud) | tracking RMS (wfe / rud) | max abs u_exo |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        red = r["reduction_vs_off"]
        tr = r["voluntary_tracking_rms_deg"]
        state = r["state"] if r["state"] in ("completed", "stopped") else f"{r['state']} ({r['reason']})"
        lines.append(
            f"| {r['block']} | {r['kind']} | {state} | {pct(red[0])} / {pct(red[1])} | {tr[0]:.2f}° / {tr[1]:.2f}° | {r['max_abs_u_exo_nm']:.2f} N·m |"
        )
    if stopped_by is not None:
        lines.append("")
        lines.append(
            f"Protocol stopped after block {stopped_by['block']} (run {stopped_by['run_id']} {stopped_by['state']}: "
            f"{stopped_by['reason']}); the E-STOP is latched until an operator clears it."
        )
    return "\n".join(lines)


def run(out_dir: Path, *, quick: bool = False, progress: Any = None) -> dict[str, Any]:
    """`tawe experiment protocol-blocks`: the protocol against a `tawe serve --sim` started for it
    (its own process, a temporary database), as a lab script would talk to the service."""

    safety = dict(SHARED_HOST_SAFETY)
    with service_process("protocol-blocks-admin") as url, LabClient(url, "protocol-blocks-admin") as lab:
        # --quick: one block of each kind, 6 s each (a smoke run of the whole path)
        doc = run_protocol(
            lab, block_s=6.0 if quick else 20.0, safety=safety, progress=progress, blocks=block_kinds(1 if quick else 2)
        )
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "summary.md").write_text(doc["table"] + "\n", encoding="utf-8")
    return {
        "experiment": "protocol-blocks",
        "quick": quick,
        "safety": safety,
        **doc,
        "summary_file": str(out_dir / "summary.md"),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    ap.add_argument("--url", required=True)
    ap.add_argument("--token", required=True)
    ap.add_argument("--block-s", type=float, default=20.0)
    args = ap.parse_args(argv)
    with LabClient(args.url, args.token) as lab:
        doc = run_protocol(lab, block_s=args.block_s)
    sys.stderr.write(doc["table"] + "\n")
    sys.stdout.write(json.dumps(doc, indent=2) + "\n")
    return 0 if doc["complete"] else 3


if __name__ == "__main__":
    raise SystemExit(main())
