"""The CI subset of the fuzz over a real kernel CAN interface: 2e4 random and hostile frames in the closed
lockstep loop, every frame of both directions (genuine and injected) sent on vcan0 by one socket and
decoded from what the kernel delivers to another. Same judgement as tests/reliability: no crash, no
corrupt frame acted on, no replay acted on on a SecOC id, the move still within the spec.

Runs in the emulated guest (15-25x slower): a few minutes there; timeouts only bound a hang.
"""

from __future__ import annotations

import pytest

pytestmark = [pytest.mark.socketcan, pytest.mark.timeout(1800)]

SPEC = "socketcan:vcan0"
SHORT = {
    "name": "fuzz-vcan", "duration": 1.6, "enable": {"at": 0.2, "law": "JT", "sensing": "IDEAL"},
    "move": {"id": 4, "at": 0.3},
    "controller": {"moves": [{"id": 4, "name": "short", "target": [1.0, 0.0, 0.3], "duration": 0.6}]},
}  # fmt: skip


def test_fuzz_2e4_frames_over_vcan0() -> None:
    from hil.bench.fuzz import BusTransport, run_fuzz
    from hil.config.scenario import ScenarioConfig

    scn = ScenarioConfig.model_validate(SHORT)
    wire = BusTransport(SPEC, timeout=60.0)
    try:
        rep = run_fuzz(scn, 20_000, 21, ctrl_overrides={"cycle.max_rejected_per_s": 1e12}, transport=wire)
    finally:
        wire.close()
    print(rep.as_dict())
    assert wire.mismatched == 0  # the kernel delivered what was sent, in order
    assert rep.frames_injected == 20_000
    assert rep.crashes == 0
    assert rep.corrupt_acted_on == 0, rep.acted_on
    assert rep.replay_acted_on_secured == 0
    assert rep.not_carried < 0.1 * rep.frames_injected  # only the FD frames (5 % of the random class)
    assert rep.final_state == "ENABLED"
    assert rep.valves_active_steps > 0.8 * rep.steps
