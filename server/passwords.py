"""Passwords for clinicians' sign-in (issue #21): Argon2id hashes and the password policy.

**Hashing.** argon2-cffi's ``PasswordHasher`` with its defaults, RFC 9106's second recommended
option (Argon2id, t = 3, m = 64 MiB, p = 4): about 0.17 s per hash on the lab PC (Xeon, 2 cores).
At most :data:`CONCURRENT_HASHES` hashes run at once, so a burst of sign-ins costs at most
128 MiB and one core's worth of time, never the engine's. A stored hash made with older
parameters is replaced at the next successful sign-in. A sign-in for an unknown user still
verifies (against a hash of a random password), so the answer's timing does not tell which
names exist.

**Policy** (NIST SP 800-63B §3.1.1.2: length and a blocklist, no composition rules, no forced
periodic change):

- :data:`MIN_LENGTH` to :data:`MAX_LENGTH` characters (a pass phrase is welcome);
- not the user name, nor containing it;
- not a common password, nor one with digits and symbols around it ("Password2026!");
- at least :data:`MIN_DISTINCT` different characters ("aaaaaaaaaaaa", "abababababab").
"""

from __future__ import annotations

import re
import secrets
import threading

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError, VerifyMismatchError

from db.models import PASSWORD_MAX_LENGTH

__all__ = [
    "CONCURRENT_HASHES",
    "MAX_LENGTH",
    "MIN_DISTINCT",
    "MIN_LENGTH",
    "PasswordError",
    "Passwords",
    "check_policy",
]

MIN_LENGTH = 12
MAX_LENGTH = PASSWORD_MAX_LENGTH  # 128, also the request models' bound
MIN_DISTINCT = 5
CONCURRENT_HASHES = 2

# the bases of the passwords tried first by anyone guessing (leaked-password lists' top entries,
# and this lab's own words); compared after stripping digits, symbols and case
COMMON = frozenset(
    """
    password passw0rd passwort motdepasse contrasena qwerty qwertyuiop qwertz azerty asdfgh asdfghjkl
    zxcvbnm letmein welcome iloveyou admin administrator root changeme default secret trustno
    dragon monkey master shadow sunshine princess football baseball superman batman starwars
    abc abcdef abcdefgh abcdefghijkl login hello whatever freedom computer internet summer winter
    spring autumn test testing guest user tawe tawelab exoskeleton tremor parkinson clinic hospital
    laboratory lab doctor nurse patient
    """.split()
)


_LEET = str.maketrans("@4310$5!7", "aaeiosslt")


class PasswordError(ValueError):
    """A password the policy refuses; the message says why (shown to the user as is)."""


def check_policy(password: str, user_name: str) -> None:
    """Raise :class:`PasswordError` unless ``password`` is acceptable for ``user_name``."""
    n = len(password)
    if n < MIN_LENGTH:
        raise PasswordError(f"a password needs at least {MIN_LENGTH} characters (this one has {n}); a pass phrase is fine")
    if n > MAX_LENGTH:
        raise PasswordError(f"a password has at most {MAX_LENGTH} characters")
    low = password.lower()
    name = user_name.lower()
    if len(name) >= 3 and name in low:
        raise PasswordError("a password must not contain the user name")
    core = re.sub(r"^[\W\d_]+|[\W\d_]+$", "", low)  # "Password2026!" → "password"
    candidates = {low, core, core.translate(_LEET), re.sub(r"[\W\d_]+", "", core)}  # "p@ssw0rd" → "password"
    if candidates & COMMON:
        raise PasswordError("this is one of the most common passwords: choose another")
    if len(set(password)) < MIN_DISTINCT:
        raise PasswordError(f"a password needs at least {MIN_DISTINCT} different characters")


class Passwords:
    """Hash and verify (thread-safe; at most ``CONCURRENT_HASHES`` at once)."""

    def __init__(self, hasher: PasswordHasher | None = None) -> None:
        self.hasher = hasher or PasswordHasher()
        self._slots = threading.BoundedSemaphore(CONCURRENT_HASHES)
        self._decoy: str | None = None  # made at the first sign-in of an unknown user
        self._decoy_lock = threading.Lock()

    def hash(self, password: str) -> str:
        with self._slots:
            return self.hasher.hash(password)

    def verify(self, stored: str | None, password: str) -> bool:
        """True when ``password`` matches ``stored`` (None: no such user or no password: always
        False, after the same work as a real check)."""
        with self._slots:
            try:
                return self.hasher.verify(stored or self._decoy_hash(), password) and stored is not None
            except (VerifyMismatchError, VerificationError, InvalidHashError):
                return False

    def _decoy_hash(self) -> str:
        """A hash of a random password: what an unknown user's sign-in is verified against."""
        with self._decoy_lock:
            if self._decoy is None:
                self._decoy = self.hasher.hash(secrets.token_urlsafe(24))
            return self._decoy

    def needs_rehash(self, stored: str) -> bool:
        return self.hasher.check_needs_rehash(stored)
