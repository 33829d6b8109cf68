"""The compiled codec against the cantools-based reference, on the same streams: valid frames, every
single-bit flip, random ids, DLCs and data, replays, counter jumps and forged MACs. After every frame both
receivers must have given the same verdict (values, reason, lost count) and hold the same receive state
(counters by message and reason, accepted, lost, SecOC sync and latch); both senders the same bytes."""

from __future__ import annotations

import secrets

import can
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.codec import Codec, Frame, Rejection
from hil.codec_compiled import CompiledCodec
from hil.contract import default_contract
from hil.secoc import TripStore

C = default_contract()
NAMES = sorted(C.info)
PROTOCOL = ("CRC", "COUNTER", "MAC")
KEYS = {n: secrets.token_bytes(32) for n in NAMES if C.info[n].secured}


def _value(s: object, frac: float) -> float:
    lo, hi = float(s.minimum), float(s.maximum)  # type: ignore[attr-defined]
    v = lo + frac * (hi - lo)
    return float(round(v)) if float(s.scale) == 1.0 else v  # type: ignore[attr-defined]


def _values(name: str, frac: float) -> dict[str, float]:
    return {s.name: _value(s, frac) for s in C.by_name[name].signals if s.name not in PROTOCOL}


def _same(a: Frame | Rejection, b: Frame | Rejection) -> None:
    assert type(a) is type(b), (a, b)
    if isinstance(a, Frame) and isinstance(b, Frame):
        assert (a.name, a.values, a.lost, a.timestamp) == (b.name, b.values, b.lost, b.timestamp)
    else:
        assert isinstance(a, Rejection) and isinstance(b, Rejection)
        assert (a.reason, a.frame_id, a.name, a.timestamp) == (b.reason, b.frame_id, b.name, b.timestamp)


def _same_state(a: Codec, b: CompiledCodec) -> None:
    assert a.stats == b.stats
    assert +a.accepted == b.accepted and +a.lost == b.lost
    assert a.auth_state() == b.auth_state()
    assert a.rejected_total == b.rejected_total


VALID = st.tuples(st.just("valid"), st.floats(0, 1))
OPS = st.one_of(
    VALID, VALID, VALID, VALID,  # mostly genuine traffic, so the receive state has something to lose
    st.tuples(st.just("flip"), st.integers(0, 63)),
    st.tuples(st.just("skip"), st.integers(1, 40)),
    st.tuples(st.just("replay"), st.integers(1, 30)),
    st.tuples(st.just("forge"), st.integers(0, 2**32 - 1)),
    st.tuples(st.just("random"), st.tuples(st.sampled_from([*sorted(i.frame_id for i in C.info.values()), 0x7FF]),
                                           st.binary(min_size=0, max_size=9))),
    st.tuples(st.just("type"), st.sampled_from(["extended", "remote", "error", "fd"])),
    st.tuples(st.just("range"), st.booleans()),
)  # fmt: skip


def _out_of_range(msg: can.Message, name: str, high: bool) -> can.Message:
    """`msg` with one signal one raw count beyond its DBC range where its bits allow, CRC made valid again."""
    from cantools.autosar.end_to_end import apply_profile2_crc

    m = C.by_name[name]
    raw = m.decode(bytes(msg.data), decode_choices=False, scaling=False)
    for sig in m.signals:
        if sig.name in PROTOCOL:
            continue
        lo, hi = round((sig.minimum - sig.offset) / sig.scale), round((sig.maximum - sig.offset) / sig.scale)
        top = (1 << (sig.length - 1)) - 1 if sig.is_signed else (1 << sig.length) - 1
        bottom = -(1 << (sig.length - 1)) if sig.is_signed else 0
        if high and hi < top:
            raw[sig.name] = hi + 1
            break
        if not high and lo > bottom:
            raw[sig.name] = lo - 1
            break
    data = apply_profile2_crc(m.encode(raw, scaling=False, strict=False), m)
    assert data is not None
    return can.Message(arbitration_id=msg.arbitration_id, data=bytes(data), is_extended_id=False)


@settings(max_examples=150, deadline=None)
@given(name=st.sampled_from(NAMES), secure=st.booleans(), ops=st.lists(OPS, min_size=30, max_size=300))
def test_both_codecs_agree_frame_by_frame(name: str, secure: bool, ops: list[tuple[str, object]]) -> None:
    keys = KEYS if secure else {}
    node = C.info[name].senders[0]
    tx_py, tx_c = Codec(node, keys=keys), CompiledCodec(node, keys=keys)
    receiver = sorted(C.info[name].receivers)[0]
    rx_py = Codec(receiver, keys=keys, require_auth=secure)
    rx_c = CompiledCodec(receiver, keys=keys, require_auth=secure)
    sent: list[can.Message] = []
    t = 0.0
    for op, arg in ops:
        t += 0.001
        frames: list[can.Message] = []
        if op in ("valid", "flip", "forge", "range"):
            m_py = tx_py.encode(name, _values(name, arg if op == "valid" else 0.5))  # type: ignore[arg-type]
            m_c = tx_c.encode(name, _values(name, arg if op == "valid" else 0.5))  # type: ignore[arg-type]
            assert bytes(m_py.data) == bytes(m_c.data) and m_py.arbitration_id == m_c.arbitration_id
            data = bytearray(m_py.data)
            if op == "flip":
                bit = int(arg) % (8 * len(data))  # type: ignore[call-overload]
                data[bit // 8] ^= 1 << (bit % 8)
            elif op == "forge" and len(data) >= 8:
                data[-4:] = int(arg).to_bytes(4, "little")  # type: ignore[call-overload]
            frames.append(can.Message(arbitration_id=m_py.arbitration_id, data=data, is_extended_id=False))
            if op == "range":
                frames[-1] = _out_of_range(frames[-1], name, bool(arg))
            sent.append(frames[-1])
        elif op == "skip":
            for _ in range(int(arg)):  # type: ignore[call-overload]
                tx_py.encode(name, _values(name, 0.5))
                tx_c.encode(name, _values(name, 0.5))
        elif op == "replay" and sent:
            frames.append(sent[-min(int(arg), len(sent))])  # type: ignore[call-overload]
        elif op == "random":
            fid, data = arg  # type: ignore[misc]
            frames.append(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        elif op == "type":
            kind = str(arg)
            frames.append(
                can.Message(
                    arbitration_id=C.info[name].frame_id, data=bytes(8), is_extended_id=kind == "extended",
                    is_remote_frame=kind == "remote", is_error_frame=kind == "error", is_fd=kind == "fd",
                )
            )  # fmt: skip
        for f in frames:
            f.timestamp = t
            _same(rx_py.decode(f), rx_c.decode(f))
        _same_state(rx_py, rx_c)


def test_trip_counters_persist_the_same_way(tmp_path: object) -> None:
    """A restarted compiled sender continues the trip the reference persisted, and the other way round."""
    from pathlib import Path

    path = Path(str(tmp_path)) / "trips.json"
    a = Codec("CTRL", keys=KEYS, trip_store=TripStore(path))
    a.encode("VALVE_CMD", _values("VALVE_CMD", 0.5))
    b = CompiledCodec("CTRL", keys=KEYS, trip_store=TripStore(path))
    b.encode("VALVE_CMD", _values("VALVE_CMD", 0.5))
    assert TripStore(path).get("VALVE_CMD") == 2
    rx = CompiledCodec("VALVE", keys=KEYS)
    assert isinstance(rx.decode(b.encode("VALVE_CMD", _values("VALVE_CMD", 0.2))), Frame)
