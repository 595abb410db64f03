"""/users and /tokens: accounts, roles, issuing and revoking bearer tokens (fresh database each)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session, select

from db.models import ApiToken, AuditLog
from server.app import Settings, create_app
from server.client import LabClient, LabError
from tests.support.service import LOCAL, local_client

ADMIN = "admin-token-for-user-tests"


@pytest.fixture
def client(db_url: str) -> Iterator[TestClient]:
    with local_client(create_app(Settings(db_url=db_url, admin_token=ADMIN))) as c:
        yield c


def h(token: str = ADMIN) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def make_user(c: TestClient, name: str, role: str) -> tuple[int, str]:
    r = c.post("/users", json={"name": name, "role": role}, headers=h())
    assert r.status_code == 201, r.text
    uid = r.json()["id"]
    t = c.post("/tokens", json={"user_id": uid, "label": f"{name} laptop"}, headers=h())
    assert t.status_code == 201, t.text
    return uid, t.json()["token"]


def test_admin_creates_users_whose_tokens_carry_their_role(client: TestClient) -> None:
    c = client
    uid, tok = make_user(c, "nurse.a", "operator")
    me = c.get("/me", headers=h(tok)).json()
    assert {k: me[k] for k in ("name", "role", "user_id", "token_id", "session")} == {
        "name": "nurse.a",
        "role": "operator",
        "user_id": uid,
        "token_id": 2,
        "session": False,  # a script's token (POST /tokens), not a sign-in
    }
    # an operator may create subjects but not users
    assert c.post("/subjects", json={"code": "P-1"}, headers=h(tok)).status_code == 201
    r = c.post("/users", json={"name": "x", "role": "admin"}, headers=h(tok))
    assert r.status_code == 403 and "admin role" in r.json()["detail"]
    users = c.get("/users", headers=h()).json()
    assert [(u["name"], u["role"], u["active_tokens"]) for u in users] == [("admin", "admin", 1), ("nurse.a", "operator", 1)]
    assert c.post("/users", json={"name": "nurse.a"}, headers=h()).status_code == 409
    # the token is shown once; the database holds its SHA-256 only
    with Session(c.app.state.db) as s:  # type: ignore[attr-defined]
        rows = s.exec(select(ApiToken)).all()
        assert all(tok not in (r.token_sha256, r.label) for r in rows)
        assert {r.label for r in rows} == {"TAWE_ADMIN_TOKEN", "nurse.a laptop"}
    assert all("token" not in t for t in c.get("/tokens", headers=h()).json())


def test_bad_input_names_the_field(client: TestClient) -> None:
    r = client.post("/users", json={"name": "Dr Who", "role": "superuser"}, headers=h())
    assert r.status_code == 422
    locs = {tuple(e["loc"]) for e in r.json()["detail"]}
    assert locs == {("body", "name"), ("body", "role")}
    r = client.post("/tokens", json={"user_id": 999}, headers=h())
    assert r.status_code == 404 and "no user 999" in r.json()["detail"]


def test_revoked_tokens_stop_working_and_revoking_is_idempotent(client: TestClient) -> None:
    c = client
    uid, tok = make_user(c, "script", "operator")
    tid = c.get("/me", headers=h(tok)).json()["token_id"]
    first = c.post(f"/tokens/{tid}/revoke", headers=h(tok))  # a user may revoke their own token
    assert first.status_code == 200 and first.json()["revoked"] is True and first.json()["revoked_at"]
    r = c.get("/me", headers=h(tok))
    assert r.status_code == 401 and "revoked" in r.json()["detail"]
    assert c.post(f"/tokens/{tid}/revoke", headers=h()).json() == first.json()  # idempotent
    assert c.get(f"/users/{uid}", headers=h()).json()["active_tokens"] == 0


def test_the_estops_cache_of_authorized_tokens_never_outlives_a_revocation_or_a_role(client: TestClient) -> None:
    """The e-stop authorizes from the tokens the service authorized lately (no database on its
    path); revoking a token or changing a role clears that at once. Run 999 does not exist: an
    authorized e-stop is a 404, a refused one 401 or 403."""
    c = client
    uid, tok = make_user(c, "nurse.b", "operator")
    assert c.post("/runs/999/estop", headers=h(tok)).status_code == 404  # authorized, now cached
    c.patch(f"/users/{uid}", json={"role": "viewer"}, headers=h())
    assert c.post("/runs/999/estop", headers=h(tok)).status_code == 403
    c.patch(f"/users/{uid}", json={"role": "operator"}, headers=h())
    assert c.post("/runs/999/estop", headers=h(tok)).status_code == 404
    tid = c.get("/me", headers=h(tok)).json()["token_id"]
    c.post(f"/tokens/{tid}/revoke", headers=h())
    assert c.post("/runs/999/estop", headers=h(tok)).status_code == 401
    assert c.post("/runs/999/estop", headers=h("never-issued")).status_code == 401


def test_the_principal_cache_forgets_after_its_ttl() -> None:
    from server.auth import Principal, PrincipalCache

    who = Principal("a", "operator", 1, 1)
    cache = PrincipalCache(ttl_s=60.0)
    cache.put("h1", who)
    assert cache.get("h1") == who and cache.get("h2") is None
    cache.clear()
    assert cache.get("h1") is None
    stale = PrincipalCache(ttl_s=-1.0)  # every entry already older than its ttl
    stale.put("h1", who)
    assert stale.get("h1") is None


def test_users_manage_their_own_tokens_only(client: TestClient) -> None:
    c = client
    a_id, a_tok = make_user(c, "viewer.a", "viewer")
    b_id, _b_tok = make_user(c, "viewer.b", "viewer")
    # rotation: a viewer issues itself a new token and revokes the old one
    new = c.post("/tokens", json={"user_id": a_id, "label": "rotated"}, headers=h(a_tok))
    assert new.status_code == 201
    old_id = c.get("/me", headers=h(a_tok)).json()["token_id"]
    assert c.post(f"/tokens/{old_id}/revoke", headers=h(new.json()["token"])).status_code == 200
    a2 = new.json()["token"]
    assert [t["label"] for t in c.get("/tokens", headers=h(a2)).json()] == ["viewer.a laptop", "rotated"]
    # but not another user's
    assert c.post("/tokens", json={"user_id": b_id}, headers=h(a2)).status_code == 403
    assert c.get(f"/tokens?user_id={b_id}", headers=h(a2)).status_code == 403
    b_tid = c.get(f"/tokens?user_id={b_id}", headers=h()).json()[0]["id"]
    assert c.post(f"/tokens/{b_tid}/revoke", headers=h(a2)).status_code == 403


def test_the_last_admin_cannot_lock_everyone_out(client: TestClient) -> None:
    c = client
    admin = c.get("/me", headers=h()).json()
    r = c.post(f"/tokens/{admin['token_id']}/revoke", headers=h())
    assert r.status_code == 409 and "last active admin token" in r.json()["detail"]
    r = c.patch(f"/users/{admin['user_id']}", json={"role": "viewer"}, headers=h())
    assert r.status_code == 409 and "last admin" in r.json()["detail"]
    # with a second admin both become possible
    _, other = make_user(c, "admin.b", "admin")
    assert c.post(f"/tokens/{admin['token_id']}/revoke", headers=h()).json()["revoked"] is True
    assert c.get("/me", headers=h()).status_code == 401
    assert c.patch(f"/users/{admin['user_id']}", json={"role": "operator"}, headers=h(other)).json()["role"] == "operator"
    with Session(c.app.state.db) as s:  # type: ignore[attr-defined]
        log = [(a.user, a.method, a.path, a.status) for a in s.exec(select(AuditLog)).all()]
    assert ("admin", "POST", f"/tokens/{admin['token_id']}/revoke", 409) in log
    assert ("admin.b", "PATCH", f"/users/{admin['user_id']}", 200) in log


def test_the_env_admin_token_is_restored_at_start(db_url: str) -> None:
    with local_client(create_app(Settings(db_url=db_url, admin_token=ADMIN))) as c:
        admin = c.get("/me", headers=h()).json()
        _, other = make_user(c, "admin.b", "admin")
        c.post(f"/tokens/{admin['token_id']}/revoke", headers=h(other))
        c.patch(f"/users/{admin['user_id']}", json={"role": "viewer"}, headers=h(other))
        assert c.get("/me", headers=h()).status_code == 401
    with local_client(create_app(Settings(db_url=db_url, admin_token=ADMIN))) as c:
        assert c.get("/me", headers=h()).json() == admin


def test_the_python_client_manages_users_and_reports_422_fields(client: TestClient) -> None:
    lab = LabClient(LOCAL, ADMIN, http=client)
    uid = lab.create_user("script.b", "operator")["id"]
    tok = lab.issue_token(uid, "block design")
    me = LabClient(LOCAL, tok, http=client).me()
    assert (me["name"], me["role"]) == ("script.b", "operator")
    with pytest.raises(LabError) as err:
        lab.create_session(4242)
    assert err.value.status == 422 and str(err.value) == "HTTP 422: body.subject_id: no subject 4242"
    assert lab.revoke_token(me["token_id"])["revoked"] is True
    with pytest.raises(LabError) as err:
        LabClient(LOCAL, tok, http=client).me()
    assert err.value.status == 401


def test_tokens_expire_and_cannot_outlive_the_token_that_issued_them(client: TestClient) -> None:
    from datetime import UTC, datetime, timedelta

    c = client
    uid, tok = make_user(c, "nurse.x", "operator")  # issued by the admin's never-expiring token
    rows = c.get("/tokens", params={"user_id": uid}, headers=h()).json()
    left = datetime.fromisoformat(rows[0]["expires_at"]) - datetime.now(UTC)
    assert timedelta(days=89.9) < left <= timedelta(days=90)  # the default lifetime
    short = c.post("/tokens", json={"user_id": uid, "expires_in_days": 1}, headers=h(tok))
    assert short.status_code == 201
    short_tok, short_exp = short.json()["token"], datetime.fromisoformat(short.json()["expires_at"])
    # a one-day token mints no longer one, and its default is clamped to its own end
    too_long = c.post("/tokens", json={"user_id": uid, "expires_in_days": 2}, headers=h(short_tok))
    assert too_long.status_code == 422 and "expires_in_days" in too_long.text
    clamped = c.post("/tokens", json={"user_id": uid}, headers=h(short_tok))
    assert clamped.status_code == 201 and datetime.fromisoformat(clamped.json()["expires_at"]) == short_exp
    assert c.post("/tokens", json={"user_id": uid, "expires_in_days": 400}, headers=h()).status_code == 422
    # once past its expiry a token is refused everywhere, like a revoked one
    with Session(c.app.state.db) as s:  # type: ignore[attr-defined]
        row = s.exec(select(ApiToken).where(ApiToken.id == short.json()["id"])).one()
        row.expires_at = datetime.now(UTC) - timedelta(seconds=1)
        s.add(row)
        s.commit()
    c.app.state.principals.clear()  # type: ignore[attr-defined]
    r = c.get("/me", headers=h(short_tok))
    assert r.status_code == 401 and "expired" in r.json()["detail"]
    assert c.get("/me", headers=h(tok)).status_code == 200
