"""Password sign-in (issue #21): the policy, Argon2id hashes, the first admin's set-up, sessions
that expire, change and reset (audited, ending sign-ins), throttling per address and account."""

from __future__ import annotations

from collections.abc import Iterator
from datetime import timedelta

import pytest
from argon2 import PasswordHasher
from fastapi.testclient import TestClient
from sqlmodel import Session, select

from db.models import ApiToken, AuditLog, User, utcnow
from server.app import Settings, create_app
from server.auth import issue_token
from server.passwords import MIN_LENGTH, PasswordError, Passwords, check_policy
from server.routers.auth import ACCOUNT_FAILURES
from tests.support.service import local_client

ADMIN = "passwords-admin-token"
GOOD = "plum orchard at dusk"
OTHER = "seven quiet lanterns"


@pytest.fixture
def client(db_url: str) -> Iterator[TestClient]:
    with local_client(create_app(Settings(db_url=db_url, admin_token=ADMIN, session_hours=2.0))) as c:
        yield c


def h(token: str = ADMIN) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def audit(c: TestClient) -> list[AuditLog]:
    with Session(c.app.state.db) as s:  # type: ignore[attr-defined]
        return list(s.exec(select(AuditLog).order_by(AuditLog.id)).all())  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("password", "why"),
    [
        ("short one", f"at least {MIN_LENGTH}"),
        ("x" * 129, "at most 128"),
        ("Password2026!", "most common"),
        ("P@ssw0rd-2026", "most common"),
        ("exoskeleton!!", "most common"),
        ("my name is alice ok", "user name"),
        ("abababababababab", "different characters"),
    ],
)
def test_the_policy_refuses_with_a_reason(password: str, why: str) -> None:
    with pytest.raises(PasswordError, match=why):
        check_policy(password, "alice")


def test_the_policy_takes_pass_phrases_and_no_composition_rules() -> None:
    for ok in (GOOD, "correct horse battery staple", "zq8#Lm2!vR7p", "ünïcødé passwørd ✓"):
        check_policy(ok, "alice")


def test_hashes_are_argon2id_salted_and_verify() -> None:
    pw = Passwords(PasswordHasher(time_cost=1, memory_cost=8192, parallelism=1))
    a, b = pw.hash(GOOD), pw.hash(GOOD)
    assert a.startswith("$argon2id$") and a != b  # a salt of its own each time
    assert pw.verify(a, GOOD) and not pw.verify(a, OTHER)
    assert not pw.verify(None, GOOD)  # no such user: refused after the same work
    assert not pw.verify("not a hash", GOOD)
    default = Passwords()
    assert default.needs_rehash(a) and not pw.needs_rehash(a)  # weaker than the defaults: replaced at the next sign-in
    assert not default.needs_rehash(default.hash(GOOD))


