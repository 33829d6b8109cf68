"""The valve unit's watchdog on the pure plant core, in plant time: no valid VALVE_CMD for 20 ms -> valves
neutral (load-holding valves closed, the arm held) and WATCHDOG_TRIPPED in PLANT_STATUS, latched until the
controller acknowledges with a valid ACTIVE=0 command.

Commands reach the core the way the runner hands them over: encoded by a controller's codec, checked by the
plant's (CRC, counter, SecOC MAC), so a forged command is exactly as good as none.
"""

from __future__ import annotations

from collections.abc import Mapping

import can
import numpy as np
import pytest
from numpy.typing import NDArray

from hil.codec import Codec
from hil.config.plant import PlantConfig
from plant_emulator.core import PlantCore
from plant_emulator.process import CONSUMES, PLANT_NODES

Array = NDArray[np.float64]
N_VALID = 100  # steps with a valid command, 0..99
TIMEOUT_STEPS = 20  # 20 ms at 1 kHz
STATUS_PERIOD = 10  # PLANT_STATUS every 10 ms (DBC)


class Bench:
    """A plant core with its valve unit's codec, and a controller codec that talks to it."""

    def __init__(self, keys: Mapping[str, bytes], ctrl_keys: Mapping[str, bytes] | None = None) -> None:
        self.core = PlantCore(PlantConfig())
        self.rx = Codec(PLANT_NODES, keys=keys, require_auth=True, consume=CONSUMES)
        self.tx = Codec("CTRL", keys=ctrl_keys or keys)
        self.status: dict[int, dict[str, float]] = {}
        self.active: list[float] = []
        self.cmd = self._gravity_hold()

    def _gravity_hold(self) -> dict[str, float]:
        """ACTIVE=1 with joint 1 driven at 10 % and joints 2, 3 carrying the arm's weight (so it moves by
        yawing only): the inverse of the DBC's percent-of-rated characteristic with its deadband."""
        h = self.core.dyn.hyd
        g = self.core.state.tau
        pct = np.sign(g) * (h.db + np.abs(g) / h.rated * (100.0 - h.db))
        return {"ACTIVE": 1.0, "VALVE_J1": 10.0, "VALVE_J2": float(pct[1]), "VALVE_J3": float(pct[2])}

    def step(self, cmd: Mapping[str, float] | None) -> None:
        core = self.core
        for o in core.sample(lockstep=True):
            if o.name == "PLANT_STATUS":
                self.status[core.step_index] = o.values
        if cmd is not None:
            core.receive(self.rx.decode(self.tx.encode("VALVE_CMD", cmd)))
        core.advance()
        self.active.append(float(core.truth.columns()["valves_active"][-1]))


def _corrupted(codec: Codec, cmd: Mapping[str, float]) -> can.Message:
    """A command whose payload was hit on the wire (one bit flipped): the CRC rejects it."""
    m = codec.encode("VALVE_CMD", cmd)
    data = bytearray(m.data)
    data[3] ^= 0x10
    m.data = data
    return m


@pytest.mark.parametrize("absence", ["silence", "corrupted"])
def test_no_valid_command_for_20_ms_closes_the_valves_and_flags_it(
    keys: Mapping[str, bytes], absence: str
) -> None:
    b = Bench(keys)
    for _ in range(N_VALID):
        b.step(b.cmd)
    q1_rate = b.core.state.v[6]
    assert q1_rate > 0.05  # rad/s: the valves did follow the yaw command
    for _ in range(60):
        if absence == "corrupted":  # frames keep coming, but none is valid
            b.core.receive(b.rx.decode(_corrupted(b.tx, b.cmd)))
        b.step(None)
    # the last valid command arrived in step 99; the step starting 20 ms later (119) runs neutral
    last = N_VALID - 1
    assert b.active[: last + TIMEOUT_STEPS] == [1.0] * (last + TIMEOUT_STEPS)
    assert set(b.active[last + TIMEOUT_STEPS :]) == {0.0}
    # on the bus: the first PLANT_STATUS after the trip carries it, none before
    for k, s in b.status.items():
        tripped = k > last + TIMEOUT_STEPS
        assert s["WATCHDOG_TRIPPED"] == float(tripped), k
        assert s["VALVES_ACTIVE"] == float(0 < k <= last + TIMEOUT_STEPS), k
    assert max(k for k in b.status if b.status[k]["WATCHDOG_TRIPPED"] == 0.0) + STATUS_PERIOD == min(
        k for k in b.status if b.status[k]["WATCHDOG_TRIPPED"] == 1.0
    )
    # valves neutral: the trapped oil stops the yaw within the 40 ms after the trip
    assert abs(b.core.state.v[6]) < 0.01 * q1_rate
    if absence == "corrupted":
        assert b.rx.rejected_by_reason() == {"bad_crc": 60}
        # each status counts the frames refused so far (here: before that step's frames went out)
        for k in range(N_VALID, N_VALID + 60, STATUS_PERIOD):
            assert b.status[k]["REJECTED"] == k - N_VALID + 1


