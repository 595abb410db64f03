"""/sessions/{id}/report: the session report a clinician files (server.session_report), as HTML,
PDF (printed by Chromium) or the JSON it is made from."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, HTTPException, Query, Request
from fastapi.responses import HTMLResponse, JSONResponse, Response

from db.models import AuditLog, Subject
from server.deps import DbSession, PathId, Viewer
from server.errors import ErrorBody, errors
from server.routers.sessions import session_row
from server.session_report import ReportError, html_to_pdf, render_html, report_data

router = APIRouter(prefix="/sessions", tags=["reports"])

_OK = {
    "content": {"text/html": {}, "application/pdf": {}, "application/json": {}},
    "description": "the report: one section to a page",
}


@router.get(
    "/{session_id}/report",
    response_model=None,
    responses={**errors(404), 503: {"model": ErrorBody, "description": "no Chromium to print the PDF"}, 200: _OK},
)
def report(
    session_id: PathId,
    request: Request,
    db: DbSession,
    who: Viewer,
    format: Annotated[str, Query(pattern="^(html|pdf|json)$", description="html, pdf (Chromium's print) or json")] = "html",
) -> Response:
    """The session's report: subject and consent, the checklist, the safety limits in force, the
    protocols and runs, the tremor metrics table, spectra and time series, the scales, every trip,
    E-STOP and override, software version and parameter hashes. Blinded blocks stay blinded for
    a reader they are hidden from. Audited (it carries the subject's data)."""
    ses = session_row(db, session_id)
    engine = request.app.state.db
    data = report_data(engine, db, session_id, who)
    subj = db.get(Subject, ses.subject_id)
    name = f"session-{session_id}-{subj.code if subj else 'subject'}"
    db.add(
        AuditLog(
            user=who.name, method="GET", path=request.url.path, status=200, detail=f"report of session {session_id} ({format})"
        )
    )
    db.commit()
    if format == "json":
        return JSONResponse(data)
    page = render_html(data, engine)
    if format == "html":
        return HTMLResponse(page)
    try:
        pdf = html_to_pdf(page)
    except ReportError as err:
        raise HTTPException(503, str(err)) from None
    return Response(pdf, media_type="application/pdf", headers={"Content-Disposition": f'attachment; filename="{name}.pdf"'})
