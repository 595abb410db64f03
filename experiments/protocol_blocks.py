"""An example protocol over the REST API: a block design on one simulated subject — exoskeleton
off, then passive and active suppression alternating — with a summary table. The service runs
it (``POST /protocols``, server.protocols); this script only creates, starts and watches it.

Against a running service::

    python -m experiments.protocol_blocks --url http://127.0.0.1:8000 --token $TOKEN

or self-contained (an in-process service on a free port with a temporary database)::

    tawe experiment protocol-blocks [--quick]

Each block is one run of the same scenario (examples/active_fixed.toml) with the controller of
that block; the first 2 s after start (the ramp-in and transients) are left out of the metrics,
which the service computes (tawe_lab.protocols.block_metrics, the one metric function).

A block that ends aborted (an E-STOP or a safety trip) latches the E-STOP, and the protocol is
aborted there: a script never clears an E-STOP, an operator does. The result then has
``complete`` false and ``stopped_by`` naming the block and its reason, and the command exits 3.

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

from server.client import LabClient
from server.process import service_process
from tawe_lab.protocols import BLOCKS, SHARED_HOST_SAFETY, block_kinds, mean_power, reduction

__all__ = ["BLOCKS", "run", "run_protocol"]


def run_protocol(
    lab: LabClient,
    *,
    block_s: float = 20.0,
    subject_code: str | None = None,
    safety: dict[str, Any] | None = None,
    progress: Any = None,
    blocks: tuple[str, ...] = BLOCKS,
    rest_s: float = 2.0,
) -> dict[str, Any]:
    """The block design on a new subject, run by the service. ``safety`` (a limits document)
    becomes that subject's first safety-limits version and every block runs with it; without it
    the service applies the subject's latest version (none for a new subject: the scenario's)."""
    prog = progress or (lambda d, t: None)
    subj = lab.create_subject(subject_code or f"SIM-{int(time.time())}", notes="simulated subject, block design", kind="bench")
    limits = lab.create_safety_limits(subj["id"], safety) if safety else None
    ses = lab.create_session(subj["id"], notes="passive/active block design")
    plan = [{"condition": k, "duration_s": block_s} for k in blocks]
    proto = lab.create_protocol(ses["id"], plan, rest_s=rest_s, safety_limits_id=limits["id"] if limits else None)
    lab.protocol_command(proto["id"], "start")
    done = lab.wait_protocol_ended(
        proto["id"], timeout_s=len(blocks) * (block_s + rest_s + 120.0), on_poll=lambda p: prog(p["next_block"], len(blocks))
    )
    off = mean_power([{"condition": b["condition"], "metrics": b["metrics"]} for b in done["blocks"]], "off")
    rows_out: list[dict[str, Any]] = []
    for b in done["blocks"]:
        if b["run_id"] is None:
            continue
        run = lab.run(b["run_id"])
        m = b["metrics"] or {}
        power = m.get("tremor_band_power_rad2", [None, None])
        rows_out.append(
            {
                "block": b["index"] + 1,
                "kind": b["condition"],
                "run_id": b["run_id"],
                "state": run["state"],
                "reason": run.get("reason", ""),
                "samples": int(run["sample_count"]),
                "analysed_s": m.get("analysed_s", 0.0),
                "tremor_band_power_rad2": power,
                "reduction_vs_off": reduction(power, off),
                "voluntary_tracking_rms_deg": m.get("voluntary_tracking_rms_deg") or [None, None],
                "max_abs_u_exo_nm": m.get("max_abs_u_nm", 0.0),
            }
        )
    stopped_by = None
    if done["state"] != "complete":
        last = rows_out[-1] if rows_out else None
        stopped_by = {
            "block": last["block"] if last else 0,
            "run_id": last["run_id"] if last else None,
            "state": last["state"] if last else done["state"],
            "reason": last["reason"] if last and last["reason"] else done["reason"],
        }
    prog(len(blocks), len(blocks))
    return {
        "subject_id": subj["id"],
        "session_id": ses["id"],
        "protocol_id": proto["id"],
        "safety_limits": None if limits is None else {k: limits[k] for k in ("id", "version", "limits")},
        "block_s": block_s,
        "complete": stopped_by is None,
        "stopped_by": stopped_by,
        "blocks": rows_out,
        "reduction_by_condition": (done.get("summary") or {}).get("reduction_by_condition", {}),
        "table": _table(rows_out, stopped_by),
    }


def _table(rows: list[dict[str, Any]], stopped_by: dict[str, Any] | None = None) -> str:
    def pct(v: float | None) -> str:
        return "—" if v is None else f"{100 * v:.1f} %"

    def deg(v: float | None) -> str:
        return "—" if v is None else f"{v:.2f}°"

    lines = [
        "| block | kind | state | reduction vs off (wfe / rud) | tracking RMS (wfe / rud) | max abs u_exo |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        red = r["reduction_vs_off"]
        tr = r["voluntary_tracking_rms_deg"]
        state = r["state"] if r["state"] in ("completed", "stopped") else f"{r['state']} ({r['reason']})"
        lines.append(
            f"| {r['block']} | {r['kind']} | {state} | {pct(red[0])} / {pct(red[1])} | {deg(tr[0])} / {deg(tr[1])} | {r['max_abs_u_exo_nm']:.2f} N·m |"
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
        # --quick: one block of each kind, 5 s each, no rest (a smoke run of the whole path)
        doc = run_protocol(
            lab,
            block_s=5.0 if quick else 20.0,
            safety=safety,
            progress=progress,
            blocks=block_kinds(1 if quick else 2),
            rest_s=0.0 if quick else 2.0,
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
