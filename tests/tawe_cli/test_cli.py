"""The ``tawe`` command end to end: exit codes, stdout JSON, stderr messages.

Most commands run in the test's process (:func:`tawe`: ``main()`` as the console script calls
it, its stdout and stderr captured): a ``tawe`` process spends ~2 s of CPU importing the lab
and loading numba's kernels before it does anything, and the suite is CPU-bound. What changes
the calling process (the benchmarks pin it to one core, the self-test's emulators run at
SCHED_FIFO) or must be seen from outside (a message and no traceback on a real stderr) runs as
a process of its own (:func:`tawe_process`)."""

from __future__ import annotations

import contextlib
import io
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tawe_cli.main import main

ROOT = Path(__file__).resolve().parents[2]


def tawe(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess[str]:
    """``tawe ARGS`` run by ``main()`` in this process, in ``cwd``; an argparse refusal (its
    SystemExit) is its exit code, as in a process of its own."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.chdir(cwd), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(list(args))
        except SystemExit as stop:
            code = stop.code if isinstance(stop.code, int) else int(stop.code is not None)
    return subprocess.CompletedProcess(["tawe", *args], code, out.getvalue(), err.getvalue())


def tawe_process(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess[str]:
    """``python -m tawe_cli ARGS`` as a process of its own."""
    return subprocess.run([sys.executable, "-m", "tawe_cli", *args], cwd=cwd, capture_output=True, text=True, timeout=600)


SCENARIO = """
[run]
duration_s = 4.0
seed = 7
[subject]
wrist_model = "{model}"
[voluntary]
amplitude_rad = [0.3, 0.15]
freq_hz = [[0.2, 0.3], [0.25]]
[[tremor]]
dof = "wfe"
freq_hz = 5.0
amplitude_nm = 0.2
[controller]
kind = "off"
exo_on_s = 1.0
[noise]
encoder = true
"""


@pytest.mark.parametrize("model", ["frtw", "ellipsoidal"])
def test_sim_writes_summary_and_samples(tmp_path: Path, model: str) -> None:
    sc = tmp_path / "s.toml"
    sc.write_text(SCENARIO.format(model=model), encoding="utf-8")
    out, npz = tmp_path / "o.json", tmp_path / "s.npz"
    r = tawe("sim", str(sc), "--json", str(out), "--samples", str(npz))
    assert r.returncode == 0, r.stderr
    doc = json.loads(out.read_text())
    assert doc == json.loads(r.stdout)
    for key in ("tremor_band_power_rad2", "rms_rad", "max_abs_u_exo_nm", "realtime_factor", "samples"):
        assert key in doc
    assert doc["samples"] == 1000
    assert doc["max_abs_u_exo_nm"] == 0.0
    assert doc["tremor_band_power_rad2"]["wfe"] > 10 * doc["tremor_band_power_rad2"]["rud"]  # tremor only on WFE
    assert doc["max_constraint_residual"] < 1e-8
    arr = np.load(npz)
    assert arr["sim_rho_true_rad"].shape == (1000, 2)
    assert arr["rho_rad"].shape == (1000, 2)  # the WKI's estimate
    lsb = 2 * np.pi / 4096
    np.testing.assert_allclose(arr["encoders_rad"] / lsb, np.round(arr["encoders_rad"] / lsb), atol=1e-6)
    assert np.max(np.abs(arr["encoders_rad"] - arr["sim_q_exo_rad"])) < 6 * lsb
    # same seed, same result
    r2 = tawe("sim", str(sc))
    d2 = json.loads(r2.stdout)
    assert d2["tremor_band_power_rad2"] == doc["tremor_band_power_rad2"]


def test_bad_input_gives_a_message_not_a_traceback(tmp_path: Path) -> None:
    sc = tmp_path / "typo.toml"
    sc.write_text("[run]\nduraton_s = 3\n", encoding="utf-8")
    r = tawe_process("sim", str(sc))
    assert r.returncode == 2
    assert "run.duraton_s: unknown key" in r.stderr
    assert "Traceback" not in r.stderr
    far = tmp_path / "far.toml"
    far.write_text("[subject]\nd_a1_m = [0.0, 0.45, 0.0]\n", encoding="utf-8")
    r = tawe("sim", str(far))
    assert r.returncode == 2 and "cannot close the chain" in r.stderr and "rho_wfe" in r.stderr
    assert "Traceback" not in r.stderr
    ctl = tmp_path / "ctl.toml"
    ctl.write_text('[controller]\nkind = "mpc"\n', encoding="utf-8")
    r = tawe("sim", str(ctl))
    assert r.returncode == 2 and "controller.kind" in r.stderr
    lim = tmp_path / "limits.toml"  # TOML has nan and inf literals
    lim.write_text("[safety]\nstale_frame_cycles = nan\nheartbeat_timeout_s = inf\noverrun_limit = 2.5\n", encoding="utf-8")
    r = tawe("sim", str(lim))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    for key in ("safety.stale_frame_cycles", "safety.heartbeat_timeout_s", "safety.overrun_limit"):
        assert key in r.stderr, r.stderr


def test_unavailable_commands_exit_non_zero() -> None:
    for args in (
        ("serve", "--hardware", "/dev/ttyUSB0"), ("devices", "scan"), ("experiment", "nope"), ("bench", "nope"),
    ):  # fmt: skip
        r = (tawe_process if args[0] == "serve" else tawe)(*args)  # the service installs signal handlers
        assert r.returncode == 2, args
        assert r.stdout == ""
        assert r.stderr.strip()


@pytest.mark.parametrize(
    "args",
    [
        ("experiment", "arm4d", "--variant", "wide_band"),
        ("experiment", "robustness", "--variant", "narrow"),
        ("experiment", "arm4d", "--workers", "2"),
        ("experiment", "robustness", "--workers", "0"),
        ("experiment", "tawe-control", "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"),
        ("study", "any.toml", "--workers", "0"),
        ("study", "any.toml", "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"),
    ],
)
def test_options_are_checked_before_anything_runs(args: tuple[str, ...], capsys: pytest.CaptureFixture[str]) -> None:
    """In this process (a `tawe experiment` process imports every study first): exit 2, nothing
    on stdout, the option named on stderr."""
    from tawe_cli.main import main

    assert main(list(args)) == 2
    out = capsys.readouterr()
    assert out.out == "" and ("--workers" in out.err or "variant" in out.err)


@pytest.mark.slow
def test_workspace_quick(tmp_path: Path) -> None:
    out = tmp_path / "w.json"
    r = tawe("experiment", "workspace", "--quick", "--json", str(out), "--out-dir", str(tmp_path))
    assert r.returncode == 0, r.stderr
    doc = json.loads(out.read_text())
    cfgs = {(c["model"], tuple(c["offsets_m"])): c for c in doc["configs"]}
    assert set(cfgs) == {(m, o) for m in ("frtw", "fwtr") for o in ((0.0, 0.0), (0.03, 0.01))}
    for c in doc["configs"]:
        assert set(c) >= {"model", "offsets_m", "fraction_ratio_above_0_5_in_envelope", "min_abs_eig1_in_envelope"}
    assert cfgs[("frtw", (0.03, 0.01))]["fraction_ratio_above_0_5_in_envelope"] >= 0.95
    assert cfgs[("fwtr", (0.03, 0.01))]["fraction_ratio_above_0_5_in_envelope"] >= 0.95
    assert cfgs[("frtw", (0.0, 0.0))]["min_ratio_in_envelope"] < 0.25
    for p in doc["plots"]:
        assert Path(p).stat().st_size > 10_000


@pytest.mark.slow
def test_crosscheck_quick(tmp_path: Path) -> None:
    r = tawe("experiment", "crosscheck", "--quick", "--out-dir", str(tmp_path))
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert max(doc["max_abs_diff_deg"].values()) < 0.05
    assert max(doc["tracking_rms_deg_constrained"].values()) < 2.0


def test_base_excitation_moves_the_wrist(tmp_path: Path) -> None:
    base = "[run]\nduration_s = 3.0\n[voluntary]\namplitude_rad = [0.0, 0.0]\n[controller]\nexo_on_s = 0.5\n"
    still = tmp_path / "still.toml"
    still.write_text(base, encoding="utf-8")
    shaken = tmp_path / "shaken.toml"
    shaken.write_text(base + "[base_excitation]\namplitude_m_s2 = [0.0, 0.0, 5.0]\nfreq_hz = [6.0]\n", encoding="utf-8")
    p_still = json.loads(tawe("sim", str(still)).stdout)["tremor_band_power_rad2"]["wfe"]
    p_shaken = json.loads(tawe("sim", str(shaken)).stdout)["tremor_band_power_rad2"]["wfe"]
    assert p_shaken > 100 * max(p_still, 1e-14)


@pytest.mark.slow
def test_wki_experiments_quick(tmp_path: Path) -> None:
    r = tawe("experiment", "wki-classify", "--quick", "--out-dir", str(tmp_path))
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert set(doc["c_xi"]) == {"frtw", "fwtr", "wrwr"}
    for m in ("frtw", "fwtr", "wrwr"):
        assert set(doc[f"errors_{m}"]) == {"err_xi_a1", "err_d_a1_m", "err_d_a2_m"}
        assert doc[f"errors_{m}"]["err_d_a1_m"] < 1e-3  # translation identified within 1 mm
    r = tawe("experiment", "wki-wkmt", "--quick", "--out-dir", str(tmp_path))
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["rate_hz"] == 200.0 and doc["max_err_mm_after_warmup"] < 10.0


@pytest.mark.slow
def test_vme_synth_quick(tmp_path: Path) -> None:
    r = tawe("experiment", "vme-synth", "--quick", "--out-dir", str(tmp_path))
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    for key in ("median_ie2", "median_ide2", "median_delay_ms"):
        assert set(doc[key]) == {"raw", "iir", "bmflc", "svr"}
    assert isinstance(doc["svr_wins_vs_bmflc"], int)
    # the shipped estimators beat the causal low-pass on both error and delay
    for k in ("bmflc", "svr"):
        assert doc["median_ie2"][k] < 0.5 * doc["median_ie2"]["iir"]
        assert doc["median_delay_ms"][k] <= 20.0 < doc["median_delay_ms"]["iir"]


@pytest.mark.slow
def test_arm4d_quick(tmp_path: Path) -> None:
    r = tawe("experiment", "arm4d", "--quick", "--out-dir", str(tmp_path))
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["p_ma2_rel_err_final"] < 0.2  # body 2's mass offset identified within 20 % in 40 s
    assert len(doc["c_mo_err_final"]) == 3
    for name in ("pd", "smc", "iorac"):
        assert set(doc[name]) == {"tracking_rms_rad", "u_fb_total_variation", "u_fb_rms"}
        assert max(doc[name]["tracking_rms_rad"]) < 0.05  # no divergence under disturbance
    assert sum(doc["smc"]["u_fb_total_variation"]) > sum(doc["pd"]["u_fb_total_variation"])  # SMC chatters most


def test_sim_with_a_controller_reports_the_exo_off_baseline(tmp_path: Path) -> None:
    sc = tmp_path / "active.toml"
    sc.write_text(
        SCENARIO.format(model="frtw")
        .replace('kind = "off"', 'kind = "iorac"\nactive = true')
        .replace("duration_s = 4.0", "duration_s = 12.0"),
        encoding="utf-8",
    )
    png = tmp_path / "run.png"
    r = tawe("sim", str(sc), "--plot", str(png))
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["analysis_window_s"] == [3.0, 12.0]  # exo_on_s + 2 s to the end
    red = doc["tremor_power_reduction"]
    base = doc["baseline_tremor_band_power_rad2"]
    for d in ("wfe", "rud"):
        assert red[d] == pytest.approx(1.0 - doc["tremor_band_power_rad2"][d] / base[d])
    assert red["wfe"] > 0.8  # the 5 Hz WFE tremor is suppressed
    assert max(doc["voluntary_tracking_rms_rad"].values()) < np.radians(2.0)
    assert 0.0 < doc["max_abs_u_exo_nm"] <= 2.0
    assert doc["trips"] == [] and doc["final_engine_state"] == "running"
    assert png.stat().st_size > 20_000 and doc["plot_file"] == str(png)


def test_study_equals_tawe_sim_of_its_case_exactly(tmp_path: Path) -> None:
    """`tawe study` on a scenario file: the case's every metric equals `tawe sim` of that
    scenario (bar the wall-clock keys); files, JSON keys and the exit code. (Many cases, resume,
    failures: tests/tawe_lab/test_study.py.)"""
    active = SCENARIO.format(model="frtw").replace('kind = "off"', 'kind = "iorac"\nactive = true')
    (tmp_path / "active.toml").write_text(active, encoding="utf-8")
    spec = tmp_path / "seeds.toml"
    spec.write_text('[study]\nname = "seeds"\nbase = "active.toml"\n[axes]\n"run.seed" = [8]\n', encoding="utf-8")
    r = tawe("study", str(spec), "--workers", "1", "--out", str(tmp_path / "out"))
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert (doc["n_cases"], doc["n_ok"], doc["n_failed"], doc["workers"]) == (1, 1, 0, 1)
    assert set(doc) >= {
        "study",
        "axes",
        "n_run",
        "n_skipped",
        "failed",
        "wall_time_s",
        "scheduler",
        "dashboard",
        "parquet",
        "plot",
        "metrics",
        "machine",
    }
    assert Path(doc["plot"]).stat().st_size > 20_000
    assert json.loads((tmp_path / "out" / "seeds.summary.json").read_text())["n_ok"] == 1
    import pyarrow.parquet as pq

    (row,) = pq.read_table(doc["parquet"]).to_pylist()
    one = tmp_path / "seed8.toml"
    one.write_text(active.replace("seed = 7", "seed = 8"), encoding="utf-8")
    sim = tawe("sim", str(one))
    assert sim.returncode == 0, sim.stderr
    timing = ("cycle_us_p50", "cycle_us_p99", "realtime_factor", "wall_time_s")
    want = {k: v for k, v in json.loads(sim.stdout).items() if k not in timing}
    got = {k: v for k, v in json.loads(row["summary_json"]).items() if k not in timing}
    assert got == want and row["seed"] == 8


def test_bench_options_are_checked() -> None:
    r = tawe_process("bench", "sim", "--seconds", "3")
    assert r.returncode == 2 and "--seconds applies to `tawe bench rt` only" in r.stderr
    r = tawe_process("bench", "loop", "--load", "2")
    assert r.returncode == 2 and "--load applies to `tawe bench rt` and `tawe bench estop` only" in r.stderr
    r = tawe_process("devices", "selftest", "--emulate", "--load", "65")
    assert r.returncode == 2 and "--load must be 0..64 processes" in r.stderr
    for bad in ("-1", "65"):
        r = tawe_process("bench", "rt", "--load", bad)
        assert r.returncode == 2 and "--load must be 0..64 processes" in r.stderr and r.stdout == ""


def test_bench_loop_quick_keys(tmp_path: Path) -> None:
    r = tawe_process("bench", "loop", "--quick")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["default_config"] == "wki_every_4th_cycle"
    for c in doc["configs"].values():
        assert c["trips"] == 0 and c["realtime_factor"] > 0 and max(c["wki_rho_error_rms_rad"]) < 0.01
        assert c["cycle_us_p50"] <= c["cycle_us_p99"] <= c["cycle_us_max"]


@pytest.mark.realtime
def test_protocol_blocks_quick_drives_the_service_over_rest(tmp_path: Path) -> None:
    """The example protocol: `tawe serve` in its own process, one run of each kind over REST
    (--quick; the full design is five blocks)."""
    r = tawe_process("experiment", "protocol-blocks", "--quick", "--out-dir", str(tmp_path))
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["complete"] is True and doc["safety"]["overrun_limit"] == 25  # SHARED_HOST_SAFETY
    # ... recorded as the subject's limits version, which every block ran with
    assert doc["safety_limits"]["version"] == 1 and doc["safety_limits"]["limits"]["overrun_limit"] == 25
    kinds = [b["kind"] for b in doc["blocks"]]
    assert kinds == ["off", "passive", "active"]
    assert doc["blocks"][0]["state"] == "stopped" and doc["blocks"][0]["max_abs_u_exo_nm"] == 0.0
    for b in doc["blocks"][1:]:
        assert b["state"] == "completed" and b["samples"] > 0
        # about 3 s analysed per quick block: passive ~0.9, active lower (the BMFLC still converging)
        assert min(b["reduction_vs_off"]) > (0.8 if b["kind"] == "passive" else 0.5)
    assert (tmp_path / "summary.md").read_text().startswith("| block | kind |")


@pytest.mark.realtime
def test_devices_selftest_quick_against_the_emulators(tmp_path: Path) -> None:
    """Every fault detected and the sensor stream clean, strictly. Bus cycles: the emulated bus
    runs over ptys, whose bytes reach the other side through a kernel worker thread under the
    default scheduler. The reader used to spin for 2 ms of each reply and so held the very core
    that worker had been woken on: beside the CPU-bound passes, cycles timed out (1 and 25 of
    1000 seen) and a request that timed out was answered after a fault had been injected, taking
    the fault (`dxl_dropped_status` not detected, once in CI). Now the reader blocks and the
    selftest drains the bus before each fault (tawe_lab/selftest.py ``_quiesce``); what is left is
    the VM itself stalling a process past the 3.4 ms packet timeout (docs/hardware.md). So: a run
    that crashed or whose only problem is failed bus cycles runs once more, and then at most 1 %
    of its cycles may have failed (the CLI's own verdict stays strict: any failure fails it)."""
    out = tmp_path / "st.json"

    def attempt() -> tuple[subprocess.CompletedProcess[str], dict[str, Any] | None]:
        out.unlink(missing_ok=True)
        r = tawe_process("devices", "selftest", "--emulate", "--quick", "--json", str(out))
        return r, (json.loads(out.read_text()) if out.exists() else None)

    def bus_only(d: dict[str, Any]) -> bool:
        return all(p.endswith("servo bus cycles failed") for p in d["problems"])

    r, doc = attempt()
    if r.returncode != 0 and (doc is None or bus_only(doc)):
        r, doc = attempt()
    assert doc is not None, r.stderr
    assert r.returncode == 0 or (bus_only(doc) and doc["dxl_failures"] <= 0.01 * doc["dxl_cycles"]), r.stderr
    kinds = {f["kind"]: f["detected"] for f in doc["faults"]}
    assert set(kinds) == {
        "dxl_dropped_status", "dxl_corrupt_status", "dxl_delayed_status", "dxl_overload", "dxl_bus_watchdog",
        "dxl_disconnect", "sensor_dropped_frames", "sensor_corrupt_frame", "sensor_garbage", "sensor_disconnect",
    }  # fmt: skip
    assert all(kinds.values()) and doc["faults_all_detected"] and doc["faults_injected"]
    assert doc["sensor_frames_dropped"] == 0 and doc["sensor_crc_errors"] == 0
    assert abs(doc["sensor_frames"] - doc["sensor_frames_expected"]) <= 0.01 * doc["sensor_frames_expected"]
    assert doc["servos"] == {"1": "XM430-W350", "2": "XM430-W350"}
    assert 0 < doc["dxl_cycle_us_p50"] <= doc["dxl_cycle_us_p99"] <= doc["dxl_cycle_us_max"]


def test_devices_scan_on_a_missing_port_is_a_clear_error() -> None:
    r = tawe("devices", "scan", "--port", "/dev/nonexistent-tawe")
    assert r.returncode == 2 and "cannot open /dev/nonexistent-tawe" in r.stderr and r.stdout == ""
