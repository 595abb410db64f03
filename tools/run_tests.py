"""The test passes of `make test` (docs/architecture.md "Tests"), run the fastest way this machine
allows while keeping every wall-clock test honest.

Passes:

- ``debian-packages``: Debian's chromium and postgresql when missing (``make debs``), beside the
  first passes; the wall-clock and PostgreSQL passes start once it is done;
- ``lint``, ``typecheck``: ruff (check and format) and mypy, beside ``warm-kernels`` at the start;
- ``numerics``: everything not marked ``realtime``, over both cores (pytest-xdist);
- ``generic-cpu``: the tests marked ``cross_cpu`` again with numba compiling for a generic x86-64
  CPU (no AVX), so a result that holds only on this machine's instruction set fails here;
- ``realtime``: the tests on the wall clock (engine workers, emulators, the rig, the service),
  one after another; ``browser``: the wall-clock tests that drive Chromium, after them;
- ``postgres-*``: the database and service tests on a throwaway PostgreSQL server (without the
  schemathesis pass, which fuzzes validation, not the database).

Where the engine's worker gets SCHED_FIFO (root, or an rtprio grant: probed in a child process
first), the CPU-bound passes (generic-cpu from the start, numerics once warm-kernels is done)
run *beside* the wall-clock ones, under SCHED_IDLE: the worker, its heartbeat relay and the
emulators run real-time above them, the service, the browser and the kernel workers come first, and
the CPU-bound passes take what is left (the wall-clock passes leave most of the CPU idle); they
can never take real-time priority themselves (``BACKGROUND``). No two wall-clock passes ever
overlap: they would share the worker's core. Where SCHED_FIFO is not granted, every pass runs
alone, one after another, as load would otherwise delay the worker's deadlines under the default
scheduler (docs/engine.md).

Each pass's output goes to ``results/test-logs/<pass>.log``; a failing pass prints its log. Each
pass reports its wall time and the CPU time of its processes (user + system, from ``wait4``), so
the budget is read from what each pass costs, not guessed. Exit status: 0 when every pass passed.

    python tools/run_tests.py [--serial] [--only PASS ...]
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
VENV = Path(sys.executable).parent
PYTEST = [str(VENV / "pytest"), "-p", "no:cacheprovider", "--durations=15"]  # the slowest tests in each log: the budget
# where the generic-CPU pass looks: the tests marked `cross_cpu` (each kernel against its reference
# form or exact values, determinism, the closed-loop figures) among the engine's and the plant's
NUMERIC_TESTS = ["tests/tawe_engine", "tests/devices/test_sim_plant.py"]
POSTGRES = [sys.executable, "tools/with_postgres.py", "--"]
# the database and service tests that use the fixture's database (tests/conftest.py: PostgreSQL
# here); not the ones that start `tawe serve` on a SQLite file of their own (restart, probe,
# responsive), nor the long protocol walks (their database work is the short tests' own)
PG_TESTS = [
    "tests/db",
    "tests/server",
    "--ignore=tests/server/test_openapi_fuzz.py",
    "--ignore=tests/server/test_restart.py",
    "--ignore=tests/server/test_probe_security.py",
    "--ignore=tests/server/test_responsive.py",
    "--deselect=tests/server/test_protocols.py::test_a_randomized_blinded_protocol_runs_to_its_summary",
    "--deselect=tests/server/test_protocols.py::test_prompts_pause_resume_and_abort",
    "--ignore=tests/server/test_replay.py",  # its chunk reads and writes are test_exports' on PostgreSQL
    "--ignore=tests/server/test_studies.py",  # a study's row is a plain table (test_db migrates it on PostgreSQL)
    # wall-clock tests whose database work is the others' (a run's rows, events, audit): the
    # devices of the rig, the E-STOP relay's tickets (its audited E-STOP stays), the live band
    # power, the dashboard's schema
    "--ignore=tests/server/test_hardware_service.py",
    "--deselect=tests/server/test_estop_relay.py::test_the_relay_stops_the_live_engine_and_only_for_a_ticket_holder",
    "--deselect=tests/server/test_estop_relay.py::test_revoking_a_token_closes_its_relay_socket_within_a_second",
    "--deselect=tests/server/test_supervisor.py::test_the_live_band_power_follows_the_control_rate",
    "--deselect=tests/server/test_api.py::test_me_examples_and_schema_for_the_dashboard",
    # the checklist's and the actuator check's rows are written on PostgreSQL by their
    # engine-free tests (test_clinical_checks, test_subjects); these add an engine's arm to them
    "--deselect=tests/server/test_checklist.py::test_a_persons_run_is_armed_only_once_every_item_holds",
    "--deselect=tests/server/test_checklist.py::test_the_active_term_is_armed_only_after_a_passed_actuator_check",
]
LOGS = ROOT / "results" / "test-logs"


@dataclass
class Pass:
    name: str
    argv: list[str]
    env: dict[str, str] = field(default_factory=dict)
    seconds: float = 0.0
    cpu_seconds: float = 0.0  # user + system of the pass's process tree (what it waited for)
    returncode: int | None = None


def passes() -> dict[str, Pass]:
    generic = {"NUMBA_CPU_NAME": "generic", "NUMBA_CACHE_DIR": str(ROOT / ".numba-generic")}
    ruff, mypy = str(VENV / "ruff"), str(VENV / "mypy")
    all_ = [
        # Debian's chromium and postgresql when missing (the Makefile's `debs`): the browser and
        # PostgreSQL passes wait for it, the rest runs meanwhile
        Pass("debian-packages", ["make", "--no-print-directory", "debs"]),
        Pass("lint", ["sh", "-c", f"{ruff} check . && {ruff} format --check ."]),
        Pass("typecheck", [mypy]),
        # the kernels the workers load, compiled once before the first worker needs them (a
        # worker compiling cold on a loaded machine would take most of its start-up timeout)
        Pass("warm-kernels", [str(VENV / "tawe"), "sim", "examples/active_fixed.toml", "--duration", "8"]),
        Pass("numerics", [*PYTEST, "-n", "2", "--dist", "loadgroup", "-m", "not realtime"]),
        # one process: over two xdist workers the same cold kernels were compiled by both (132 s
        # of CPU against 83 s alone, measured here), and this pass runs beside the others anyway
        Pass("generic-cpu", [*PYTEST, "-m", "cross_cpu and not realtime", *NUMERIC_TESTS], generic),
        Pass("realtime", [*PYTEST, "-m", "realtime and not browser"]),
        Pass("browser", [*PYTEST, "-m", "browser"]),  # wall-clock too (marked realtime), after the apt install
        Pass("postgres-numerics", [*POSTGRES, *PYTEST, "-m", "not realtime", *PG_TESTS]),
        Pass("postgres-realtime", [*POSTGRES, *PYTEST, "-m", "realtime", *PG_TESTS]),
    ]
    return {p.name: p for p in all_}


def realtime_permitted() -> bool:
    """Whether a child process can switch itself to SCHED_FIFO (as the engine's worker does)."""
    probe = "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))"
    return subprocess.run([sys.executable, "-c", probe], capture_output=True).returncode == 0


# A background pass runs under SCHED_IDLE (at niceness 19 where that is refused) and can never
# take real-time priority. SCHED_IDLE: any other task that wakes preempts it at once, the
# kernel's tty workers included, which carry the emulated servo bus's and sensor board's bytes
# between the ptys of a wall-clock test; under niceness 19 a woken worker could wait a scheduler
# slice behind a CPU-bound test (EEVDF), and the emulated selftest lost 1-25 of its 1000 bus
# cycles beside the numerics (bare pty round trips beside two CPU burners: p99.9 4.35 ms and 8 of
# 5000 over 3 ms at niceness 19, 0.39 ms and none under SCHED_IDLE; docs/architecture.md
# "Tests"). No real time: the services its tests start have E-STOP and heartbeat relays at
# SCHED_FIFO 70-75, above the emulators (60) of the wall-clock test beside them; as root the
# capability goes (setpriv), otherwise RLIMIT_RTPRIO 0 takes away an rtprio grant. Where
# SCHED_FIFO is refused the engine keeps the policy it inherited and says so (docs/engine.md).
BACKGROUND = [
    "nice",
    "-n",
    "19",
    *(["setpriv", "--bounding-set=-sys_nice"] if os.geteuid() == 0 and shutil.which("setpriv") else []),
]


def _background() -> None:
    resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except OSError:
        pass  # niceness 19 (BACKGROUND) is what is left


def child_env(p: Pass) -> dict[str, str]:
    """The environment of a pass: ours, with the pass's own variables, and bytecode writing on
    (PYTHONDONTWRITEBYTECODE, where the machine sets it, would make every pytest process parse
    and assertion-rewrite each test module and plugin again: ~6 of its ~14 s of collection)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    return {**env, **p.env}


def run_chain(chain: list[Pass], *, background: bool, lock: threading.Lock) -> None:
    for p in chain:
        log = LOGS / f"{p.name}.log"
        with lock:
            print(f"[tests] {p.name}: started{' (background, SCHED_IDLE)' if background else ''}", flush=True)
        t0 = time.monotonic()
        with log.open("w", encoding="utf-8") as out:
            argv = [*BACKGROUND, *p.argv] if background else p.argv
            proc = subprocess.Popen(
                argv, cwd=ROOT, env=child_env(p), stdout=out, stderr=subprocess.STDOUT,
                preexec_fn=_background if background else None,
            )  # fmt: skip
            # wait4: this child's own resource use, with every descendant it waited for (the
            # pytest workers, the services and engines they started), not the other chain's
            _, status, usage = os.wait4(proc.pid, 0)
            proc.returncode = p.returncode = os.waitstatus_to_exitcode(status)
        p.seconds = time.monotonic() - t0
        p.cpu_seconds = usage.ru_utime + usage.ru_stime
        text = log.read_text(encoding="utf-8", errors="replace")
        tally = next((ln.strip("= ") for ln in reversed(text.splitlines()) if " passed" in ln or " failed" in ln), "")
        with lock:
            verdict = "passed" if p.returncode == 0 else f"FAILED (exit {p.returncode})"
            cpu = f" (CPU {p.cpu_seconds:.0f} s)"
            print(f"[tests] {p.name}: {verdict} in {p.seconds:.0f} s{cpu}" + (f": {tally}" if tally else ""), flush=True)
            if p.returncode != 0:
                print(f"----- {log.relative_to(ROOT)} -----\n{text}----- end of {p.name} -----", flush=True)


def _start(chain: list[Pass], background: bool, lock: threading.Lock) -> threading.Thread:
    t = threading.Thread(target=run_chain, args=(chain,), kwargs={"background": background, "lock": lock})
    t.start()
    return t


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--serial", action="store_true", help="every pass alone, one after another")
    ap.add_argument("--only", nargs="+", metavar="PASS", help="run only these passes")
    args = ap.parse_args(argv)
    table = passes()
    chosen = list(table) if not args.only else args.only
    unknown = [n for n in chosen if n not in table]
    if unknown:
        ap.error(f"unknown pass {', '.join(unknown)}; the passes: {', '.join(table)}")
    LOGS.mkdir(parents=True, exist_ok=True)
    lock = threading.Lock()
    t0 = time.monotonic()
    rt = realtime_permitted()
    parallel = rt and not args.serial
    how = "wall-clock passes beside the CPU-bound ones" if parallel else "one pass after another"
    print(f"[tests] SCHED_FIFO {'granted' if rt else 'not granted'}: {how}", flush=True)

    def picked(*names: str) -> list[Pass]:
        return [table[n] for n in names if n in chosen]

    if parallel:
        # Phase 1: the workers' kernels compiled, with ruff, mypy and apt on the other core; the
        # generic-CPU pass at once at niceness 19, taking what these leave.
        debs = _start(picked("debian-packages"), False, lock)

        def generic_then_postgres() -> None:  # postgres-numerics needs the server apt installs
            run_chain(picked("generic-cpu"), background=True, lock=lock)
            debs.join()
            run_chain(picked("postgres-numerics"), background=True, lock=lock)

        generic = threading.Thread(target=generic_then_postgres)
        generic.start()
        checks = _start(picked("lint", "typecheck"), False, lock)
        run_chain(picked("warm-kernels"), background=False, lock=lock)
        # the numerics once the kernels are in numba's cache: started beside warm-kernels, their
        # two workers compiled the same kernels again (the generic pass has its own cache)
        bg = _start(picked("numerics"), True, lock)
        checks.join()  # mypy at niceness 0 must not run beside the wall-clock tests
        # Phase 2: the wall-clock passes one after another (the browser's once Chromium is
        # installed); postgres-numerics (no wall clock) follows generic-cpu at niceness 19
        # (started last, after the wall-clock chain, it ran alone at the end on a busy machine)
        run_chain(picked("realtime"), background=False, lock=lock)
        debs.join()
        run_chain(picked("browser", "postgres-realtime"), background=False, lock=lock)
        bg.join()
        generic.join()
    else:  # the numerics first: they also compile the kernels the workers load
        names = (
            "debian-packages",
            "lint",
            "typecheck",
            "numerics",
            "realtime",
            "browser",
            "generic-cpu",
            "postgres-numerics",
            "postgres-realtime",
        )
        run_chain(picked(*names), background=False, lock=lock)
    done = [table[n] for n in chosen if table[n].returncode is not None]
    failed = [p.name for p in done if p.returncode != 0]
    summary = ", ".join(f"{p.name} {p.seconds:.0f} s / CPU {p.cpu_seconds:.0f} s" for p in done)
    print(f"[tests] {'FAILED: ' + ', '.join(failed) if failed else 'all passed'} in {time.monotonic() - t0:.0f} s ({summary})")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
