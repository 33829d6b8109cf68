"""The codec: encode -> decode round trips, and every way a frame can be wrong is rejected, never raised.

Receivers are always fresh codecs fed realistic traffic (the previous in-sequence frame first), and the
expected outcomes come from independent calculations (a hand-written CRC-8/AUTOSAR, HMAC-SHA256 from
hashlib), not from the codec itself.
"""

from __future__ import annotations

import hashlib
import hmac
from collections.abc import Mapping
from pathlib import Path

import can
import pytest
from cantools.autosar.end_to_end import apply_profile2_crc
from cantools.database.can import Message, Signal
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.codec import Codec, EncodeError, Frame, Reason, Rejection
from hil.contract import Contract, default_contract
from hil.secoc import UNLOCK_AFTER, TripStore, roll_frames

CONTRACT = default_contract()
NAMES = sorted(CONTRACT.info, key=lambda n: CONTRACT.info[n].frame_id)
SECURED = [n for n in NAMES if CONTRACT.info[n].secured]
UNSECURED = [n for n in NAMES if not CONTRACT.info[n].secured]
PROTOCOL = ("CRC", "COUNTER", "MAC")


# -- helpers ---------------------------------------------------------------------------------------------
def app_signals(name: str) -> list[Signal]:
    return [s for s in CONTRACT.by_name[name].signals if s.name not in PROTOCOL]


def limits(s: Signal) -> tuple[float, float]:
    assert s.minimum is not None and s.maximum is not None, s.name
    return float(s.minimum), float(s.maximum)


def signal_strategy(s: Signal) -> st.SearchStrategy[float]:
    lo, hi = limits(s)
    if float(s.scale) == 1.0 and not s.is_float:
        return st.integers(int(lo), int(hi)).map(float)
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def values_strategy(name: str) -> st.SearchStrategy[dict[str, float]]:
    return st.fixed_dictionaries({s.name: signal_strategy(s) for s in app_signals(name)})


def sender(name: str, keys: Mapping[str, bytes] | None = None, store: TripStore | None = None) -> Codec:
    """A codec of the node that sends `name` in the DBC (it fills the MAC when it has the key)."""
    return Codec(CONTRACT.info[name].senders[0], keys=keys, trip_store=store)


def receiver(keys: Mapping[str, bytes] | None = None, **kw: object) -> Codec:
    return Codec(None, keys=keys, **kw)  # type: ignore[arg-type]


def mid_values(name: str) -> dict[str, float]:
    out = {}
    for s in app_signals(name):
        v = sum(limits(s)) / 2
        out[s.name] = float(round(v)) if float(s.scale) == 1.0 else v
    return out


def flip(m: can.Message, bit: int) -> can.Message:
    data = bytearray(m.data)
    data[bit // 8] ^= 1 << (bit % 8)
    return can.Message(arbitration_id=m.arbitration_id, data=bytes(data), is_extended_id=False)


def accepted(r: Frame | Rejection) -> Frame:
    assert isinstance(r, Frame), f"rejected: {r}"
    return r


def rejected(r: Frame | Rejection, reason: Reason | None = None) -> Rejection:
    assert isinstance(r, Rejection), f"accepted: {r}"
    if reason is not None:
        assert r.reason is reason, r
    return r


def crc8_autosar(data: bytes) -> int:
    """CRC-8/AUTOSAR (CRC8H2F of AUTOSAR Crc): poly 0x2F, init 0xFF, xorout 0xFF, not reflected."""
    crc = 0xFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x2F) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def e2e_crc(name: str, data: bytes) -> int:
    """The profile 2 CRC by hand: bytes 1..payload-1 then the data id selected by the counter."""
    msg = CONTRACT.by_name[name]
    assert msg.autosar is not None and msg.autosar.e2e is not None
    n = msg.autosar.e2e.payload_length
    data_ids = msg.autosar.e2e.data_ids
    assert data_ids is not None
    return crc8_autosar(bytes(data[1:n]) + bytes([data_ids[data[1] & 0x0F]]))


def craft(name: str, values: Mapping[str, float], counter: int) -> can.Message:
    """Raw bytes the codec would refuse to encode (strict=False), with a correct E2E CRC applied."""
    msg: Message = CONTRACT.by_name[name]
    sig = {**values, "COUNTER": counter, "CRC": 0}
    if CONTRACT.info[name].secured:
        sig["MAC"] = 0
    data = apply_profile2_crc(msg.encode(sig, strict=False, scaling=True), msg)
    assert data is not None
    return can.Message(arbitration_id=msg.frame_id, data=bytes(data), is_extended_id=False)


