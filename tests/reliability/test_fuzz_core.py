"""Hypothesis fuzz of the controller core: arbitrary (decodable) inputs, arbitrary timing, never a crash,
and the safety layer's promises hold every cycle whatever the inputs are:
* the valve command is finite and within its absolute limits;
* valves are active only in ENABLED, and ENABLED is never reached without an operator enable edge;
* ESTOP_ACTIVE puts it in ESTOP with neutral valves in the same cycle.
"""

from __future__ import annotations

import math
import struct

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.core import ControllerCore
from controller.safety import State
from hil.codec import Codec, Frame, Reason, Rejection
from hil.config.controller import ControllerConfig
from hil.contract import default_contract

C = default_contract()
CTRL_IN = sorted(C.receives("CTRL"))
CFG = ControllerConfig()
CORE_CACHE: dict[str, ControllerCore] = {}


@st.composite
def frame(draw: st.DrawFn) -> Frame:
    name = draw(st.sampled_from(CTRL_IN))
    vals: dict[str, float] = {}
    for s in C.by_name[name].signals:
        assert s.minimum is not None and s.maximum is not None
        lo, hi = float(s.minimum), float(s.maximum)
        if float(s.scale) == 1.0 and not s.is_float:
            vals[s.name] = float(draw(st.integers(int(lo), int(hi))))
        else:
            vals[s.name] = draw(st.floats(lo, hi, allow_nan=False))
    return Frame(name, vals, 0.0, draw(st.integers(0, 3)))


rejection = st.builds(
    lambda r, n: Rejection(r, 0, n, "fuzz", 0.0),
    st.sampled_from(list(Reason)),
    st.sampled_from([*CTRL_IN, None]),
)


@settings(max_examples=40)
@given(cycles=st.lists(st.tuples(st.lists(frame(), max_size=8), st.lists(rejection, max_size=3),
                                 st.integers(1, 30)), min_size=1, max_size=40))  # fmt: skip
def test_core_never_crashes_and_keeps_its_promises(
    cycles: list[tuple[list[Frame], list[Rejection], int]],
) -> None:
    core = ControllerCore(CFG)
    cmd_max = np.asarray(CFG.limits.cmd_max)
    t = 0.0
    enable_prev = False
    low_seen = False
    edge_seen = False
    for frames, rejections, gap in cycles:
        t += gap * CFG.cycle.dt
        ops = [f for f in frames if f.name == "OPERATOR_CMD"]
        for f in ops:
            en = bool(f.values["ENABLE"])
            if not en:
                low_seen = True
            if en and not enable_prev and low_seen:
                edge_seen = True
            enable_prev = en
        out = core.step(frames, t, rejections)
        v = out.valve
        cmd = np.array([v["VALVE_J1"], v["VALVE_J2"], v["VALVE_J3"]])
        assert all(math.isfinite(x) for x in cmd)
        assert np.all(np.abs(cmd) <= cmd_max + 1e-9)
        state = State(out.record.state)
        if v["ACTIVE"]:
            assert state == State.ENABLED
        if state == State.ENABLED:
            assert edge_seen, "ENABLED without an operator enable edge"
        estop = [f for f in frames if f.name == "ESTOP"]
        if estop and estop[-1].values["ESTOP_ACTIVE"]:
            assert state == State.ESTOP and not v["ACTIVE"]


# -- the compiled engine: raw frames, valid, corrupted and garbage, through its codec and cycle ---------------
SENDER = None


def _sender() -> object:
    """One codec that encodes every message the controller reads (the plant's nodes and the console)."""
    global SENDER
    if SENDER is None:
        from plant_emulator.process import PLANT_NODES

        SENDER = Codec(PLANT_NODES, require_auth=False)
    return SENDER


raw_garbage = st.builds(
    lambda fid, dlc, data, flags: struct.pack("<IBBH8sd", fid, dlc, flags, 0, data, 0.0),
    st.integers(0, 0x7FF), st.integers(0, 8), st.binary(min_size=8, max_size=8), st.sampled_from([0, 0, 0, 1, 2, 4, 8]),
)  # fmt: skip


@settings(max_examples=40, deadline=None)
@given(cycles=st.lists(st.tuples(st.lists(frame(), max_size=8), st.lists(raw_garbage, max_size=3),
                                 st.lists(st.integers(0, 63), max_size=2), st.integers(1, 30)),
                       min_size=1, max_size=40))  # fmt: skip
def test_compiled_engine_never_crashes_and_keeps_its_promises(
    cycles: list[tuple[list[Frame], list[bytes], list[int], int]],
) -> None:
    """The same promises on the compiled engine, fed raw frames: encoded valid ones (some with a bit flipped)
    and garbage records (any id, length, flags, payload)."""
    from controller.engine import make_engine
    from hil.frames import pack, unpack

    eng = make_engine(CFG.model_copy(update={"engine": "compiled"}))
    enc = _sender()
    wire = Codec(None, require_auth=False)
    cmd_max = np.asarray(CFG.limits.cmd_max)
    t = 0.0
    enable_prev = low_seen = edge_seen = False
    for frames, garbage, flips, gap in cycles:
        t += gap * CFG.cycle.dt
        msgs = [enc.encode(f.name, f.values) for f in frames]  # type: ignore[attr-defined]
        for i, bit in enumerate(flips):
            if msgs:
                m = msgs[i % len(msgs)]
                data = bytearray(m.data)
                data[(bit // 8) % len(data)] ^= 1 << (bit % 8)
                m.data = data
        ok = [
            m for m in msgs if wire.decode(m).__class__ is Frame
        ]  # what the engine will accept (same checks)
        for m in ok:
            f = next(x for x in frames if C.by_id[m.arbitration_id].name == x.name)
            if f.name == "OPERATOR_CMD":
                en = bool(f.values["ENABLE"])
                low_seen = low_seen or not en
                edge_seen = edge_seen or (en and not enable_prev and low_seen)
                enable_prev = en
        out = unpack(eng.step(pack(msgs) + b"".join(garbage), t))
        v = wire.decode(out[0])
        assert isinstance(v, Frame) and v.name == "VALVE_CMD"
        cmd = np.array([v.values["VALVE_J1"], v.values["VALVE_J2"], v.values["VALVE_J3"]])
        assert all(math.isfinite(x) for x in cmd) and np.all(np.abs(cmd) <= cmd_max + 1e-9)
        state = eng.state
        if v.values["ACTIVE"]:
            assert state == State.ENABLED
        if state == State.ENABLED:
            assert edge_seen, "ENABLED without an operator enable edge"
