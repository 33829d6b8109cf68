"""Valve watchdog after the controller's death, in real time on the host: SIGKILL a real controller process
(real-time clock, udp_multicast) while it drives the valves, and time until the emulator's valves are
neutral. The requirement is 20 ms (the valve unit's watchdog, DBC VALVE_CMD comment).

    python benchmarks/watchdog.py [--trials 40] [--bus udp_multicast:239.74.171.9:43991] [--out FILE.json]

One emulator runs throughout (real time, 1 kHz, SecOC on); its scripted operator toggles ENABLE every second.
Each trial starts a controller, waits until the wire shows it commanding ACTIVE=1 valves, SIGKILLs it and
waits until the emulator reports the watchdog tripped, then starts the next one. Timing is measured from
outside both processes: the kill instant on the host's clock (time.time()), and the emulator's step clock
from the kernel receive timestamps of its JOINT_ENCODERS frames (sent at the start of every 1 ms step); the
ground truth (written by the emulator at exit) says in which step the valves first closed. So
    neutral delay = receive time of that step's encoder frame - kill instant
(the valves are closed for that whole step), and, for reference, the same from the last command the
emulator got. Writes JSON (--out) and a markdown table beside it, and prints the table.
"""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import numpy as np
from _report import write  # benchmarks/, on sys.path as the script's folder

from hil.bench.events import Tap
from hil.bench.tomlio import write_config
from hil.bus import open_bus
from hil.config.controller import ControllerConfig
from hil.config.plant import OperatorEvent, OperatorScript, PlantConfig
from hil.contract import default_contract
from hil.secoc import generate_keys

REQUIREMENT_MS = 20.0