def test_first_admin_setup_then_sign_in(client: TestClient) -> None:
    c = client
    assert c.get("/auth/status").json() == {
        "setup_required": True,
        "session_hours": 2.0,
        "password_min_length": MIN_LENGTH,
        "password_max_length": 128,
    }
    # the set-up code is an admin token; without one, or with a weak password, nothing happens
    assert c.post("/auth/setup", json={"name": "a.clinician", "password": GOOD}).status_code == 401
    r = c.post("/auth/setup", json={"name": "a.clinician", "password": "password1234"}, headers=h())
    assert r.status_code == 422 and "common" in r.json()["detail"][0]["msg"]
    r = c.post("/auth/setup", json={"name": "a.clinician", "password": GOOD}, headers=h())
    assert r.status_code == 200 and r.headers["cache-control"] == "no-store"
    first = r.json()
    assert (first["name"], first["role"]) == ("a.clinician", "admin")
    assert c.get("/me", headers=h(first["token"])).json()["session"] is True
    assert c.get("/auth/status").json()["setup_required"] is False
    assert c.post("/auth/setup", json={"name": "b.other", "password": OTHER}, headers=h()).status_code == 409  # once
    # sign in with the password: a session token of session_hours
    r = c.post("/auth/sign-in", json={"name": "a.clinician", "password": GOOD})
    assert r.status_code == 200
    ses = r.json()
    me = c.get("/me", headers=h(ses["token"])).json()
    assert me["name"] == "a.clinician" and me["role"] == "admin" and me["session"] is True
    with Session(c.app.state.db) as s:  # type: ignore[attr-defined]
        row = s.get(ApiToken, me["token_id"])
        assert row is not None and row.kind == "session" and row.label == "sign-in"
        left = row.expires_at.replace(tzinfo=None) - utcnow().replace(tzinfo=None)  # type: ignore[union-attr]
        assert timedelta(hours=1.99) < left <= timedelta(hours=2.0)
        stored = s.exec(select(User).where(User.name == "a.clinician")).one().password_hash
        assert stored is not None and stored.startswith("$argon2id$") and GOOD not in stored
    # wrong password and unknown user: the same 401, the same words
    bad = c.post("/auth/sign-in", json={"name": "a.clinician", "password": OTHER})
    nobody = c.post("/auth/sign-in", json={"name": "nobody", "password": GOOD})
    assert bad.status_code == nobody.status_code == 401 and bad.json() == nobody.json()
    # sign-out ends the session; the token is refused after
    assert c.post("/auth/sign-out", headers=h(ses["token"])).status_code == 204
    assert c.get("/me", headers=h(ses["token"])).status_code == 401
    # the audit log names who set up, who signed in and the refusals, never a password
    log = audit(c)
    tried = [(e.user, e.path, e.status, e.detail) for e in log if e.path.startswith("/auth/")]
    assert ("a.clinician", "/auth/setup", 200, "first admin 'a.clinician'") in tried
    assert ("a.clinician", "/auth/sign-in", 200, "sign-in as 'a.clinician'") in tried
    assert ("-", "/auth/sign-in", 401, "sign-in as 'nobody'") in tried
    assert all(GOOD not in e.detail and OTHER not in e.detail for e in log)


def test_the_printed_code_is_revoked_by_the_setup(db_url: str) -> None:
    printed: list[str] = []
    app = create_app(Settings(db_url=db_url, on_admin_token=printed.append))
    with local_client(app) as c:
        (code,) = printed
        assert c.get("/me", headers=h(code)).status_code == 200
        # before the setup the printed code is the last way in: it cannot sign itself out
        assert c.post("/auth/sign-out", headers=h(code)).status_code == 409
        r = c.post("/auth/setup", json={"name": "admin", "password": GOOD}, headers=h(code))
        assert r.status_code == 200 and r.json()["name"] == "admin"
        assert c.get("/me", headers=h(code)).status_code == 401  # it was on a terminal: gone
        assert c.get("/me", headers=h(r.json()["token"])).status_code == 200


def _admin_with_password(c: TestClient) -> str:
    r = c.post("/auth/setup", json={"name": "a.clinician", "password": GOOD}, headers=h())
    assert r.status_code == 200
    return str(r.json()["token"])


