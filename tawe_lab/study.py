"""Batch studies on Dask (``tawe study``, docs/studies.md): every case of a spec
(:mod:`tawe_lab.study_spec`) is one task on a ``distributed`` cluster that runs ``tawe sim``'s
headless simulation with its exo-off baseline and returns the whole ``tawe sim --json`` summary.

- The cluster: a :class:`distributed.LocalCluster` on the loopback (process workers, one thread
  each, BLAS and numba at one thread), or an existing scheduler (``tcp://HOST:PORT``) whose
  workers have the same ``tawe-lab`` installed. :func:`dask_client` opens either;
  :func:`map_tasks` runs any module-level function over a list of inputs on it, results in
  completion order, and is what the repository's own sweeps use as well.
- Durability: each finished case is written at once to ``OUT/NAME.cases/CASE_ID.json`` (written
  to a temporary file and renamed), so a study stopped anywhere loses at most the cases in
  flight; ``OUT/NAME.parquet`` (one row per case) and ``OUT/NAME.summary.json`` are written from
  those records at the end. Re-running the spec skips the cases recorded without error (resume)
  and runs the failed ones again.
- Failures: a case whose simulation raises is recorded with its error; a case whose worker dies
  is run again by the scheduler (Dask's ``allowed-failures``, 3 by default) and recorded as
  failed after that; neither stops the study.
"""

from __future__ import annotations

import json
import math
import os
import socket
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tawe_engine.errors import ConfigError
from tawe_lab.jsonable import clean
from tawe_lab.machine import machine_info, software_version
from tawe_lab.scenario import parse_scenario
from tawe_lab.sim import run_simulation
from tawe_lab.study_spec import Case, StudySpec

if TYPE_CHECKING:
    from distributed import Client

__all__ = [
    "ONE_THREAD_ENV",
    "StudyStore",
    "dask_client",
    "map_tasks",
    "run_case",
    "run_study",
    "run_tasks",
    "submit_tasks",
    "task_result",
]

# every worker process runs one case at a time on one core: BLAS, OpenMP and numba single-threaded
ONE_THREAD_ENV = {k: "1" for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")}
# a LocalCluster's workers without the diagnostics that take the GIL from a long CPU-bound task:
# the statistical profiler (a stack sample every 10 ms), the 20 ms event-loop tick and the 0.1-0.5 s
# memory and system monitors (docs/studies.md: a 20 s case 4.99 s -> 4.68 s in a worker; the
# dashboard's task stream and progress stay, its Profile page stays empty)
QUIET_WORKERS = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.worker.memory.monitor-interval": "1s",
}
# keys of ``tawe sim --json`` that measure this machine, not the simulation (left out of equality)
TIMING_KEYS = ("cycle_us_p50", "cycle_us_p99", "realtime_factor", "wall_time_s")
HEADLINE = (
    "tremor_power_reduction.wfe",
    "tremor_power_reduction.rud",
    "voluntary_tracking_rms_rad.wfe",
    "voluntary_tracking_rms_rad.rud",
    "max_abs_u_exo_nm",
    "u_exo_hf_rms_nm",
)


def to_json(obj: Any) -> Any:
    """What a record stores: the JSON form ``tawe sim --json`` prints (NaN/inf as null)."""
    return clean(obj)


def run_case(scenario: dict[str, Any]) -> dict[str, Any]:
    """On a worker: one case's simulation with its exo-off baseline; the summary or the error."""
    t0 = time.perf_counter()
    out: dict[str, Any] = {"worker": f"{socket.gethostname()}:{os.getpid()}", "summary": None, "error": None}
    try:
        out["summary"] = to_json(run_simulation(parse_scenario(scenario)).summary)
    except Exception as err:  # recorded with the case, never fatal to the study
        out["error"] = f"{type(err).__name__}: {err}"
    out["wall_time_s"] = time.perf_counter() - t0
    return out


@contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None) -> Iterator[Client]:
    """A client of the scheduler at ``scheduler``, or of a LocalCluster of ``workers`` process
    workers (default: the usable cores) with one thread each, bound to 127.0.0.1."""
    import logging

    import dask
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError, ValueError) as err:
            raise ConfigError(f"cannot reach the Dask scheduler at {scheduler}: {err}", field="--scheduler") from None
        try:
            yield client
        finally:
            client.close()
        return
    n = workers or len(os.sched_getaffinity(0))
    with (
        dask.config.set(QUIET_WORKERS),
        LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address="127.0.0.1:0",
            env=ONE_THREAD_ENV,
            silence_logs=logging.ERROR,
        ) as cluster,
        Client(cluster) as client,
    ):
        yield client


def submit_tasks(client: Client, fn: Callable[..., Any], items: Iterable[tuple[str, tuple[Any, ...]]]) -> dict[Any, str]:
    """Submit ``fn(*args)`` for every (key, args) now; {future: key}. ``fn`` must be importable
    on the workers (a module-level function)."""
    return {client.submit(fn, *args, key=f"tawe-{key}", pure=False): key for key, args in items}


def task_result(fut: Any) -> tuple[Any, str | None]:
    """(result, None), or (None, error) for a task that failed on the cluster (its worker died
    more often than the scheduler allows, or the scheduler went away)."""
    try:
        return fut.result(), None
    except Exception as err:  # KilledWorker, a lost scheduler connection
        return None, f"{type(err).__name__}: {err}"
    finally:
        fut.release()


def map_tasks(
    client: Client, fn: Callable[..., Any], items: Iterable[tuple[str, tuple[Any, ...]]]
) -> Iterator[tuple[str, Any, str | None]]:
    """Run ``fn(*args)`` for every (key, args) on the cluster; yield (key, result, error) as each
    finishes (:func:`task_result`)."""
    from distributed import as_completed

    futures = submit_tasks(client, fn, items)
    for fut in as_completed(futures):
        yield (futures[fut], *task_result(fut))


def run_tasks(
    fn: Callable[..., Any],
    items: Iterable[tuple[str, tuple[Any, ...]]],
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    in_process: bool = False,
) -> Iterator[tuple[str, Any, str | None]]:
    """:func:`map_tasks` on :func:`dask_client` (a LocalCluster, or ``scheduler``); with
    ``in_process`` the same tasks one after another here (for work smaller than a cluster's start)."""
    if in_process:
        for key, args in items:
            yield key, fn(*args), None
        return
    with dask_client(scheduler, workers) as client:
        yield from map_tasks(client, fn, items)


class StudyStore:
    """A study's files in ``out_dir``: ``NAME.cases/`` (one JSON record per finished case),
    ``NAME.parquet`` and ``NAME.summary.json``."""

    def __init__(self, out_dir: str | Path, name: str) -> None:
        self.dir = Path(out_dir)
        self.name = name
        self.cases_dir = self.dir / f"{name}.cases"
        self.parquet = self.dir / f"{name}.parquet"
        self.summary = self.dir / f"{name}.summary.json"
        self.plot = self.dir / f"{name}.png"
        self.cases_dir.mkdir(parents=True, exist_ok=True)

    def records(self) -> dict[str, dict[str, Any]]:
        """Every recorded case by id (a half-written file from a crash is ignored)."""
        out = {}
        for p in sorted(self.cases_dir.glob("*.json")):
            try:
                rec = json.loads(p.read_text(encoding="utf-8"))
            except (OSError, ValueError):
                continue
            out[rec["case_id"]] = rec
        return out

    def write(self, record: dict[str, Any]) -> None:
        p = self.cases_dir / f"{record['case_id']}.json"
        tmp = p.with_suffix(".tmp")
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump(clean(record), f, allow_nan=False)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)


def flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Scalar leaves of a nested mapping under dotted keys (lists and None-only values skipped)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, f"{key}."))
        elif isinstance(v, bool | int | float | str):
            out[key] = v
    return out


def _row(case: Case, rec: dict[str, Any]) -> dict[str, Any]:
    summary = rec.get("summary") or {}
    return {
        "case_index": case.index,
        "case_id": case.case_id,
        "seed": case.seed,
        "software_version": rec["software_version"],
        "case_wall_time_s": rec["wall_time_s"],
        "worker": rec.get("worker"),
        "error": rec.get("error"),
        **{f"input.{k}": v for k, v in case.inputs.items()},
        **flatten(summary),
        "scenario_json": json.dumps(case.scenario, sort_keys=True),
        "summary_json": json.dumps(summary, sort_keys=True) if rec.get("summary") is not None else None,
    }


