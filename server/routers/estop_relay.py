"""``/estop-relay``: where the dashboard sends its E-STOP first (server.estop_relay), with a
short-lived ticket for the relay's WebSocket."""

from __future__ import annotations

from fastapi import APIRouter, Request
from pydantic import BaseModel

from server.deps import Operator

router = APIRouter(prefix="/estop-relay", tags=["runs"])


class RelayTicket(BaseModel):
    url: str | None  # ws://host:port/ of the relay; None when the service runs without one
    ticket: str | None  # append as ?ticket=...; valid for expires_in_s, for opening a socket
    expires_in_s: float | None


@router.get("", response_model=RelayTicket)
def relay_ticket(request: Request, who: Operator) -> RelayTicket:
    """A ticket to open the E-STOP relay's WebSocket (operators and admins). The relay stops the
    live engine on ``{"estop": run_id, "reason": ...}`` at real-time priority and tells the
    service, which ends the run aborted and latches; ``POST /runs/{id}/estop`` stays the
    record and the fallback."""
    relay = request.app.state.estop_relay
    url = relay.url(request.url.hostname) if relay is not None else None
    if url is None:
        return RelayTicket(url=None, ticket=None, expires_in_s=None)
    return RelayTicket(url=url, ticket=relay.ticket(who), expires_in_s=relay.tickets.ttl_s)