# -- independent references ------------------------------------------------------------------------------
def test_crc8_reference_check_value() -> None:
    assert crc8_autosar(b"123456789") == 0xDF  # the catalogued check value of CRC-8/AUTOSAR


@pytest.mark.parametrize("name", NAMES)
def test_encoded_crc_and_counter_match_hand_calculation(name: str, keys: dict[str, bytes]) -> None:
    tx = sender(name, keys)
    for k in range(20):  # wraps the 4-bit counter
        m = tx.encode(name, mid_values(name))
        assert m.arbitration_id == CONTRACT.info[name].frame_id
        assert not m.is_extended_id and m.dlc == CONTRACT.info[name].length == len(m.data)
        assert m.data[1] & 0x0F == k % 16
        assert m.data[0] == e2e_crc(name, bytes(m.data))


@pytest.mark.parametrize("name", SECURED)
def test_mac_matches_hand_calculation(name: str, keys: dict[str, bytes]) -> None:
    """HMAC-SHA256 over (data id u16, authentic payload, freshness u64), truncated, as the DBC says."""
    msg = CONTRACT.by_name[name]
    assert msg.autosar is not None and msg.autosar.secoc is not None
    sec = msg.autosar.secoc
    assert sec.data_id is not None and sec.payload_length is not None and sec.auth_tx_bit_length is not None
    tx = sender(name, keys)  # in-memory trip store: trip 1
    for count in range(3):
        m = tx.encode(name, mid_values(name))
        fv = (1 << 32) | count
        auth = sec.data_id.to_bytes(2, "big") + bytes(m.data[: sec.payload_length]) + fv.to_bytes(8, "big")
        digest = hmac.new(keys[name], auth, hashlib.sha256).digest()
        bits = sec.auth_tx_bit_length
        expected = int.from_bytes(digest, "big") >> (256 - bits)
        mac_bytes = bytes(m.data[sec.payload_length : sec.payload_length + bits // 8])
        assert int.from_bytes(mac_bytes, "little") == expected


# -- round trip --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", NAMES)
@settings(max_examples=60)
@given(data=st.data())
def test_roundtrip_within_resolution(name: str, data: st.DataObject) -> None:
    keys = {n: hashlib.sha256(n.encode()).digest() for n in SECURED}
    values = data.draw(values_strategy(name))
    tx, rx = sender(name, keys), receiver(keys)
    first = accepted(rx.decode(tx.encode(name, values)))
    second_values = data.draw(values_strategy(name))
    second = accepted(rx.decode(tx.encode(name, second_values)))
    for frame, sent in ((first, values), (second, second_values)):
        assert frame.name == name and frame.lost == 0
        for s in app_signals(name):
            tol = abs(float(s.scale)) / 2 * (1 + 1e-9) + 1e-12
            assert abs(frame.values[s.name] - sent[s.name]) <= tol, (s.name, sent[s.name], frame.values)
    assert (first.values["COUNTER"], second.values["COUNTER"]) == (0, 1)
    assert rx.accepted[name] == 2 and not rx.stats


@pytest.mark.parametrize("name", NAMES)
def test_values_at_the_limits_are_accepted(name: str) -> None:
    """A value exactly at min or max encodes, so it must decode (raw * scale may round past the limit)."""
    for pick in (0, 1):
        tx, rx = sender(name), receiver(require_auth=False)
        values = {s.name: limits(s)[pick] for s in app_signals(name)}
        frame = accepted(rx.decode(tx.encode(name, values)))
        for s in app_signals(name):
            assert frame.values[s.name] == pytest.approx(values[s.name], abs=abs(float(s.scale)) / 2)


@pytest.mark.parametrize("name", NAMES)
def test_encode_refuses_out_of_range_and_missing_values(name: str) -> None:
    tx = sender(name)
    s = app_signals(name)[0]
    with pytest.raises(EncodeError, match=name):
        tx.encode(name, {**mid_values(name), s.name: limits(s)[1] + 10 * abs(float(s.scale)) + 1})
    with pytest.raises(EncodeError, match=name):
        tx.encode(name, {k: v for k, v in mid_values(name).items() if k != s.name})


# -- corruption ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", NAMES)
@settings(max_examples=25, derandomize=True)
@given(data=st.data())
def test_every_single_bit_flip_is_rejected(name: str, data: st.DataObject, keys: dict[str, bytes]) -> None:
    """Each of the 8 * DLC single-bit errors of a frame is rejected by a receiver in sequence.

    Bits under the CRC are caught by the E2E CRC (CRC-8 detects every single-bit error); the MAC bytes of
    the secured frames lie outside the CRC and are caught by the authenticator (each flipped MAC is a
    forgery attempt that succeeds with probability ~20 * 2**-16 for VALVE_CMD's 16-bit MAC; the keys and
    examples are fixed, so this test is deterministic).
    """
    tx = sender(name, keys)
    prev = tx.encode(name, data.draw(values_strategy(name)))
    cur = tx.encode(name, data.draw(values_strategy(name)))
    control = receiver(keys)
    accepted(control.decode(prev))
    accepted(control.decode(cur))  # the unflipped frame is fine: the flips below are what is rejected
    for bit in range(8 * len(cur.data)):
        rx = receiver(keys)
        accepted(rx.decode(prev))
        r = rejected(rx.decode(flip(cur, bit)))
        byte = bit // 8
        in_mac = CONTRACT.info[name].secured and byte >= _secoc_len(name)
        assert r.reason is (Reason.BAD_MAC if in_mac else Reason.BAD_CRC), (bit, r)


def _secoc_len(name: str) -> int:
    msg = CONTRACT.by_name[name]
    assert msg.autosar is not None and msg.autosar.secoc is not None
    n = msg.autosar.secoc.payload_length
    assert n is not None
    return n


@pytest.mark.parametrize("name", UNSECURED)
def test_repeated_counter_rejected(name: str) -> None:
    tx, rx = sender(name), receiver()
    first = tx.encode(name, mid_values(name))
    accepted(rx.decode(first))
    rejected(rx.decode(first), Reason.COUNTER_REPEATED)  # the very same frame again
    # a different payload with the same counter (a second, stale sender) is also a repeat
    other = sender(name).encode(
        name, mid_values(name) | {app_signals(name)[0].name: limits(app_signals(name)[0])[0]}
    )
    assert other.data[1] & 0x0F == first.data[1] & 0x0F
    rejected(rx.decode(other), Reason.COUNTER_REPEATED)
    accepted(rx.decode(tx.encode(name, mid_values(name))))  # and the stream goes on
    assert rx.stats[(name, "counter_repeated")] == 2


@pytest.mark.parametrize("name", UNSECURED)
def test_counter_jump_rejected_then_resynchronised(name: str) -> None:
    tx, rx = sender(name), receiver()  # max_counter_delta 4
    accepted(rx.decode(tx.encode(name, mid_values(name))))  # counter 0
    for _ in range(5):
        tx.encode(name, mid_values(name))  # counters 1..5 lost
    r = rejected(rx.decode(tx.encode(name, mid_values(name))), Reason.COUNTER_JUMP)  # counter 6
    assert "0 -> 6" in r.detail
    rejected(rx.decode(tx.encode(name, mid_values(name))), Reason.COUNTER_JUMP)  # 7: a run of two
    f = accepted(rx.decode(tx.encode(name, mid_values(name))))  # 8: three in sequence: it moved on
    assert f.lost == 0 and f.values["COUNTER"] == 8


@pytest.mark.parametrize("name", UNSECURED)
def test_stale_and_out_of_range_frames_leave_the_stream_undisturbed(name: str) -> None:
    """A stale copy, a repeated frame or an out-of-range one between two genuine frames changes nothing."""
    tx, rx = sender(name), receiver()
    frames = [tx.encode(name, mid_values(name)) for _ in range(12)]
    for m in frames[:10]:
        accepted(rx.decode(m))
    rejected(rx.decode(frames[2]), Reason.COUNTER_JUMP)  # stale: 7 behind
    rejected(rx.decode(frames[3]), Reason.COUNTER_JUMP)  # and one following it
    rejected(rx.decode(frames[9]), Reason.COUNTER_REPEATED)
    f = accepted(rx.decode(frames[10]))
    assert f.lost == 0
    bad = [s for s in app_signals(name) if _room(s)]
    if bad:
        s0 = bad[0]
        crafted = craft(name, mid_values(name) | {s0.name: _room(s0)}, counter=11)  # next counter, bad value
        rejected(rx.decode(crafted), Reason.OUT_OF_RANGE)
        assert accepted(rx.decode(frames[11])).lost == 0  # the genuine 11 is still the next one


def _room(s: Signal) -> float | None:
    """A physical value just above the signal's maximum that its bits still carry, if any."""
    assert s.maximum is not None
    v = float(s.maximum) + float(s.scale)
    raw = round((v - float(s.offset)) / float(s.scale))
    top = (1 << (s.length - 1)) - 1 if s.is_signed else (1 << s.length) - 1
    return v if raw <= top and not s.is_float else None


@pytest.mark.parametrize("lost", [1, 2, 3])
def test_counter_gap_within_delta_is_accepted_and_counted(lost: int) -> None:
    name = "JOINT_ENCODERS"
    tx, rx = sender(name), receiver()
    accepted(rx.decode(tx.encode(name, mid_values(name))))
    for _ in range(lost):
        tx.encode(name, mid_values(name))
    f = accepted(rx.decode(tx.encode(name, mid_values(name))))
    assert f.lost == lost and rx.lost[name] == lost


def test_counter_jump_boundary_is_max_delta() -> None:
    name = "INCLINOMETER"
    for delta, ok in ((4, True), (5, False)):
        tx, rx = sender(name), receiver(max_counter_delta=4)
        accepted(rx.decode(tx.encode(name, mid_values(name))))
        for _ in range(delta - 1):
            tx.encode(name, mid_values(name))
        r = rx.decode(tx.encode(name, mid_values(name)))
        assert isinstance(r, Frame) is ok, (delta, r)


def test_counter_wraps_modulo_16() -> None:
    name = "ULTRASONIC"
    tx, rx = sender(name), receiver()
    frames = [accepted(rx.decode(tx.encode(name, mid_values(name)))) for _ in range(40)]
    assert [f.values["COUNTER"] for f in frames] == [k % 16 for k in range(40)]
    assert all(f.lost == 0 for f in frames)


# -- frame shape -------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", NAMES)
def test_wrong_dlc_rejected(name: str, keys: dict[str, bytes]) -> None:
    tx, rx = sender(name, keys), receiver(keys)
    good = tx.encode(name, mid_values(name))
    for data in (bytes(good.data[:-1]), bytes(good.data) + b"\x00", b""):
        m = can.Message(arbitration_id=good.arbitration_id, data=data, is_extended_id=False)
        r = rejected(rx.decode(m), Reason.WRONG_DLC)
        assert r.name == name and f"expected {CONTRACT.info[name].length}" in r.detail
    accepted(rx.decode(good))


def test_unknown_id_rejected() -> None:
    known = {i.frame_id for i in CONTRACT.info.values()}
    rx = receiver()
    for fid in (0x000, 0x011, 0x7FF, 0x401):
        assert fid not in known
        r = rejected(rx.decode(can.Message(arbitration_id=fid, data=bytes(8), is_extended_id=False)))
        assert r.reason is Reason.UNKNOWN_ID and r.name is None and f"0x{fid:03X}" in r.detail


@pytest.mark.parametrize(
    "kind", ["extended", "remote", "error", "fd"], ids=["extended id", "remote", "error", "fd"]
)
def test_non_classic_data_frames_rejected(kind: str) -> None:
    name = "JOINT_ENCODERS"
    good = sender(name).encode(name, mid_values(name))
    m = can.Message(
        arbitration_id=good.arbitration_id,
        data=bytes(good.data),
        is_extended_id=kind == "extended",
        is_remote_frame=kind == "remote",
        is_error_frame=kind == "error",
        is_fd=kind == "fd",
        check=False,
    )
    if kind == "remote":
        m.data = bytearray()
    rx = receiver()
    rejected(rx.decode(m), Reason.BAD_FRAME_TYPE)
    accepted(rx.decode(good))  # the rejection did not consume the counter


def test_not_consumed_is_rejected_but_not_an_error() -> None:
    rx = Codec("CTRL")
    m = sender("VALVE_CMD").encode("VALVE_CMD", mid_values("VALVE_CMD"))
    rejected(rx.decode(m), Reason.NOT_CONSUMED)
    assert rx.rejected_total == 0


def _representable(s: Signal) -> tuple[float, float]:
    raw_lo = -(2 ** (s.length - 1)) if s.is_signed else 0
    raw_hi = 2 ** (s.length - 1) - 1 if s.is_signed else 2**s.length - 1
    return raw_lo * float(s.scale) + float(s.offset), raw_hi * float(s.scale) + float(s.offset)


def _out_of_range_value(s: Signal) -> float | None:
    """A value the signal's bits can carry but its [min, max] excludes (None if the bits fit the range)."""
    lo, hi = _representable(s)
    step = abs(float(s.scale))
    if hi > limits(s)[1] + step / 2:
        return hi
    if lo < limits(s)[0] - step / 2:
        return lo
    return None


OUT_OF_RANGE = [(n, s.name) for n in NAMES for s in app_signals(n) if _out_of_range_value(s) is not None]


def test_out_of_range_cases_exist() -> None:
    names = {n for n, _ in OUT_OF_RANGE}
    assert {"VALVE_CMD", "INCLINOMETER", "ULTRASONIC", "OPERATOR_CMD", "CTRL_STATUS"} <= names


@pytest.mark.parametrize(("name", "signal"), OUT_OF_RANGE, ids=[f"{n}.{s}" for n, s in OUT_OF_RANGE])
def test_out_of_range_rejected_with_signal_named(name: str, signal: str) -> None:
    s = CONTRACT.by_name[name].get_signal_by_name(signal)
    bad = _out_of_range_value(s)
    assert bad is not None
    rx = receiver(require_auth=False)
    accepted(rx.decode(craft(name, mid_values(name), counter=0)))  # the crafted path itself is sound
    r = rejected(rx.decode(craft(name, mid_values(name) | {signal: bad}, counter=1)), Reason.OUT_OF_RANGE)
    assert r.name == name and r.detail.startswith(f"{signal}=")
    assert rx.stats[(name, "out_of_range")] == 1


def test_stats_counted_per_reason(keys: dict[str, bytes]) -> None:
    rx = Codec("CTRL", keys=keys)
    enc = sender("JOINT_ENCODERS")
    good = [enc.encode("JOINT_ENCODERS", mid_values("JOINT_ENCODERS")) for _ in range(4)]
    accepted(rx.decode(good[0]))
    short = can.Message(arbitration_id=0x30, data=bytes(good[1].data[:7]), is_extended_id=False)
    rejected(rx.decode(short), Reason.WRONG_DLC)
    rejected(rx.decode(short), Reason.WRONG_DLC)
    rejected(rx.decode(can.Message(arbitration_id=0x7FF, data=bytes(8), is_extended_id=False)))
    for bit in (5, 17, 40):
        rejected(rx.decode(flip(good[1], bit)), Reason.BAD_CRC)
    accepted(rx.decode(good[1]))
    rejected(rx.decode(good[1]), Reason.COUNTER_REPEATED)
    ext = can.Message(arbitration_id=0x30, data=bytes(good[2].data), is_extended_id=True)
    rejected(rx.decode(ext), Reason.BAD_FRAME_TYPE)
    rejected(rx.decode(sender("VALVE_CMD").encode("VALVE_CMD", mid_values("VALVE_CMD"))), Reason.NOT_CONSUMED)
    accepted(rx.decode(sender("OPERATOR_CMD", keys).encode("OPERATOR_CMD", mid_values("OPERATOR_CMD"))))
    unkeyed = sender("OPERATOR_CMD").encode("OPERATOR_CMD", mid_values("OPERATOR_CMD"))  # MAC 0
    rejected(rx.decode(unkeyed), Reason.BAD_MAC)  # (in step: an authentic frame came first)
    accepted(rx.decode(good[2]))
    assert rx.rejected_by_reason() == {
        "wrong_dlc": 2,
        "unknown_id": 1,
        "bad_crc": 3,
        "counter_repeated": 1,
        "bad_frame_type": 1,
        "not_consumed": 1,
        "bad_mac": 1,
    }
    assert rx.stats[("JOINT_ENCODERS", "wrong_dlc")] == 2
    assert rx.stats[("0x7FF", "unknown_id")] == 1
    assert rx.stats[("0x030", "bad_frame_type")] == 1
    assert rx.stats[("OPERATOR_CMD", "bad_mac")] == 1
    assert rx.rejected_total == 9  # not_consumed is not an error
    assert rx.accepted == {"JOINT_ENCODERS": 3, "OPERATOR_CMD": 1}


# -- never raises ------------------------------------------------------------------------------------------
KNOWN_IDS = sorted(i.frame_id for i in CONTRACT.info.values())


@st.composite
def random_frames(draw: st.DrawFn) -> can.Message:
    extended = draw(st.booleans())
    fid = draw(st.one_of(st.sampled_from(KNOWN_IDS), st.integers(0, 0x1FFFFFFF if extended else 0x7FF)))
    fd = draw(st.booleans())
    data = draw(st.binary(min_size=0, max_size=64 if fd else 8))
    return can.Message(
        timestamp=draw(st.floats(0, 1e10)),
        arbitration_id=fid,
        is_extended_id=extended,
        is_remote_frame=draw(st.booleans()),
        is_error_frame=draw(st.booleans()),
        is_fd=fd,
        data=data,
        check=False,
    )


@st.composite
def near_valid_frames(draw: st.DrawFn) -> can.Message:
    """A known id with its DLC (mostly), random bytes: exercises everything after the shape checks."""
    name = draw(st.sampled_from(NAMES))
    n = CONTRACT.info[name].length
    length = draw(st.one_of(st.just(n), st.integers(0, 8)))
    data = bytearray(draw(st.binary(min_size=length, max_size=length)))
    if data and draw(st.booleans()) and length == n:  # give it a valid CRC now and then
        fixed = apply_profile2_crc(bytes(data), CONTRACT.by_name[name])
        assert fixed is not None
        data = fixed
    return can.Message(arbitration_id=CONTRACT.info[name].frame_id, data=bytes(data), is_extended_id=False)


@settings(max_examples=400)
@given(frames=st.lists(st.one_of(random_frames(), near_valid_frames()), min_size=1, max_size=30))
def test_decode_never_raises(frames: list[can.Message]) -> None:
    keys = {n: hashlib.sha256(n.encode()).digest() for n in SECURED}
    codecs = [Codec(None, keys=keys), Codec("CTRL", require_auth=False), Codec("VALVE", keys=keys)]
    for m in frames:
        for c in codecs:
            r = c.decode(m)
            assert isinstance(r, Frame | Rejection)
            if isinstance(r, Frame):  # only a well-formed, correctly protected frame gets through
                assert not m.is_extended_id and not m.is_remote_frame and not m.is_fd
                assert m.data[0] == e2e_crc(r.name, bytes(m.data))
    for c in codecs:
        assert sum(c.stats.values()) + sum(c.accepted.values()) == len(frames)


# -- secured frames ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", SECURED)
def test_wrong_key_is_bad_mac(name: str, keys: dict[str, bytes], other_keys: dict[str, bytes]) -> None:
    tx, rx = sender(name, keys), receiver(other_keys)
    for _ in range(3):  # a receiver that never authenticated a frame cannot tell a wrong key from a gap
        rejected(rx.decode(tx.encode(name, mid_values(name))), Reason.UNSYNCED)
    tx, rx = sender(name, keys), receiver(keys)
    accepted(rx.decode(tx.encode(name, mid_values(name))))
    rogue = sender(name, other_keys)
    for _ in range(3):  # in step, it can
        rejected(rx.decode(rogue.encode(name, mid_values(name))), Reason.BAD_MAC)
    assert rx.stats[(name, "bad_mac")] == 3 and rx.accepted[name] == 1


@pytest.mark.parametrize("name", SECURED)
def test_no_key_with_require_auth_is_no_key(name: str, keys: dict[str, bytes]) -> None:
    m = sender(name, keys).encode(name, mid_values(name))
    rejected(receiver(None, require_auth=True).decode(m), Reason.NO_KEY)
    accepted(receiver(None, require_auth=False).decode(m))  # the bench's unauthenticated logger


@pytest.mark.parametrize("name", SECURED)
def test_unauthenticated_sender_is_rejected(name: str, keys: dict[str, bytes]) -> None:
    tx, rx = sender(name, keys), receiver(keys)
    accepted(rx.decode(tx.encode(name, mid_values(name))))
    m = sender(name, None).encode(name, mid_values(name))  # no key: MAC 0
    rejected(rx.decode(m), Reason.BAD_MAC)


@pytest.mark.parametrize("name", SECURED)
def test_replay_rejected_and_latches(name: str, keys: dict[str, bytes]) -> None:
    """Replays never authenticate; three failures lock the receiver until 4 genuine frames in a row."""
    tx, rx = sender(name, keys), receiver(keys)
    frames = [tx.encode(name, mid_values(name)) for _ in range(30)]
    for m in frames[:18]:
        accepted(rx.decode(m))
    for old in (frames[17], frames[16], frames[1], frames[0]):  # incl. ones whose COUNTER comes round again
        rejected(rx.decode(old), Reason.BAD_MAC)
    for m in frames[18:22]:  # authentic, but the latch is closed
        rejected(rx.decode(m), Reason.AUTH_LOCKED)
    for m in frames[22:25]:
        accepted(rx.decode(m))
    rejected(rx.decode(frames[0]), Reason.BAD_MAC)  # probation: one more failure locks it again
    rejected(rx.decode(frames[25]), Reason.AUTH_LOCKED)
    assert rx.auth_state()[name]["locks"] == 2


@pytest.mark.parametrize("lost", [1, 15, 16, 31])
def test_secured_loss_within_window_is_accepted_and_counted(lost: int, keys: dict[str, bytes]) -> None:
    """The MAC identifies the freshness value, so up to 31 lost frames are accepted and counted exactly."""
    name = "VALVE_CMD"
    tx, rx = sender(name, keys), receiver(keys)
    accepted(rx.decode(tx.encode(name, mid_values(name))))
    for _ in range(lost):
        tx.encode(name, mid_values(name))
    f = accepted(rx.decode(tx.encode(name, mid_values(name))))
    assert f.lost == lost and rx.lost[name] == lost


@pytest.mark.parametrize("name", SECURED)
def test_long_loss_resynchronises_at_the_roll(name: str, keys: dict[str, bytes]) -> None:
    """32+ lost frames: out of the window, refused; the sender's next trip (the roll) brings it back."""
    tx, rx = sender(name, keys), receiver(keys)
    accepted(rx.decode(tx.encode(name, mid_values(name))))
    for _ in range(40):
        tx.encode(name, mid_values(name))
    roll = roll_frames(CONTRACT.info[name].cycle_time_s)
    results = [rx.decode(tx.encode(name, mid_values(name))) for _ in range(roll + 8)]
    new_trip = roll - 41  # index of the sender's first frame of its next trip
    assert all(isinstance(r, Rejection) for r in results[:new_trip])  # nothing of the lost trip
    first_ok = next(i for i, r in enumerate(results) if isinstance(r, Frame))
    assert first_ok <= new_trip + UNLOCK_AFTER  # the new trip, once the latch opened
    assert all(isinstance(r, Frame) for r in results[first_ok:])


@pytest.mark.parametrize("name", SECURED)
@pytest.mark.parametrize("sent_before", [1, 3, 16, 17])
def test_sender_restart_accepted(name: str, sent_before: int, keys: dict[str, bytes], tmp_path: Path) -> None:
    """A restarted sender (new codec, same trip file) is accepted at once by the running receiver.

    sent_before = 1 or 17 makes the restarted sender's first COUNTER (0) equal the last one received.
    """
    tx_file, rx_file = tmp_path / "tx" / "trips.json", tmp_path / "rx" / "trips.json"
    rx = receiver(keys, trip_store=TripStore(rx_file))
    first = sender(name, keys, TripStore(tx_file))
    old = [first.encode(name, mid_values(name)) for _ in range(sent_before)]
    for m in old:
        accepted(rx.decode(m))
    restarted = sender(name, keys, TripStore(tx_file))
    for _ in range(3):
        f = accepted(rx.decode(restarted.encode(name, mid_values(name))))
        assert f.lost == 0
    rejected(rx.decode(old[-1]))  # the previous trip is over
    # the receiver persisted the new trip: after its own restart neither the old trip nor the current one
    # (which may have been recorded) is accepted; the sender's next trip is
    rx2 = receiver(keys, trip_store=TripStore(rx_file))
    rejected(rx2.decode(old[0]), Reason.UNSYNCED)
    rejected(rx2.decode(restarted.encode(name, mid_values(name))), Reason.UNSYNCED)
    again = sender(name, keys, TripStore(tx_file))
    accepted(rx2.decode(again.encode(name, mid_values(name))))


def test_contract_argument_is_used(contract: Contract) -> None:
    c = Codec(None, contract=contract)
    assert c.contract is contract and c.consumed == frozenset(contract.info)