def test_forged_commands_are_reported_but_do_not_stop_the_genuine_ones(
    keys: Mapping[str, bytes], other_keys: Mapping[str, bytes]
) -> None:
    """Commands with a wrong key: refused; the third within a second raises AUTH_FAULT in PLANT_STATUS, a
    report that slides (clear a second after the last failure) and closes no valve: the genuine commands
    keep driving the arm."""
    b = Bench(keys)
    forger = Codec("CTRL", keys=other_keys)
    for _ in range(10):
        b.step(b.cmd)
    for _ in range(2):
        b.core.receive(b.rx.decode(forger.encode("VALVE_CMD", b.cmd)))
        b.step(b.cmd)
    assert not b.core.valves.auth_fault
    b.core.receive(b.rx.decode(forger.encode("VALVE_CMD", b.cmd)))
    b.step(b.cmd)
    assert b.core.valves.auth_fault and set(b.active[-13:]) == {1.0}
    steps_1s = round(1.0 / b.core.dt)
    for _ in range(steps_1s + 20):
        b.step(b.cmd)
    assert set(b.active[-steps_1s:]) == {1.0}
    assert not b.core.valves.auth_fault and b.status[max(b.status)]["AUTH_FAULT"] == 0.0


def test_the_trip_is_latched_until_a_valid_neutral_command(keys: Mapping[str, bytes]) -> None:
    b = Bench(keys)
    for _ in range(10):
        b.step(b.cmd)
    for _ in range(TIMEOUT_STEPS):
        b.step(None)
    assert b.core.valves.tripped and b.active[-1] == 0.0
    for _ in range(30):  # the controller is back, but commanding motion: refused
        b.step(b.cmd)
    assert set(b.active[-30:]) == {0.0} and b.status[max(b.status)]["WATCHDOG_TRIPPED"] == 1.0
    b.step({**b.cmd, "ACTIVE": 0.0})  # acknowledge neutral: clears the latch
    assert not b.core.valves.tripped and b.active[-1] == 0.0
    for _ in range(20):
        b.step(b.cmd)
    assert set(b.active[-20:]) == {1.0} and b.status[max(b.status)]["WATCHDOG_TRIPPED"] == 0.0


def test_a_command_every_19_ms_keeps_the_valves_open(keys: Mapping[str, bytes]) -> None:
    """Just inside the timeout the watchdog never trips (the bound is not tighter than specified)."""
    b = Bench(keys)
    for k in range(200):
        b.step(b.cmd if k % (TIMEOUT_STEPS - 1) == 0 else None)
    assert not b.core.valves.tripped and set(b.active) == {1.0}


def test_the_valve_unit_releases_an_estop_only_40_ms_after_the_last_active_frame() -> None:
    """The contract's e-stop rule on the valve side: closed by an active frame at once; a release frame
    that comes sooner than ESTOP_RELEASE_S after the last active one (a stale copy between the console's
    20 ms frames) leaves it closed; a later one opens it."""
    from plant_emulator.valve_unit import ValveUnit

    v = ValveUnit(PlantConfig().watchdog)

    def open_at(t: float) -> bool:  # a valid command just now, so the watchdog never decides
        v.on_command({"ACTIVE": 1.0, "VALVE_J1": 0.0, "VALVE_J2": 0.0, "VALVE_J3": 0.0}, t)
        return v.update(t)

    assert open_at(0.001)
    v.on_estop(True, 0.002)
    assert not open_at(0.002)
    v.on_estop(False, 0.012)  # 10 ms after the active frame
    assert not open_at(0.012)
    v.on_estop(True, 0.022)
    v.on_estop(False, 0.030)
    assert v.estop and not open_at(0.031)
    v.on_estop(False, 0.062)  # 40 ms after the last active frame
    assert not v.estop and open_at(0.062)
