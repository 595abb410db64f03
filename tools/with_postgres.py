"""Run a command against a throwaway PostgreSQL server (``make test-postgres``).

Starts Debian's PostgreSQL from a fresh data directory under a temporary folder (unix socket
only, no TCP port, trust authentication for the local socket), exports
``TAWE_TEST_POSTGRES_URL`` (an SQLAlchemy URL of its maintenance database: the tests create and
drop one fresh database per test from it), runs the command, and stops and removes the server
whatever the command's outcome. Run as root (CI), the server runs as the ``postgres`` user.

    python tools/with_postgres.py -- pytest tests/db tests/server
"""

from __future__ import annotations

import glob
import os
import pwd
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _bindir() -> Path:
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/postgres"))
    if not found:
        sys.exit("with_postgres: no PostgreSQL server found (apt-get install postgresql; `make test-postgres` does it)")
    return Path(found[-1]).parent


def main(argv: list[str]) -> int:
    if "--" in argv:
        argv = argv[argv.index("--") + 1 :]
    if not argv:
        sys.exit("usage: with_postgres.py -- COMMAND [ARGS...]")
    bindir = _bindir()
    as_user: list[str] = []
    root = tempfile.mkdtemp(prefix="tawe-pg-")
    if os.geteuid() == 0:  # postgres refuses to run as root
        pw = pwd.getpwnam("postgres")
        os.chown(root, pw.pw_uid, pw.pw_gid)
        as_user = ["runuser", "-u", "postgres", "--"]
    data, sock = f"{root}/data", root
    env = {**os.environ, "LC_ALL": "C.UTF-8"}

    def pg(*cmd: str, check: bool = True) -> subprocess.CompletedProcess[bytes]:
        return subprocess.run([*as_user, *cmd], env=env, check=check, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)

    try:
        pg(str(bindir / "initdb"), "-D", data, "-U", "postgres", "--auth=trust", "-E", "UTF8")
        pg(
            str(bindir / "pg_ctl"),
            "-D",
            data,
            "-l",
            f"{root}/server.log",
            "-w",
            "-o",
            f"-k {sock} -c listen_addresses='' -c fsync=off -c max_connections=200",
            "start",
        )
        for _ in range(100):
            if pg(str(bindir / "pg_isready"), "-h", sock, check=False).returncode == 0:
                break
            time.sleep(0.1)
        else:
            sys.exit("with_postgres: the server did not become ready: " + Path(f"{root}/server.log").read_text())
        version = pg(str(bindir / "postgres"), "--version").stdout.decode().strip()
        print(f"with_postgres: {version}, socket in {sock}", flush=True)
        url = f"postgresql+psycopg://postgres@/postgres?host={sock}"
        return subprocess.call(argv, env={**os.environ, "TAWE_TEST_POSTGRES_URL": url})
    except subprocess.CalledProcessError as exc:
        sys.stderr.write(exc.stdout.decode(errors="replace"))
        return 1
    finally:
        if Path(data).exists():
            pg(str(bindir / "pg_ctl"), "-D", data, "-m", "fast", "-w", "stop", check=False)
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