def write_parquet(path: Path, rows: list[dict[str, Any]]) -> None:
    """One Parquet file; a column whose values pyarrow cannot type as one kind is stored as JSON."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols = list(dict.fromkeys(k for r in rows for k in r))
    arrays = {}
    for c in cols:
        vals = [r.get(c) for r in rows]
        try:
            arrays[c] = pa.array(vals)
        except (pa.ArrowInvalid, pa.ArrowTypeError):
            arrays[c] = pa.array([None if v is None else json.dumps(v) for v in vals], type=pa.string())
    tmp = path.with_suffix(".parquet.tmp")
    pq.write_table(pa.table(arrays), tmp)
    os.replace(tmp, path)


@dataclass
class StudyResult:
    summary: dict[str, Any]
    rows: list[dict[str, Any]]


def _stats(rows: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    out = {}
    for k in HEADLINE:
        vals = sorted(float(r[k]) for r in rows if isinstance(r.get(k), int | float) and math.isfinite(r[k]))
        if vals:
            out[k] = {"min": vals[0], "median": vals[len(vals) // 2], "max": vals[-1]}
    return out


def run_study(
    spec: StudySpec,
    cases: list[Case],
    out_dir: str | Path,
    *,
    spec_file: str = "",
    scheduler: str | None = None,
    workers: int | None = None,
    progress: Callable[[float, float], None] | None = None,
    on_dashboard: Callable[[str], None] | None = None,
) -> StudyResult:
    """Run the cases not yet recorded in ``out_dir`` and write the study's files."""
    store = StudyStore(out_dir, spec.study.name)
    recorded = store.records()
    wanted = {c.case_id for c in cases}
    skipped = {cid for cid, r in recorded.items() if cid in wanted and r.get("error") is None}
    todo = [c for c in cases if c.case_id not in skipped]
    by_id = {c.case_id: c for c in cases}
    prog = progress or (lambda d, t: None)
    prog(float(len(skipped)), float(len(cases)))
    t0 = time.perf_counter()
    version = software_version()
    info: dict[str, Any] = {"scheduler": scheduler or "local", "workers": None, "dashboard": None}
    if todo:
        with dask_client(scheduler, workers) as client:
            info["workers"] = len(client.scheduler_info().get("workers", {}))
            info["dashboard"] = client.dashboard_link
            if scheduler is None:
                info["scheduler"] = f"local ({client.scheduler_info()['address']})"
            if on_dashboard is not None and info["dashboard"]:
                on_dashboard(info["dashboard"])
            done = len(skipped)
            for cid, res, err in map_tasks(client, run_case, ((c.case_id, (c.scenario,)) for c in todo)):
                rec = res if res is not None else {"summary": None, "error": err, "wall_time_s": None, "worker": None}
                rec.update(case_id=cid, case_index=by_id[cid].index, inputs=by_id[cid].inputs, software_version=version)
                store.write(rec)
                done += 1
                prog(float(done), float(len(cases)))
    recorded = store.records()
    rows = [_row(c, recorded[c.case_id]) for c in cases if c.case_id in recorded]
    write_parquet(store.parquet, rows)
    failed = [r for r in rows if r["error"] is not None]
    summary: dict[str, Any] = {
        "study": spec.study.name,
        "spec_file": spec_file,
        "base": spec.study.base,
        "sampling": spec.study.sampling,
        "axes": list(spec.axes),
        "n_cases": len(cases),
        "n_run": len(todo),
        "n_skipped": len(skipped),
        "n_ok": len(rows) - len(failed),
        "n_failed": len(failed),
        "failed": [{"case_index": r["case_index"], "case_id": r["case_id"], "error": r["error"]} for r in failed],
        "wall_time_s": time.perf_counter() - t0,
        "case_wall_time_s_sum": sum(float(r["case_wall_time_s"] or 0.0) for r in rows if r["case_id"] not in skipped),
        **info,
        "parquet": str(store.parquet),
        "cases_dir": str(store.cases_dir),
        "metrics": _stats(rows),
        "software_version": version,
        "machine": machine_info(),
    }
    return StudyResult(summary, rows)
