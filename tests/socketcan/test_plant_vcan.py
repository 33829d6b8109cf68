"""`hil-plant run` on a real kernel CAN interface (vcan0) against the scripted stand-in controller.

The same session and assertions as the host test over udp_multicast (tests/plant/test_plant_process.py):
every frame at its DBC rate, every frame valid, the watchdog tripping 20 ms of plant time after the last
command. In CI this runs in the emulated QEMU guest (15-25x slower): lockstep makes the outcome independent of
speed, so the timeouts below only bound a hang and nothing here measures time.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from plant.stand_in import check_session, run_session

from hil.contract import Contract

pytestmark = pytest.mark.socketcan

N_VALID, N_STEPS = 100, 140


def test_plant_process_on_vcan0(tmp_path: Path, contract: Contract) -> None:
    session = run_session(
        "socketcan:vcan0",
        tmp_path,
        N_VALID,
        N_STEPS,
        startup_timeout=600.0,  # the plant's imports (Pinocchio) take tens of seconds in the guest
        recv_timeout=120.0,
        lockstep_timeout=20.0,  # the stand-in answers each step within this even in the guest
    )
    check_session(session, contract, N_VALID, N_STEPS)
