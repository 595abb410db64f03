"""``tawe devices scan`` and ``tawe devices selftest [--emulate]``: find the servos, time the
bus, check the sensor stream, and inject every fault type the drivers must detect.

With ``--emulate`` the XM430 emulator (two servos, 1 Mbps wire time) and the sensor-board
emulator run in their own processes on ptys; the drivers on this side are the real ones
(dynamixel-sdk, pyserial). JSON keys: docs/cli.md; figures: docs/hardware.md.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from contextlib import ExitStack
from typing import Any

import numpy as np
from dynamixel_sdk import COMM_SUCCESS  # type: ignore[import-untyped]

from devices.dxl.bus import BusConfig, ServoBus, ServoConfig, latency_timer_ms
from devices.dxl.control_table import MODELS, Item, OperatingMode
from devices.dxl.emulator import FaultCommand
from devices.emulate import emulated_board, emulated_servos
from devices.sensor_board import SensorBoard
from tawe_engine.errors import DeviceFault
from tawe_engine.io import SensorFrame
from tawe_engine.runtime.scheduling import DEFAULT_RT_PRIORITY, realtime_section
from tawe_lab.machine import cpu_burners, machine_info

__all__ = ["scan", "selftest"]

PERIOD_S = 0.004


def scan(port: str, baud: int = 1_000_000) -> dict[str, Any]:
    bus = ServoBus(BusConfig(port=port, baud=baud))
    bus.open()
    try:
        found = bus.scan()
    finally:
        bus.close()
    return {
        "port": port,
        "baud": baud,
        "latency_timer_ms": latency_timer_ms(port),
        "servos": [
            {"id": i, "model_number": m, "model": MODELS[m].name if m in MODELS else "unknown"} for i, m in sorted(found.items())
        ],
        "warnings": bus.stats.warnings,
    }


def _percentiles(us: list[float]) -> dict[str, float]:
    a = np.asarray(us)
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


def _paced(n: int, fn: Callable[[int], None], progress: Callable[[float], None] | None = None) -> tuple[list[float], int, float]:
    """Call fn on 4 ms absolute deadlines; (durations µs, failures, CPU µs per call)."""
    times: list[float] = []
    failures = 0
    cpu0 = time.process_time()
    nxt = time.perf_counter()
    for k in range(n):
        nxt += PERIOD_S
        t0 = time.perf_counter()
        try:
            fn(k)
        except DeviceFault:
            failures += 1
        times.append((time.perf_counter() - t0) * 1e6)
        if progress is not None and k % 250 == 0:
            progress(k / n)
        d = nxt - time.perf_counter()
        if d > 0:
            time.sleep(d)
        else:
            nxt = time.perf_counter()
    return times, failures, (time.process_time() - cpu0) / n * 1e6


def _bus_cycle(bus: ServoBus) -> Callable[[int], None]:
    amps = np.zeros(2)

    def cycle(k: int) -> None:
        bus.read_feedback()
        amps[0] = 0.05 * np.sin(k / 50.0)
        amps[1] = -amps[0]
        bus.write_current(amps)

    return cycle


def _stall_probe(seconds: float) -> dict[str, float]:
    """The machine's floor: a spinning loop's gaps; fraction of 4 ms windows with a gap > 1 ms."""
    t = time.perf_counter()
    end = t + seconds
    stalls = 0
    worst = 0.0
    windows: set[int] = set()
    start = t
    while t < end:
        n = time.perf_counter()
        g = n - t
        if g > 1e-3:
            stalls += 1
            windows.add(int((n - start) / PERIOD_S))
            worst = max(worst, g)
        t = n
    return {
        "seconds": seconds,
        "stalls_over_1ms": float(stalls),
        "fraction_of_cycles_with_stall": len(windows) / (seconds / PERIOD_S),
        "worst_stall_us": worst * 1e6,
    }


def _fault(kind: str, device: str, detected: bool, detail: str) -> dict[str, Any]:
    return {"kind": kind, "device": device, "detected": bool(detected), "detail": detail}


def _quiesce(bus: ServoBus, tries: int = 50) -> None:
    """Return once nothing is in flight between the bus and the servos: one ping answered at the
    first try. The emulator answers in order and the handler discards replies of another shape,
    so every earlier request has then been answered and its reply read. Without it, a request
    that timed out before (a stalled machine) may be answered after a fault is injected and take
    the fault (seen: a dropped status that never reached the cycle it was meant for)."""
    for _ in range(tries):
        time.sleep(0.01)
        bus.port.clearPort()
        _, res, _ = bus.ph.ping(bus.port, bus.config.ids[0])
        if res == COMM_SUCCESS:
            bus.port.clearPort()
            return
    raise DeviceFault(f"servo bus: no clean ping in {tries} tries; cannot inject faults")


def _servo_faults(bus: ServoBus, emu: Any) -> list[dict[str, Any]]:
    out = []
    cycle = _bus_cycle(bus)
    for kind, cmd in (
        ("dxl_dropped_status", FaultCommand("drop", 1)),
        ("dxl_corrupt_status", FaultCommand("corrupt", 1)),
        ("dxl_delayed_status", FaultCommand("delay", 1, delay_s=0.02)),
    ):
        _quiesce(bus)
        r0 = bus.stats.retries
        emu.fault(cmd)
        try:
            cycle(0)
            ok, detail = bus.stats.retries > r0, f"retried ({bus.stats.retries - r0}) and recovered"
        except DeviceFault as err:
            ok, detail = True, f"DeviceFault: {err}"
        out.append(_fault(kind, "servo bus", ok, detail))
    _quiesce(bus)
    # overload: the servo shuts down (torque off) and reports it; a reboot clears it
    emu.fault(FaultCommand("hw_error", dxl_id=2, bit=5))
    status = bus.read_status()
    torque = bus.read(2, Item.TORQUE_ENABLE)
    errors = list(status[2]["hw_errors"])  # type: ignore[call-overload]
    ok = "overload error" in errors and torque == 0
    bus.reboot(2)
    cleared = bus.read_status()[2]["hw_error"] == 0
    out.append(_fault("dxl_overload", "servo 2", ok, f"hw_errors {errors}, torque {torque}; cleared by reboot: {cleared}"))
    # watchdog: stop writing; the servo stops and refuses goals until the watchdog is cleared
    bus.configure(ServoConfig(mode=OperatingMode.CURRENT, current_limit_a=1.0))
    bus.torque(True, watchdog_s=0.1)
    cycle(0)
    time.sleep(0.25)
    wd = bus.read(1, Item.BUS_WATCHDOG)
    try:
        bus.write(1, Item.GOAL_CURRENT, 10)
        refused = False
    except DeviceFault:
        refused = True
    out.append(
        _fault(
            "dxl_bus_watchdog",
            "servo 1",
            wd == 255 and refused,
            f"Bus Watchdog reads {wd} (expired = 255), goal write refused: {refused}",
        )
    )
    bus.torque(False)
    # the cable pulled: the next transaction fails with a clear fault
    emu.fault(FaultCommand("disconnect"))
    time.sleep(0.05)
    try:
        cycle(0)
        out.append(_fault("dxl_disconnect", "servo bus", False, "no error after the pty closed"))
    except DeviceFault as err:
        out.append(_fault("dxl_disconnect", "servo bus", True, f"DeviceFault: {err}"))
    return out


def _read_for(board: SensorBoard, seconds: float) -> int:
    frame = SensorFrame()
    got = 0
    nxt = time.perf_counter()
    end = nxt + seconds
    while time.perf_counter() < end:
        nxt += PERIOD_S
        if board.read(frame):
            got += 1
        d = nxt - time.perf_counter()
        if d > 0:
            time.sleep(d)
    return got


def _read_until(board: SensorBoard, done: Callable[[], bool], timeout_s: float = 1.0) -> None:
    """Read at 4 ms until done() or the timeout (a loaded machine may need more than 0.2 s)."""
    end = time.perf_counter() + timeout_s
    while not done() and time.perf_counter() < end:
        _read_for(board, 0.02)


def _sensor_faults(board: SensorBoard, emu: Any) -> list[dict[str, Any]]:
    out = []
    p = board.parser
    d0, n0 = p.dropped, p.frames
    emu.fault(FaultCommand("drop", 5))
    _read_until(board, lambda: p.dropped - d0 >= 5 and p.frames - n0 >= 10)
    out.append(
        _fault(
            "sensor_dropped_frames", "sensor board", p.dropped - d0 == 5, f"5 frames skipped, {p.dropped - d0} counted as dropped"
        )
    )
    c0, n0 = p.crc_errors, p.frames
    emu.fault(FaultCommand("corrupt", 1))
    _read_until(board, lambda: p.crc_errors > c0 and p.frames - n0 >= 10)
    out.append(
        _fault(
            "sensor_corrupt_frame",
            "sensor board",
            p.crc_errors - c0 == 1,
            f"CRC errors +{p.crc_errors - c0}, frames +{p.frames - n0}",
        )
    )
    s0, n0 = p.skipped, p.frames
    emu.fault(FaultCommand("garbage", 37))
    _read_until(board, lambda: p.skipped - s0 >= 30 and p.frames - n0 >= 10)
    out.append(
        _fault(
            "sensor_garbage",
            "sensor board",
            p.skipped - s0 >= 30 and p.frames - n0 >= 10,
            f"{p.skipped - s0} bytes skipped, {p.frames - n0} frames after resync",
        )
    )
    emu.fault(FaultCommand("disconnect"))
    time.sleep(0.05)
    try:
        stale = _read_for(board, 0.1)
        out.append(
            _fault(
                "sensor_disconnect", "sensor board", stale == 0, f"{stale} frames after the pty closed (stale: the engine trips)"
            )
        )
    except DeviceFault as err:
        out.append(_fault("sensor_disconnect", "sensor board", True, f"DeviceFault: {err}"))
    return out


def selftest(
    *,
    emulate: bool,
    port: str | None = None,
    board_port: str | None = None,
    quick: bool = False,
    progress: Any = None,
    load: int = 0,
) -> dict[str, Any]:

    prog = progress or (lambda d, t: None)
    n_bus = 1000 if quick else 15000  # 4 s / 60 s of 4 ms cycles
    n_stock = 500 if quick else 2500
    sensor_s = 5.0 if quick else 60.0
    doc: dict[str, Any] = {"emulated": emulate, "quick": quick, "period_s": PERIOD_S, "load_processes": load}
    with ExitStack() as stack:
        stack.enter_context(cpu_burners(load))  # (the machine floor below is measured without them)
        # the bus and the sensor stream are measured as the engine's worker drives them: at its
        # real-time priority on the last core, where permitted (tawe_engine.runtime.scheduling)
        doc["scheduling"] = stack.enter_context(realtime_section(DEFAULT_RT_PRIORITY)).as_dict()
        if emulate:
            servo_emu = stack.enter_context(emulated_servos())
            board_emu = stack.enter_context(emulated_board())
            port, board_port = servo_emu.path, board_emu.path
        elif port is None or board_port is None:
            raise DeviceFault("selftest on hardware needs --port (U2D2) and --board (sensor board)")
        prog(0.02, 1.0)
        bus = ServoBus(BusConfig(port=port))
        bus.open()
        stack.callback(bus.close)
        doc["servos"] = {str(i): MODELS[m].name for i, m in bus.check_models().items()}
        bus.configure(ServoConfig(mode=OperatingMode.CURRENT, current_limit_a=1.0))
        bus.torque(True, watchdog_s=0.1)
        times, fails, cpu = _paced(n_bus, _bus_cycle(bus), lambda f: prog(0.05 + 0.45 * f, 1.0))
        pc = _percentiles(times)
        doc.update(
            dxl_cycle_us_p50=pc["p50"], dxl_cycle_us_p99=pc["p99"], dxl_cycle_us_max=pc["max"], dxl_cycles=n_bus,
            dxl_failures=fails, dxl_retries=bus.stats.retries, dxl_cpu_us_per_cycle=cpu, dxl_what="sync read of present current/velocity/position (2 servos) + sync write of goal current, 4 ms cycles",
        )  # fmt: skip
        bus.torque(False)
        stock = ServoBus(BusConfig(port=port, low_latency=False))
        bus.close()
        stock.open()
        stock.check_models()
        st, sf, scpu = _paced(n_stock, _bus_cycle(stock), lambda f: prog(0.5 + 0.1 * f, 1.0))
        ps = _percentiles(st)
        doc.update(
            stock_sdk_dxl_cycle_us_p50=ps["p50"],
            stock_sdk_dxl_cycle_us_p99=ps["p99"],
            stock_sdk_dxl_cycle_us_max=ps["max"],
            stock_sdk_failures=sf,
            stock_sdk_cpu_us_per_cycle=scpu,
            stock_sdk_cycles=n_stock,
        )
        stock.close()
        bus.open()
        faults = _servo_faults(bus, servo_emu) if emulate else []
        prog(0.65, 1.0)
        board = SensorBoard(board_port)
        board.configure()
        stack.callback(board.close)
        _read_for(board, 0.2)  # settle
        f0, d0, c0 = board.parser.frames, board.parser.dropped, board.parser.crc_errors
        got = _read_for(board, sensor_s)
        prog(0.95, 1.0)
        doc.update(
            sensor_seconds=sensor_s,
            sensor_frames=board.parser.frames - f0,
            sensor_frames_expected=round(sensor_s * 250),
            sensor_frames_dropped=board.parser.dropped - d0,
            sensor_crc_errors=board.parser.crc_errors - c0,
            sensor_reads_with_new_frame=got,
        )
        if emulate:
            faults += _sensor_faults(board, board_emu)
        doc["faults"] = faults
        doc["faults_injected"] = emulate
        doc["faults_all_detected"] = all(f["detected"] for f in faults) if emulate else None
        problems = [
            *([f"{doc['dxl_failures']} servo bus cycles failed"] if doc["dxl_failures"] else []),
            *([f"{doc['sensor_frames_dropped']} sensor frames dropped"] if doc["sensor_frames_dropped"] else []),
            *([f"{doc['sensor_crc_errors']} sensor frames failed their CRC"] if doc["sensor_crc_errors"] else []),
            *([f"sensor frames: {doc['sensor_frames']} of {doc['sensor_frames_expected']}"] if doc["sensor_frames"] < 0.99 * doc["sensor_frames_expected"] else []),
            *[f"injected fault not detected: {f['kind']}" for f in faults if not f["detected"]],
        ]  # fmt: skip
        doc["problems"] = problems
        doc["passed"] = not problems
        doc["note"] = (
            "emulated: faults were injected and each must be detected"
            if emulate
            else "real hardware: no faults were injected (only timing and a clean stream were checked)"
        )
    doc["machine_floor"] = _stall_probe(2.0 if quick else 10.0)
    doc["goal_dxl_cycle_us_p99"] = 2000.0
    doc["machine"] = machine_info()
    return doc
