"""Authenticated commands: a rogue node without the keys gets nothing accepted, and the receivers say so.

The rogue sends VALVE_CMD (valves driven) and OPERATOR_CMD (ENABLE) interleaved with the genuine senders:
random MACs on the next COUNTER with a valid CRC, frames MACed with a key of its own, replays of genuine
frames, and MACs computed for guessed freshness values (the key is what it lacks). What counts is judged
outside the codec: an accepted frame whose bytes no genuine sender produced, or a genuine frame accepted a
second time.
"""

from __future__ import annotations

import hashlib
import os
import random
import stat
import subprocess
import sys
from pathlib import Path

import can
import pytest
from cantools.autosar.end_to_end import apply_profile2_crc

from hil.codec import Codec, Frame, Reason, Rejection
from hil.contract import Contract
from hil.secoc import CONFIRM, LOSS_WINDOW, TRIP_WINDOW, generate_keys

SECURED = ("VALVE_CMD", "OPERATOR_CMD")
RECEIVER = {"VALVE_CMD": ("VALVE",), "OPERATOR_CMD": ("CTRL",)}
VALUES = {
    "VALVE_CMD": {"ACTIVE": 1.0, "VALVE_J1": 50.0, "VALVE_J2": -50.0, "VALVE_J3": 20.0},
    "OPERATOR_CMD": {"ENABLE": 1.0, "FAULT_RESET": 0.0, "LAW": 1.0, "SENSING": 0.0, "MOVE_ID": 1.0},
}


def _forge(contract: Contract, name: str, counter: int, mac: int, values: dict[str, float]) -> can.Message:
    msg = contract.by_name[name]
    data = msg.encode({**values, "COUNTER": counter, "CRC": 0, "MAC": mac}, strict=True)
    out = apply_profile2_crc(data, msg)
    assert out is not None
    return can.Message(arbitration_id=msg.frame_id, data=bytes(out), is_extended_id=False)


def _rogue_frames(contract: Contract, name: str, genuine: list[can.Message], rng: random.Random,
                  own_keys: dict[str, bytes], k: int) -> can.Message:  # fmt: skip
    bits = contract.by_name[name].get_signal_by_name("MAC").length
    kind = k % 4
    counter = (genuine[-1].data[1] & 0x0F) + 1 if genuine else 0
    if kind == 0:  # random MAC, the next COUNTER, a valid CRC
        return _forge(contract, name, counter % 16, rng.getrandbits(bits), VALUES[name])
    if kind == 1:  # its own key: a well-formed SecOC frame, the wrong authenticator
        return Codec(contract.info[name].senders[0], keys=own_keys).encode(name, VALUES[name])
    if kind == 2 and genuine:  # a replay of a genuine frame
        old = genuine[rng.randrange(len(genuine))]
        return can.Message(arbitration_id=old.arbitration_id, data=bytes(old.data), is_extended_id=False)
    # a guessed freshness: HMAC of the right layout under a guessed key (the freshness is no secret)
    guess = hashlib.sha256(f"guess {k}".encode()).digest()
    return Codec(contract.info[name].senders[0], keys={name: guess}).encode(name, VALUES[name])


@pytest.mark.parametrize("name", SECURED)
def test_rogue_node_gets_nothing_accepted(name: str, keys: dict[str, bytes], other_keys: dict[str, bytes],
                                          contract: Contract) -> None:  # fmt: skip
    sender = Codec(contract.info[name].senders[0], keys=keys)
    rx = Codec(RECEIVER[name], keys=keys)
    rng = random.Random(7)
    genuine: list[can.Message] = []
    seen: set[bytes] = set()
    rogue_sent = rogue_accepted = genuine_accepted = 0
    refused: dict[str, int] = {}
    for k in range(4000):
        m = sender.encode(name, {**VALUES[name], "ACTIVE": 0.0} if name == "VALVE_CMD" else VALUES[name])
        genuine.append(m)
        for msg, is_rogue in [(m, False)] + [(_rogue_frames(contract, name, genuine, rng, other_keys, 3 * k + j),
                                              True) for j in range(3)]:  # fmt: skip
            r = rx.decode(msg)
            rogue_sent += is_rogue
            if isinstance(r, Rejection):
                if is_rogue:
                    refused[r.reason.value] = refused.get(r.reason.value, 0) + 1
                continue
            assert isinstance(r, Frame)
            if is_rogue and (
                bytes(msg.data) not in {bytes(g.data) for g in genuine[-1:]} or bytes(msg.data) in seen
            ):
                rogue_accepted += 1
            elif not is_rogue:
                genuine_accepted += 1
            seen.add(bytes(msg.data))
    print(f"{name}: rogue sent {rogue_sent}, accepted {rogue_accepted}, refused by reason {refused}; "
          f"genuine accepted {genuine_accepted} of 4000")  # fmt: skip
    assert rogue_sent == 12000
    # without a lock-out a forger has as many tries as the bus carries; each random MAC with a valid CRC is
    # one chance in 2**bits per in-step value (LOSS_WINDOW of them): 3000 such frames here, so on VALVE_CMD's
    # 16 bits 0.09 expected (docs/reliability.md); a chance match acts once and never desynchronises
    bits = contract.by_name[name].get_signal_by_name("MAC").length
    assert rogue_accepted <= (1 if bits == 16 else 0)
    assert sum(refused.values()) == rogue_sent - rogue_accepted  # every other one refused, and counted
    assert genuine_accepted == 4000  # no lock-out: the genuine commands keep flowing during the burst
    assert rx.auth_state()[name]["attack"] and rx.auth_state()[name]["attacks"] >= 1  # and it is reported
    assert rx.stats[(name, Reason.BAD_MAC.value)] > 0 and rx.stats[(name, Reason.FRESHNESS_REUSED.value)] > 0