def _wait(cond: Callable[[], bool], timeout: float) -> bool:
    """Poll `cond()` until true or `timeout` s (a condition with a deadline, not a sleep to synchronise)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.002)
    return bool(cond())


def _driving(tap: Tap, since: float) -> bool:
    """A controller commands ACTIVE=1 valves and the emulator reports them following, both after `since`
    (frames of a controller killed before are not taken for the new one's)."""
    cmd = any(w > since and a for w, _, a in tap.valve_cmds[-50:])
    return cmd and any(w > since and a for w, a in tap.plant_active[-5:])


def _neutral_reported(tap: Tap, since: int) -> bool:
    return any(not a for _, a in tap.plant_active[since:])


def configs(work: Path, bus: str, span_s: float) -> tuple[Path, Path]:
    sec = {"mode": "secoc", "key_file": str(generate_keys(work / "keys.toml", [
        n for n, i in default_contract().info.items() if i.secured])), "state_dir": str(work / "state")}  # fmt: skip
    # fixed-base sensing needs no bench-only frames, and a lenient input timeout (100 cycles) lets the
    # controller enable on a loaded host: neither matters to what is measured, the valve unit's watchdog
    ev = [OperatorEvent(t=0.0, enable=False, law="JT", sensing="FIXED_BASE")]
    # ENABLE toggles every second; each low phase also pulses FAULT_RESET, so a controller that faulted
    # on its own (a stall on a loaded host trips the valve watchdog: PLANT_FAULT) gets another chance
    for k in range(int(span_s)):
        ev.append(OperatorEvent(t=float(k) + 0.5, enable=k % 2 == 0, fault_reset=k % 2 == 1))
        if k % 2 == 1:
            ev.append(OperatorEvent(t=float(k) + 0.7, fault_reset=False))
    plant = PlantConfig.model_validate({
        "bus": bus, "operator": OperatorScript(events=tuple(ev)).model_dump(), "security": sec,
        "clock": {"mode": "realtime", "duration": None, "start_timeout": 120.0},
        "sensors": {"bench_frames": False},  # fixed-base sensing: 2 frames a step instead of 8 on the bus
        "truth": {"path": str(work / "truth.npz")}})  # fmt: skip
    ctrl = ControllerConfig.model_validate({
        "daemon": {"bus": bus}, "cycle": {"clock": "realtime", "timeout_factor": 100.0}, "security": sec,
        "telemetry": {"enabled": False}})  # fmt: skip
    write_config(plant, work / "plant.toml")
    write_config(ctrl, work / "controller.toml")
    return work / "plant.toml", work / "controller.toml"


def measure(trials: int, bus: str, work: Path) -> dict[str, Any]:
    plant_toml, ctrl_toml = configs(work, bus, span_s=60.0 + 6.0 * trials)
    tap = Tap("realtime", keep_ticks=True)
    logbus = open_bus(bus)
    notifier = can.Notifier(logbus, [tap], timeout=0.05)
    py = sys.executable
    log = (work / "procs.log").open("w")

    def start_ctrl() -> subprocess.Popen[bytes]:
        return subprocess.Popen([py, "-m", "controller.daemon", "--config", str(ctrl_toml)], stdout=log,
                                stderr=subprocess.STDOUT)  # fmt: skip

    ctrl = start_ctrl()
    started = time.monotonic()
    plant = subprocess.Popen([py, "-m", "plant_emulator.process", "run", "--config", str(plant_toml)],
                             stdout=log, stderr=subprocess.STDOUT)  # fmt: skip
    kills: list[float] = []
    skipped = 0
    stuck: list[dict[str, Any]] = []
    try:
        for k in range(trials):
            if not _wait(lambda: _driving(tap, started), 60.0):  # noqa: B023
                skipped += 1  # reported with what the controller said, then a fresh one
                last = [(s.state, s.faults) for s in tap.statuses if s.wall > started][-1:]
                log.flush()
                tail = (work / "procs.log").read_text(errors="replace").splitlines()[-12:]
                stuck.append({"trial": k, "last_status": last, "log_tail": tail})
                ctrl.send_signal(signal.SIGKILL)
                ctrl.wait(10)
                with tap.lock:
                    tap.generation += 1
                ctrl = start_ctrl()
                started = time.monotonic()
                continue
            t_kill = time.time()
            ctrl.send_signal(signal.SIGKILL)
            ctrl.wait(10)
            kills.append(t_kill)
            n = len(tap.plant_active)
            _wait(lambda: _neutral_reported(tap, n), 5.0)  # noqa: B023
            with tap.lock:
                tap.generation += 1
            ctrl = start_ctrl()
            started = time.monotonic()
            print(f"trial {k + 1}/{trials}", file=sys.stderr, flush=True)
    finally:
        for p in (ctrl, plant):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in (ctrl, plant):
            try:
                p.wait(30)
            except subprocess.TimeoutExpired:
                p.kill()
        notifier.stop()
        logbus.shutdown()
        log.close()
    return analyse(tap, kills, work / "truth.npz") | {"skipped": skipped, "skipped_detail": stuck}


def analyse(tap: Tap, kills: list[float], truth_path: Path) -> dict[str, Any]:
    from plant_emulator.truth import load_truth

    cols, meta = load_truth(truth_path)
    ticks = np.array(tap.ticks)
    active = cols["valves_active"] > 0.5
    n = min(len(ticks), len(active))
    ticks, active = ticks[:n], active[:n]
    cmd_t = np.array([w for w, _, _ in tap.valve_stamps])
    from_kill, from_last_cmd = [], []
    invalid = 0
    for t_kill in kills:
        k0 = int(np.searchsorted(ticks, t_kill))  # the first step that began after the kill
        if k0 == 0 or k0 >= n or not active[k0 - 1]:
            invalid += 1  # the valves were not following the controller when it died: not a trial
            continue
        closed = np.flatnonzero(~active[k0:])
        if not len(closed):
            continue
        k = k0 + int(closed[0])
        from_kill.append(1e3 * (ticks[k] - t_kill))
        before = cmd_t[cmd_t <= t_kill]
        if len(before):
            from_last_cmd.append(1e3 * (ticks[k] - before[-1]))
    fk, fl = np.array(from_kill), np.array(from_last_cmd)
    return {
        "trials": len(kills),
        "measured": len(fk),
        "invalid": invalid,
        "requirement_ms": REQUIREMENT_MS,
        "from_kill_ms": _pct(fk),
        "from_last_command_ms": _pct(fl),
        "within_requirement": int(np.sum(fk <= REQUIREMENT_MS)),
        "plant_overruns": int(meta.get("overruns", 0)),
        "samples_from_kill_ms": fk.round(3).tolist(),
    }


def _pct(x: np.ndarray) -> dict[str, float]:
    if not len(x):
        return {}
    return {f"p{p:g}": float(np.percentile(x, p)) for p in (50, 90, 99)} | {
        "min": float(x.min()), "max": float(x.max())}  # fmt: skip


def markdown(d: dict[str, Any]) -> str:
    fk, fl = d["from_kill_ms"], d["from_last_command_ms"]

    def row(name: str, p: dict[str, float]) -> str:
        return (
            f"| {name} | "
            + " | ".join(f"{p.get(k, float('nan')):.2f}" for k in ("min", "p50", "p90", "p99", "max"))
            + " |"
        )

    return "\n".join([
        f"Valves neutral after SIGKILL of the real-time controller: {d['measured']} of {d['trials']} trials "
        f"measured, {d['within_requirement']} within {d['requirement_ms']:g} ms (emulator overruns: "
        f"{d['plant_overruns']}).",
        "",
        "| ms | min | p50 | p90 | p99 | max |",
        "|---|---:|---:|---:|---:|---:|",
        row("SIGKILL -> valves neutral", fk),
        row("last command -> valves neutral", fl),
    ])  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=40)
    ap.add_argument("--bus", default="udp_multicast:239.74.171.9:43991")
    ap.add_argument("--out", default="results/bench/watchdog.json")
    ap.add_argument("--quick", action="store_true", help="5 trials")
    ap.add_argument("--keep", help="keep the configurations, logs and ground truth in this folder")
    a = ap.parse_args(argv)
    trials = 5 if a.quick else a.trials
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(a.keep) if a.keep else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        d = measure(trials, a.bus, work)
    write(a.out, d, markdown(d))
    return 0 if d["measured"] > 0 else 1


if __name__ == "__main__":
    sys.exit(main())
