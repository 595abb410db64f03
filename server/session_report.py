"""The session report (issue #24): ``GET /sessions/{id}/report?format=html|pdf|json``.

What a clinician files after a visit, one section to a page: the subject (code and profile, no
name) and the consent on file; the pre-session checklist with the self-tests and any override;
the actuator checks; the safety limits in force (each version the session's runs used, with its values and hash); the
protocols and their blocks, and every run; the tremor metrics table (the numbers of ``GET
/runs/{id}/metrics``: one computation, server.run_metrics); the spectra and the time series of
the runs; the clinical scales before and after; every trip, E-STOP and override; the software
version and each run's parameter hash.

Blinding is respected as everywhere else: a block of a blinded protocol that is hidden from the
reader (server.routers.protocols.blinded_for) shows "blinded" for its condition and controller,
and neither metrics nor figures (they would tell its condition). The report is built for the
reader who asks for it.

:func:`report_data` gathers everything (JSON-able; ``format=json`` returns it);
:func:`render_html` writes one self-contained page (inline CSS and SVG figures, nothing fetched);
:func:`html_to_pdf` prints it with Chromium headless (``--print-to-pdf``), a real renderer: CSS
page breaks, A4, text that stays text (pdftotext reads the tables).
"""

from __future__ import annotations

import hashlib
import html
import io
import json
import os
import shutil
import subprocess
import tempfile
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy.engine import Engine
from sqlmodel import Session, col, select

from db.models import (
    ActuatorCheck,
    ChecklistEntry,
    Consent,
    Event,
    Protocol,
    Run,
    SafetyLimitsSet,
    SelfTest,
    Subject,
    utcnow,
)
from db.models import Session as LabSession
from server.auth import Principal
from server.checklist import checklist
from server.routers.protocols import blinded_for, protocol_public
from server.run_metrics import RunSeries, controller_kind, run_metrics_against_off, run_series, run_spectrum
from server.scales import SCALES, session_scales
from tawe_lab.machine import software_version

__all__ = ["PDF_TIMEOUT_S", "ReportError", "html_to_pdf", "render_html", "report_data"]

PDF_TIMEOUT_S = 60.0
DOFS = ("WFE", "RUD")
_EVENT_KINDS_SHOWN = ("trip", "fault", "latch", "marker")  # and the commands below
_COMMANDS_SHOWN = ("estop", "clear_estop", "abort")


class ReportError(Exception):
    """The report cannot be made (no Chromium for the PDF, Chromium failed): a 503 saying why."""


def _hash(doc: Any) -> str:
    """The first 16 hex digits of the SHA-256 of ``doc`` as canonical JSON."""
    return hashlib.sha256(json.dumps(doc, sort_keys=True, separators=(",", ":"), default=str).encode()).hexdigest()[:16]


def _iso(t: datetime | None) -> str:
    return "" if t is None else t.isoformat(timespec="seconds").replace("+00:00", "Z")


