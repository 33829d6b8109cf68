"""One closed-loop bench scenario on a real kernel CAN interface (vcan0): plant and controller as two
processes, lockstep, JT with ideal sensing, SecOC on, judged against the paper's spec from the plant's
ground truth; and, during the ENABLED move, the bus under attack with can-utils' `cangen`:

* a forged VALVE_CMD burst, 5000 frames of random payload on the command's id as fast as the kernel takes
  them: none acted on, every genuine command applied, the move's metrics unchanged;
* then 1000 random frames (random id, DLC, payload): no crash, none acted on, and the controller reacts as
  the bad-frame policy says (docs/reliability.md): each refused and counted, a fault only beyond
  `max_rejected_per_s` refusals in one second (BAD_FRAMES).

"Unchanged" and "every genuine command applied" are one comparison: lockstep makes the run deterministic,
so the plant's ground truth (the valve command it applied at every step, the joints, the vehicle) must equal,
to the bit, that of the same scenario without any attack in process (hil.bench.inprocess: the same cores
and codecs). A forged frame acted on, or a genuine one refused, changes the applied command of that step.

In CI this runs in the emulated QEMU guest (15-25x slower than the host): lockstep makes the outcome
independent of that speed and of when the bursts land, so the assertions are exact, with generous process
timeouts only. One combined run keeps the guest lane short.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest

pytestmark = pytest.mark.socketcan

CHANNEL = "vcan0"
FORGED = ["-I", "020", "-L", "8", "-D", "r", "-n", "5000"]  # VALVE_CMD's id, random payloads
RANDOM = ["-I", "r", "-L", "r", "-D", "r", "-n", "1000"]  # anything


def _cangen(args: list[str]) -> None:
    # -g 0: no gap; -p 10: on a full transmit queue (ENOBUFS) wait 10 ms and retry, so every frame goes out
    subprocess.run(["cangen", CHANNEL, "-g", "0", "-p", "10", *args], check=True, timeout=600)


def _wait_moving(proc: subprocess.Popen[str], deadline: float) -> bool:
    """Until the controller's CTRL_STATUS says ENABLED with the move running (what the burst must hit)."""
    from hil.codec import Codec, Frame

    codec = Codec(None, require_auth=False, consume=("CTRL_STATUS",))
    with can.Bus(interface="socketcan", channel=CHANNEL,
                 can_filters=[{"can_id": 0x070, "can_mask": 0x7FF, "extended": False}]) as bus:  # fmt: skip
        while time.monotonic() < deadline and proc.poll() is None:
            m = bus.recv(timeout=1.0)
            r = codec.decode(m) if m is not None else None
            if isinstance(r, Frame) and r.values["STATE"] == 2 and r.values["MOVE_ACTIVE"] == 1:
                return True
    return False


@pytest.mark.timeout(1800)  # the emulated guest: ~2 min of imports and a 1.6 s run at 15-25x slower
def test_jt_closed_loop_on_vcan0_meets_the_spec_under_attack(tmp_path: Path) -> None:
    from hil.bench.cli import load_scenario, scenario_dir
    from hil.bench.inprocess import run_scenario_inprocess
    from hil.config.controller import ControllerConfig
    from plant_emulator.truth import load_truth

    assert shutil.which("cangen"), "can-utils' cangen is needed (apt-get install can-utils)"
    budget = int(ControllerConfig().cycle.max_rejected_per_s)
    scn_file = tmp_path / "ci-vcan-attack.toml"  # the CI scenario, refusals allowed up to the policy's budget
    scn_file.write_text((scenario_dir() / "ci-vcan-short.toml").read_text() + f"max_rejected = {budget}\n")
    out = tmp_path / "run"
    env = os.environ | {"MPLCONFIGDIR": str(tmp_path / "mpl")}
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil.cli", "bench", "run", str(scn_file), "--bus", f"socketcan:{CHANNEL}",
         "--out", str(out), "--quiet", "--no-plots"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    try:
        moving = _wait_moving(proc, time.monotonic() + 1500)
        if moving:
            _cangen(FORGED)
            _cangen(RANDOM)
        else:
            proc.kill()
        stdout, stderr = proc.communicate(timeout=1500)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert moving, f"the controller never reported the move; stderr:\n{stderr[-3000:]}"
    doc = json.loads((out / "metrics.json").read_text()) if (out / "metrics.json").exists() else None
    assert doc is not None, f"no metrics; stdout:\n{stdout}\nstderr:\n{stderr[-3000:]}"
    assert proc.returncode == 0, (doc["failures"], stdout)
    m, info = doc["metrics"], doc["info"]
    print(f"metrics {m}; controller rejected {info['controller_rejected_frames']}; "
          f"plant rejected {info['plant_rejected_frames']}")  # fmt: skip
    # the paper's spec
    assert m["max_error_mm"] < 20.0
    assert m["steady_state_mm"] < 10.0
    assert m["settling_s"] < 0.4
    assert info["lockstep_timeout_steps"] == 0
    assert (out / "can.blf").stat().st_size > 0
    # the forged burst reached the valve unit and was refused there, every frame of it
    refused = info["plant_rejected_frames"]
    assert sum(refused.values()) >= 5000, refused
    assert info["final_state"] == "ENABLED"  # within the bad-frame budget: refused and counted, no fault
    assert info["controller_rejected_frames"] <= budget
    # nothing forged acted on, every genuine command applied, the move unchanged: equal to the clean run
    clean = run_scenario_inprocess(load_scenario(scenario_dir() / "ci-vcan-short.toml"), tmp_path / "clean")
    assert clean.metrics is not None
    want = json.loads(json.dumps(dataclasses.asdict(clean.metrics)))  # as metrics.json holds them
    assert m == want, (m, clean.metrics)
    cols, _ = load_truth(out / "truth.npz")
    for k in ("cmd", "valves_active", "q", "v"):
        assert np.array_equal(cols[k], clean.truth[k]), k