def test_admins_reset_and_users_change_passwords_and_sign_ins_end(client: TestClient) -> None:
    c = client
    admin = _admin_with_password(c)
    # an admin creates a clinician with a password (the policy applies; nothing is left on refusal)
    assert (
        c.post("/users", json={"name": "nurse.b", "role": "operator", "password": "nurse.b rocks"}, headers=h(admin)).status_code
        == 422
    )
    assert c.get("/users", headers=h(admin)).json()[-1]["name"] != "nurse.b"
    u = c.post("/users", json={"name": "nurse.b", "role": "operator", "password": OTHER}, headers=h(admin)).json()
    assert u["has_password"] is True and u["password_changed_at"] is not None
    one = c.post("/auth/sign-in", json={"name": "nurse.b", "password": OTHER}).json()["token"]
    two = c.post("/auth/sign-in", json={"name": "nurse.b", "password": OTHER}).json()["token"]
    script = issue_token(c.app.state.db, "nurse.b", "operator", label="script")  # type: ignore[attr-defined]
    # the user changes their own: the current one is needed; their other sign-in ends, this one stays
    r = c.put("/me/password", json={"current_password": GOOD, "new_password": "amber tide pools"}, headers=h(one))
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][-1] == "current_password"
    r = c.put("/me/password", json={"current_password": OTHER, "new_password": "Password2027"}, headers=h(one))
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][-1] == "new_password"
    assert (
        c.put("/me/password", json={"current_password": OTHER, "new_password": "amber tide pools"}, headers=h(one)).status_code
        == 204
    )
    assert c.get("/me", headers=h(one)).status_code == 200 and c.get("/me", headers=h(two)).status_code == 401
    assert c.get("/me", headers=h(script)).status_code == 200  # a script's token is not a sign-in
    assert c.post("/auth/sign-in", json={"name": "nurse.b", "password": OTHER}).status_code == 401
    # an admin resets it (operators cannot): every sign-in of theirs ends
    assert c.put(f"/users/{u['id']}/password", json={"password": "granite meadow"}, headers=h(one)).status_code == 403
    assert c.put(f"/users/{u['id']}/password", json={"password": "granite meadow"}, headers=h(admin)).status_code == 200
    assert c.get("/me", headers=h(one)).status_code == 401
    assert c.post("/auth/sign-in", json={"name": "nurse.b", "password": "granite meadow"}).status_code == 200
    # and takes password sign-in away
    r = c.delete(f"/users/{u['id']}/password", headers=h(admin))
    assert r.status_code == 200 and r.json()["has_password"] is False
    assert c.post("/auth/sign-in", json={"name": "nurse.b", "password": "granite meadow"}).status_code == 401
    me = c.get("/me", headers=h(admin)).json()
    assert c.delete(f"/users/{me['user_id']}/password", headers=h(admin)).status_code == 409  # the last admin's
    # all of it audited, with who did what to whom
    details = [e.detail for e in audit(c)]
    for d in (
        "password of 'nurse.b' set at creation",
        "password of 'nurse.b' changed by themselves",
        "password of 'nurse.b' reset by 'a.clinician'",
        "password of 'nurse.b' removed by 'a.clinician'",
    ):
        assert d in details, d


def test_a_user_without_a_password_gets_the_first_from_an_admin(client: TestClient) -> None:
    c = client
    tok = issue_token(c.app.state.db, "script.runner", "operator")  # type: ignore[attr-defined]
    r = c.put("/me/password", json={"current_password": "x", "new_password": GOOD}, headers=h(tok))
    assert r.status_code == 409 and "admin" in r.json()["detail"]


def test_sign_in_is_throttled_per_account_and_per_address(db_url: str) -> None:
    app = create_app(Settings(db_url=db_url, admin_token=ADMIN, auth_failures_allowed=ACCOUNT_FAILURES + 5))
    with local_client(app) as c:
        _admin_with_password(c)
        codes = [
            c.post("/auth/sign-in", json={"name": "a.clinician", "password": f"guess {i}"}).status_code
            for i in range(ACCOUNT_FAILURES + 1)
        ]
        assert codes[:ACCOUNT_FAILURES] == [401] * ACCOUNT_FAILURES and codes[-1] == 429
        # held for this account, even with the right password; other accounts are not
        r = c.post("/auth/sign-in", json={"name": "a.clinician", "password": GOOD})
        assert r.status_code == 429 and int(r.headers["retry-after"]) > 0
        assert c.post("/auth/sign-in", json={"name": "someone.else", "password": GOOD}).status_code == 401
        # every refusal counted against the address too: past its limit, 429 for anything without a token
        for i in range(5):
            c.post("/auth/sign-in", json={"name": f"x{i}", "password": GOOD})
        assert c.post("/auth/sign-in", json={"name": "someone.else", "password": GOOD}).status_code == 429
        assert c.get("/subjects", headers=h()).status_code == 200  # a valid token still goes through


def test_settings_refuse_nonsense_lifetimes() -> None:
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="session_hours"):
            Settings(session_hours=bad)