def report_data(engine: Engine, s: Session, session_id: int, who: Principal) -> dict[str, Any]:
    """Everything the report shows, for ``who`` (LookupError: no such session)."""
    ses = s.get(LabSession, session_id)
    if ses is None:
        raise LookupError(f"no session {session_id}")
    subj = s.get(Subject, ses.subject_id)
    assert subj is not None
    consents = list(s.exec(select(Consent).where(Consent.subject_id == subj.id).order_by(col(Consent.id))).all())
    tests = list(s.exec(select(SelfTest).where(SelfTest.session_id == session_id).order_by(col(SelfTest.id))).all())
    checks = list(
        s.exec(select(ActuatorCheck).where(ActuatorCheck.session_id == session_id).order_by(col(ActuatorCheck.id))).all()
    )
    overrides = list(
        s.exec(
            select(ChecklistEntry)
            .where(ChecklistEntry.session_id == session_id, ChecklistEntry.item == "override")
            .order_by(col(ChecklistEntry.id))
        ).all()
    )
    protocols = list(s.exec(select(Protocol).where(Protocol.session_id == session_id).order_by(col(Protocol.id))).all())
    hidden = {p.id for p in protocols if blinded_for(p, who)}
    conditions = {(p.id, int(b["index"])): str(b["condition"]) for p in protocols for b in p.blocks}
    runs_rows = list(s.exec(select(Run).where(Run.session_id == session_id).order_by(col(Run.id))).all())
    runs: list[dict[str, Any]] = []
    limits: dict[str, dict[str, Any]] = {}
    for r in runs_rows:
        assert r.id is not None
        blind = r.protocol_id in hidden
        used = dict(r.snapshot.get("safety_limits") or {})
        safety = dict(r.scenario.get("safety") or {})
        label = f"subject's v{used.get('version')}" if used.get("source") == "subject" else "the scenario's [safety]"
        key = f"{label} {_hash(safety)}"
        limits.setdefault(key, {"label": label, "id": used.get("id"), "sha256": _hash(safety), "limits": safety, "runs": []})
        limits[key]["runs"].append(r.id)
        entry: dict[str, Any] = {
            "id": r.id,
            "state": r.state.value if hasattr(r.state, "value") else str(r.state),
            "mode": r.mode,
            "controller": "blinded" if blind else controller_kind(r),
            "protocol_id": r.protocol_id,
            "block": r.protocol_block,
            "condition": "blinded"
            if blind
            else conditions.get((r.protocol_id, r.protocol_block or 0), "")
            if r.protocol_id is not None
            else "",
            "replay_of": r.replay_of,
            "reason": r.reason,
            "samples": r.sample_count,
            "started_at": _iso(r.started_at),
            "ended_at": _iso(r.ended_at),
            "code_version": r.code_version,
            # a blinded block's hash would group the blocks by condition: hidden with it
            "parameters_sha256": "blinded"
            if blind
            else _hash({"scenario": r.scenario, "parameters": r.snapshot.get("parameters", {})}),
            "safety_limits": label,
            "blinded": blind,
            "metrics": None,
            "off_run_id": None,
            "reduction_vs_off": None,
        }
        if not blind and r.sample_count > 0:
            got = run_metrics_against_off(engine, s, r)
            entry |= {k: got[k] for k in ("metrics", "off_run_id", "reduction_vs_off")}
        runs.append(entry)
    run_ids = [r.id for r in runs_rows if r.id is not None]
    events = []
    if run_ids:
        for e in s.exec(select(Event).where(col(Event.run_id).in_(run_ids)).order_by(col(Event.run_id), col(Event.id))):
            if e.kind in _EVENT_KINDS_SHOWN or (e.kind == "command" and e.cause in _COMMANDS_SHOWN):
                events.append({"run_id": e.run_id, "t_s": e.t_s, "kind": e.kind, "cause": e.cause, "values": e.values})
    scales = session_scales(s, session_id)
    if not limits:  # no run yet: what a run would be given
        newest = s.exec(
            select(SafetyLimitsSet).where(SafetyLimitsSet.subject_id == subj.id).order_by(col(SafetyLimitsSet.version).desc())
        ).first()
        if newest is not None:
            limits["newest"] = {
                "label": f"subject's v{newest.version} (no run yet)",
                "id": newest.id,
                "sha256": _hash(newest.limits),
                "limits": newest.limits,
                "runs": [],
            }
    return {
        "generated_at": _iso(utcnow()),
        "generated_by": who.name,
        "software_version": software_version(),
        "subject": {
            "code": subj.code,
            "kind": subj.kind,
            "year_of_birth": subj.year_of_birth,
            "sex": subj.sex,
            "handedness": subj.handedness,
            "diagnosis": subj.diagnosis,
            "affected_side": subj.affected_side,
        },
        "session": {
            "id": session_id,
            "created_at": _iso(ses.created_at),
            "medication_state": ses.medication_state,
            "notes": ses.notes,
        },
        "consents": [
            {
                "form_version": c.form_version,
                "consented_on": c.consented_on.isoformat(),
                "recorded_by": c.recorded_by,
                "recorded_at": _iso(c.recorded_at),
            }
            for c in consents
        ],
        "checklist": checklist(s, session_id).model_dump(mode="json"),
        "selftests": [
            {
                "id": t.id,
                "state": t.state,
                "emulated": t.emulated,
                "started_by": t.started_by,
                "started_at": _iso(t.started_at),
                "problems": t.problems,
                "error": t.error,
            }
            for t in tests
        ],
        "overrides": [{"done": o.done, "by": o.by, "at": _iso(o.at), "reason": o.note} for o in overrides],
        "actuator_checks": [
            {
                "id": a.id,
                "run_id": a.run_id,
                "off_run_id": a.off_run_id,
                "ratio": a.ratio,
                "max_ratio": a.max_ratio,
                "passed": a.passed,
                "message": a.message,
                "by": a.by,
                "at": _iso(a.at),
            }
            for a in checks
        ],
        "limits": list(limits.values()),
        "protocols": [protocol_public(p, who).model_dump(mode="json") for p in protocols],
        "runs": runs,
        "scales": scales.model_dump(mode="json", exclude={"session_id"}),
        "events": events,
    }