def test_rogue_in_the_closed_loop_gets_nothing_and_the_valves_stay_neutral() -> None:
    """The rogue's VALVE_CMD/OPERATOR_CMD interleaved with the genuine ones into the lockstep loop, 5000 in a
    second, four in five towards the controller: nothing forged is acted on; the controller's bad-frame
    budget (50 refused frames in 1 s) faults it (BAD_FRAMES), the documented policy for any flood."""
    from hil.bench.fuzz import run_fuzz
    from hil.config.scenario import ScenarioConfig

    scn = ScenarioConfig.model_validate({
        "name": "rogue", "duration": 1.0, "enable": {"at": 0.2, "law": "JT", "sensing": "IDEAL"}, "move": None})  # fmt: skip
    rep = run_fuzz(scn, 5000, seed=3, attack=True)
    print(f"rogue frames {rep.frames_injected}: {dict(rep.by_class)}; refused {dict(rep.rejected_by_reason)}")
    assert rep.frames_injected == 5000 and rep.crashes == 0
    assert rep.corrupt_acted_on == 0 and rep.replay_acted_on_secured == 0
    # every one refused, but verbatim copies of the step's own genuine frame that arrived before it (the
    # genuine one is then the replay: freshness_reused)
    copies = sum(n for k, n in rep.genuine_rejected.items() if k.endswith("freshness_reused"))
    assert sum(rep.rejected_by_reason.values()) + copies == rep.frames_injected
    assert rep.valves_active_steps == 0  # the valve unit never followed a command
    assert rep.final_state == "FAULT" and rep.faults & 1 << 6  # BAD_FRAMES


def test_acceptance_window_is_narrow() -> None:
    """A forged frame may match one of at most LOSS_WINDOW + TRIP_WINDOW freshness values in step: with a
    16-bit MAC that is <= 4/65536 = 6.1e-5 per frame, of which only the LOSS_WINDOW in-step ones act at once
    (2/65536 = 3.1e-5); a match of a next trip's value is pending until CONFIRM frames follow it in sequence,
    which a forger without the key hits with (4/65536) * (1/65536)**(CONFIRM - 1) ~ 1e-19."""
    from hil.secoc import FreshnessRx, TripStore

    rx = FreshnessRx("VALVE_CMD", TripStore(None))
    rx.accept((1 << 32) | 100)
    for c in range(16):
        assert len(list(rx.candidates(c))) == LOSS_WINDOW + TRIP_WINDOW <= 4
    assert (
        LOSS_WINDOW / 2**16 < 3.1e-5
        and (LOSS_WINDOW + TRIP_WINDOW) / 2**16 * 2.0 ** (-16 * (CONFIRM - 1)) < 1e-18
    )


def test_key_file_readable_by_others_refuses_to_start(tmp_path: Path, contract: Contract) -> None:
    keys = generate_keys(tmp_path / "keys.toml", [n for n, i in contract.info.items() if i.secured])
    assert stat.S_IMODE(keys.stat().st_mode) == 0o600
    cfg = tmp_path / "controller.toml"
    cfg.write_text(f'[security]\nmode = "secoc"\nkey_file = "{keys}"\n')
    ok = subprocess.run([sys.executable, "-m", "controller.daemon", "--config", str(cfg), "--check"],
                        capture_output=True, text=True, timeout=300)  # fmt: skip
    assert ok.returncode == 0, ok.stderr
    for mode in (0o644, 0o604, 0o640):
        os.chmod(keys, mode)
        for prog in (["controller.daemon", "--config", str(cfg), "--check"],):
            r = subprocess.run([sys.executable, "-m", *prog], capture_output=True, text=True, timeout=300)
            assert r.returncode == 2, (mode, r.stdout, r.stderr)
            assert "chmod 600" in r.stderr and str(keys) in r.stderr
