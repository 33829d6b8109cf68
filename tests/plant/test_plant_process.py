"""`hil-plant run` as a process on udp_multicast (this host), against a scripted stand-in controller.

The stand-in (tests/plant/stand_in.py) answers the lockstep handshake and sends authenticated VALVE_CMD
frames for 100 steps, then falls silent. Asserted: every frame of the plant's nodes at its DBC cycle time,
every frame valid under the contract (CRC, counter, MAC), and the watchdog tripping 20 ms of plant time after
the last command, in PLANT_STATUS. The same session runs on vcan0 in tests/socketcan/test_plant_vcan.py.
"""

from __future__ import annotations

from pathlib import Path

from hil.contract import Contract

from .stand_in import check_session, run_session

N_VALID, N_STEPS = 100, 140


def test_plant_process_on_udp_multicast(udp_spec: str, tmp_path: Path, contract: Contract) -> None:
    check_session(run_session(udp_spec, tmp_path, N_VALID, N_STEPS), contract, N_VALID, N_STEPS)