# ----------------------------------------------------------------------------- figures


def _svg(fig: Any) -> str:
    buf = io.StringIO()
    fig.savefig(buf, format="svg", bbox_inches="tight")
    text = buf.getvalue()
    return text[text.index("<svg") :]  # no XML prolog inside the HTML


def _figures(series: dict[int, RunSeries], labels: dict[int, str]) -> tuple[str, str]:
    """(spectra, time series) as inline SVG: per DOF the Welch PSD (4 s segments) of each run's
    analysed rows, log scale, the 3-12 Hz band shaded; each run's wrist angles in degrees."""
    from matplotlib.figure import Figure  # only when a report is drawn (matplotlib costs ~0.4 s to import)

    if not series:
        return "", ""
    spec = Figure(figsize=(7.2, 6.0), layout="constrained")
    axes = spec.subplots(2, 1, sharex=True)
    spectra_of = {rid: run_spectrum(r) for rid, r in series.items()}
    for j, ax in enumerate(axes):
        for rid, sp in spectra_of.items():
            if sp is None:
                continue
            f, p = sp
            keep = f > 0
            ax.semilogy(f[keep], p[j, keep], lw=1.1, label=labels[rid])
        ax.axvspan(3.0, 12.0, color="0.9", zorder=0)
        ax.set_ylabel(f"{DOFS[j]} PSD (deg²/Hz)")
        ax.grid(True, which="both", lw=0.3)
    axes[0].legend(fontsize=7, ncol=2)
    axes[-1].set_xlabel("frequency (Hz); 3-12 Hz shaded")
    spectra = _svg(spec)
    n = len(series)
    ts = Figure(figsize=(7.2, 1.9 * n + 0.4), layout="constrained")
    tax = ts.subplots(n, 1, squeeze=False)[:, 0]
    for ax, (rid, r) in zip(tax, series.items(), strict=True):
        step = max(1, r.t_s.size // 2500)
        for j in range(2):
            ax.plot(r.t_s[::step], np.degrees(r.angle[::step, j]), lw=0.7, label=DOFS[j])
        ax.set_title(labels[rid], fontsize=8, loc="left")
        ax.set_ylabel("deg")
        ax.grid(True, lw=0.3)
    tax[0].legend(fontsize=7, loc="upper right")
    tax[-1].set_xlabel("engine time (s)")
    return spectra, _svg(ts)


# ----------------------------------------------------------------------------- HTML

_CSS = """
@page { size: A4; margin: 14mm 12mm; }
body { font: 10pt/1.35 "DejaVu Sans", Arial, sans-serif; color: #111; margin: 0; }
section { break-before: page; }
section:first-of-type { break-before: auto; }
h1 { font-size: 16pt; margin: 0 0 4mm; } h2 { font-size: 13pt; border-bottom: 1px solid #999; margin: 0 0 3mm; }
h3 { font-size: 11pt; margin: 4mm 0 2mm; }
table { border-collapse: collapse; width: 100%; margin: 2mm 0 4mm; font-size: 8.5pt; }
th, td { border: 1px solid #bbb; padding: 1mm 1.5mm; text-align: left; vertical-align: top; }
th { background: #eef0f3; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
.bad { color: #b00; font-weight: bold; } .ok { color: #176f2c; font-weight: bold; } .muted { color: #555; }
.kv td:first-child { width: 38%; font-weight: bold; background: #f7f8fa; }
.metrics td { white-space: nowrap; }
svg { max-width: 100%; height: auto; }
footer { font-size: 8pt; color: #555; margin-top: 6mm; }
"""


def _e(v: Any) -> str:
    return html.escape("" if v is None else str(v))


def _table(head: list[str], rows: list[list[Any]], num: set[int] | None = None, cls: str = "") -> str:
    num = num or set()
    h = "".join(f"<th>{_e(x)}</th>" for x in head)
    body = "".join(
        "<tr>" + "".join(f'<td class="num">{_e(c)}</td>' if i in num else f"<td>{_e(c)}</td>" for i, c in enumerate(r)) + "</tr>"
        for r in rows
    )
    attr = f' class="{cls}"' if cls else ""
    return f"<table{attr}><thead><tr>{h}</tr></thead><tbody>{body}</tbody></table>"


def _kv(pairs: list[tuple[str, Any]]) -> str:
    return (
        '<table class="kv"><tbody>' + "".join(f"<tr><td>{_e(k)}</td><td>{_e(v)}</td></tr>" for k, v in pairs) + "</tbody></table>"
    )


def fmt(v: float | None, spec: str) -> str:
    """A number as the report prints it ("—" for none)."""
    return "—" if v is None else format(v, spec)


def metrics_rows(runs: list[dict[str, Any]]) -> list[list[str]]:
    """The metrics table's rows: run, condition or controller, then per DOF peak (Hz), RMS (deg),
    band power (rad²), reduction against the off recording (%), and the largest |u| (N·m)."""
    rows = []
    for r in runs:
        what = r["condition"] or r["controller"]
        m = r["metrics"]
        if m is None:
            rows.append([f"run {r['id']}", what, "blinded" if r["blinded"] else "no samples", *["—"] * 8])
            continue
        red = r["reduction_vs_off"] or {}
        rows.append(
            [
                f"run {r['id']}",
                what,
                *(fmt(m["peak_hz"][j], ".2f") for j in range(2)),
                *(fmt(m["tremor_rms_deg"][j], ".3f") for j in range(2)),
                *(fmt(m["tremor_band_power_rad2"][j], ".3e") for j in range(2)),
                *(fmt(None if k not in red else 100.0 * red[k], ".1f") for k in ("wfe", "rud")),
                fmt(m["max_abs_u_nm"], ".3f"),
            ]
        )
    return rows


METRICS_HEAD = [
    "run",
    "block",
    "WFE peak Hz",
    "RUD peak Hz",
    "WFE RMS deg",
    "RUD RMS deg",
    "WFE power rad²",
    "RUD power rad²",
    "WFE red. %",
    "RUD red. %",
    "max |u| N·m",
]


def render_html(data: dict[str, Any], engine: Engine) -> str:
    """The report as one self-contained HTML page (``data`` from :func:`report_data`; the
    figures read the runs' samples from ``engine``)."""
    subj, ses = data["subject"], data["session"]
    out: list[str] = []
    # 1. subject and consent
    consent = data["consents"][-1] if data["consents"] else None
    out.append(
        "<section><h1>Session report</h1>"
        + _kv(
            [
                ("subject", subj["code"] + (" (bench subject, not a person)" if subj["kind"] == "bench" else "")),
                ("year of birth", subj["year_of_birth"] or "not recorded"),
                ("sex, handedness", f"{subj['sex']}, {subj['handedness']}"),
                ("diagnosis, affected side", f"{subj['diagnosis'].replace('_', ' ')}, {subj['affected_side']}"),
                ("session", f"{ses['id']}, {ses['created_at']}"),
                ("medication at the session", ses["medication_state"]),
                ("notes", ses["notes"] or "—"),
                (
                    "consent on file",
                    "none"
                    if consent is None
                    else f"{consent['form_version']}, signed {consent['consented_on']},"
                    f" recorded by {consent['recorded_by']} {consent['recorded_at']}",
                ),
                ("report generated", f"{data['generated_at']} for {data['generated_by']}"),
                ("software", data["software_version"]),
            ]
        )
        + (
            "<h3>Every consent on file</h3>"
            + _table(
                ["form version", "signed", "recorded by", "recorded at"],
                [[c["form_version"], c["consented_on"], c["recorded_by"], c["recorded_at"]] for c in data["consents"]],
            )
            if len(data["consents"]) > 1
            else ""
        )
        + "</section>"
    )
    # 2. checklist
    cl = data["checklist"]
    verdict = (
        "not required (a bench subject)"
        if not cl["required"]
        else "complete"
        if cl["complete"]
        else "incomplete, overridden by an admin"
        if cl["override"]
        else "incomplete: " + ", ".join(cl["missing"])
    )
    out.append(
        "<section><h2>Pre-session checklist</h2>"
        + f'<p>Verdict: <span class="{"ok" if cl["complete"] or not cl["required"] else "bad"}">{_e(verdict)}</span></p>'
        + _table(
            ["item", "done", "by", "at", "note"],
            [[i["label"], "yes" if i["done"] else "NO", i["by"], (i["at"] or "")[:19], i["note"]] for i in cl["items"]],
        )
        + "<h3>Device self-tests</h3>"
        + (
            _table(
                ["self-test", "state", "devices", "by", "started", "problems"],
                [
                    [
                        t["id"],
                        t["state"],
                        "emulated" if t["emulated"] else "the device",
                        t["started_by"],
                        t["started_at"],
                        "; ".join(t["problems"]) or t["error"] or "none",
                    ]
                    for t in data["selftests"]
                ],
            )
            if data["selftests"]
            else '<p class="muted">None run.</p>'
        )
        + "<h3>Actuator checks (at rest, exoskeleton on against off)</h3>"
        + (
            _table(
                ["check", "run", "off run", "WFE ratio", "RUD ratio", "at most", "verdict", "by", "at"],
                [
                    [
                        a["id"],
                        a["run_id"],
                        a["off_run_id"],
                        f"{a['ratio'][0]:.2f}",
                        f"{a['ratio'][1]:.2f}",
                        f"{a['max_ratio']:g}",
                        "passed" if a["passed"] else "FAILED",
                        a["by"],
                        a["at"],
                    ]
                    for a in data["actuator_checks"]
                ],
                {3, 4, 5},
            )
            if data["actuator_checks"]
            else '<p class="muted">None made (runs with the active term are not armed without one that passed).</p>'
        )
        + "</section>"
    )
    # 3. safety limits
    parts = ["<section><h2>Safety limits in force</h2>"]
    for lim in data["limits"]:
        runs = ", ".join(str(x) for x in lim["runs"]) or "none"
        parts.append(f"<h3>{_e(lim['label'])} — hash {_e(lim['sha256'])} — runs {_e(runs)}</h3>")
        parts.append(_table(["limit", "value"], [[k, json.dumps(v)] for k, v in sorted(lim["limits"].items())]))
    if not data["limits"]:
        parts.append('<p class="muted">No run, and no safety limits recorded for the subject.</p>')
    out.append("".join(parts) + "</section>")
    # 4. protocols and runs
    parts = ["<section><h2>Protocol and runs</h2>"]
    for p in data["protocols"]:
        parts.append(
            f"<h3>Protocol {p['id']}: {_e(p['state'])}"
            + (", blinded" if p["blind"] else "")
            + (" (conditions hidden from this reader)" if p["blinded"] else "")
            + (f", unblinded by {_e(p['unblinded_by'])}" if p["unblinded_by"] else "")
            + "</h3>"
        )
        parts.append(
            _table(
                ["block", "condition", "duration s", "run", "state"],
                [[b["index"] + 1, b["condition"], b["duration_s"], b["run_id"] or "—", b["state"]] for b in p["blocks"]],
                {2},
            )
        )
        red = (p.get("summary") or {}).get("reduction_by_condition") or {}
        if red:
            parts.append(
                "<p>Reduction against the off blocks: "
                + "; ".join(f"{_e(c)} WFE {100 * v['wfe']:.1f} %, RUD {100 * v['rud']:.1f} %" for c, v in red.items())
                + "</p>"
            )
    parts.append("<h3>Runs</h3>")
    parts.append(
        _table(
            ["run", "block", "controller", "state", "samples", "started", "ended", "reason"],
            [
                [
                    r["id"],
                    f"protocol {r['protocol_id']} block {(r['block'] or 0) + 1}: {r['condition']}" if r["protocol_id"] else "",
                    r["controller"],
                    r["state"],
                    r["samples"],
                    r["started_at"],
                    r["ended_at"],
                    r["reason"],
                ]
                for r in data["runs"]
            ],
            {4},
        )
        if data["runs"]
        else '<p class="muted">No runs.</p>'
    )
    out.append("".join(parts) + "</section>")
    # 5. metrics
    judged = "the true wrist angle (simulation)" if any(r["mode"] == "sim" for r in data["runs"]) else "the measured wrist angle"
    out.append(
        "<section><h2>Tremor metrics</h2>"
        + f'<p class="muted">Per run, 3-12 Hz, over {_e(judged)} from 2 s after the controller starts (GET'
        " /runs/{id}/metrics); the reduction is 1 − power / the subject's exo-off recording's power.</p>"
        + _table(METRICS_HEAD, metrics_rows(data["runs"]), set(range(2, 11)), cls="metrics")
        + "".join(
            f"<p>Run {r['id']} read against off run {r['off_run_id']}.</p>" for r in data["runs"] if r["off_run_id"] is not None
        )
        + "</section>"
    )
    # 6, 7. figures
    shown = {r["id"]: r for r in data["runs"] if r["metrics"] is not None}
    series = {rid: run_series(engine, rid) for rid in shown}
    labels = {rid: f"run {rid}: {r['condition'] or r['controller']}" for rid, r in shown.items()}
    spectra, ts = _figures(series, labels)
    out.append("<section><h2>Spectra</h2>" + (spectra or '<p class="muted">No run to show.</p>') + "</section>")
    out.append("<section><h2>Time series</h2>" + (ts or '<p class="muted">No run to show.</p>') + "</section>")
    # 8. scales
    sc = data["scales"]
    parts = ["<section><h2>Clinical scales</h2>"]
    for key, scale in SCALES.items():
        mine = {x["timepoint"]: x for x in sc["ratings"] if x["scale"] == key}
        if not mine:
            continue
        parts.append(f"<h3>{_e(scale.name)}</h3>")
        rows = [
            [
                i.number,
                i.label,
                i.side,
                *(fmt(mine[tp]["scores"].get(i.key), "g") if tp in mine else "—" for tp in ("before", "after")),
            ]
            for i in scale.items
        ]
        rows.append(
            [
                "",
                "total",
                "",
                *(
                    f"{mine[tp]['total']:g} / {mine[tp]['max_total']:g} ({mine[tp]['rated']} of {mine[tp]['items']})"
                    if tp in mine
                    else "—"
                    for tp in ("before", "after")
                ),
            ]
        )
        parts.append(_table(["item", "", "side", "before", "after"], rows, {3, 4}))
        for tp, x in mine.items():
            parts.append(
                f'<p class="muted">{_e(tp)}: rated by {_e(x["rated_by"])} {_e(x["rated_at"][:19])}. {_e(x["notes"])}</p>'
            )
        for c in sc["changes"]:
            if c["scale"] == key:
                parts.append(
                    f"<p>Change after − before: {c['change']:+g} ({c['before']:g} → {c['after']:g}, over the"
                    f" {c['items']} items rated at both)</p>"
                )
    if not sc["ratings"]:
        parts.append('<p class="muted">No scale entered.</p>')
    out.append("".join(parts) + "</section>")
    # 9. trips, E-STOPs, overrides
    ev = data["events"]
    trips = sum(1 for e in ev if e["kind"] == "trip")
    estops = sum(1 for e in ev if "estop" in e["cause"] and e["cause"] != "clear_estop")
    out.append(
        "<section><h2>Trips, E-STOPs and overrides</h2>"
        + f"<p>{trips} trips, {estops} E-STOPs, {sum(1 for o in data['overrides'] if o['done'])} checklist overrides.</p>"
        + (
            _table(
                ["run", "t (s)", "kind", "cause", "values"],
                [[e["run_id"], f"{e['t_s']:.3f}", e["kind"], e["cause"], json.dumps(e["values"])] for e in ev],
                {1},
            )
            if ev
            else '<p class="muted">No trip, fault, E-STOP or marker.</p>'
        )
        + "<h3>Checklist overrides</h3>"
        + (
            _table(
                ["", "by", "at", "reason"],
                [["overridden" if o["done"] else "withdrawn", o["by"], o["at"], o["reason"]] for o in data["overrides"]],
            )
            if data["overrides"]
            else '<p class="muted">None.</p>'
        )
        + "</section>"
    )
    # 10. software and parameters
    out.append(
        "<section><h2>Software and parameters</h2>"
        + _kv([("report made by", data["software_version"])])
        + _table(
            ["run", "code version", "parameters hash", "safety limits"],
            [[r["id"], r["code_version"], r["parameters_sha256"], r["safety_limits"]] for r in data["runs"]],
        )
        + '<p class="muted">The parameters hash is the SHA-256 (first 16 hex digits) of the run\'s scenario and'
        " parameter changes as canonical JSON: the same hash, the same configuration.</p>"
        + f"<footer>TAWE Lab — session {ses['id']} of {_e(subj['code'])} — {_e(data['generated_at'])}</footer>"
        + "</section>"
    )
    title = f"Session {ses['id']} — {subj['code']}"
    return (
        f'<!doctype html><html lang="en"><head><meta charset="utf-8"><title>{_e(title)}</title>'
        f"<style>{_CSS}</style></head><body>{''.join(out)}</body></html>"
    )


# ----------------------------------------------------------------------------- PDF


def chromium_path() -> str | None:
    """Chromium for the PDF: ``$TAWE_CHROMIUM``, else chromium or chromium-browser on PATH."""
    return os.environ.get("TAWE_CHROMIUM") or shutil.which("chromium") or shutil.which("chromium-browser")


def html_to_pdf(page: str, chromium: str | None = None, timeout_s: float = PDF_TIMEOUT_S) -> bytes:
    """``page`` printed to PDF by Chromium headless (A4 from the page's CSS, no header or footer
    of Chromium's); ReportError when Chromium is missing or fails."""
    exe = chromium or chromium_path()
    if exe is None:
        raise ReportError(
            "the PDF is printed by Chromium, which is not installed here (Debian: apt install chromium;"
            " or set TAWE_CHROMIUM); the HTML report is at ?format=html"
        )
    with tempfile.TemporaryDirectory(prefix="tawe-report-") as d:
        src, out = Path(d) / "report.html", Path(d) / "report.pdf"
        src.write_text(page, encoding="utf-8")
        cmd = [
            exe,
            "--headless",
            "--disable-gpu",
            "--no-first-run",
            "--disable-extensions",
            "--no-pdf-header-footer",
            f"--user-data-dir={Path(d) / 'profile'}",
            f"--print-to-pdf={out}",
            src.as_uri(),
        ]
        if hasattr(os, "geteuid") and os.geteuid() == 0:
            cmd.insert(1, "--no-sandbox")  # Chromium refuses to run as root with its sandbox
        try:
            done = subprocess.run(cmd, capture_output=True, timeout=timeout_s, check=False)
        except subprocess.TimeoutExpired:
            raise ReportError(f"Chromium did not print the report within {timeout_s:g} s") from None
        except OSError as err:  # not there, not executable
            raise ReportError(f"Chromium could not print the report: {exe}: {err.strerror}") from None
        if done.returncode != 0 or not out.exists() or out.stat().st_size == 0:
            tail = done.stderr.decode(errors="replace").strip().splitlines()[-3:]
            raise ReportError(f"Chromium could not print the report (exit {done.returncode}): {' | '.join(tail)}")
        return out.read_bytes()
