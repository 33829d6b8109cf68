"""hil/codec.py's check path, the cases tests/test_codec.py does not reach: range checks of float and
scale-0 signals and at the rounding edge of integer ones, a payload cantools cannot decode, an
authentic secured frame out of range, the rejection counters, and the codec a program builds from its
[security] section. Expected values come from the DBC and hand calculations (HMAC from hashlib).

Targeted tests of hil/codec.py for `make coverage` and `make mutate` (tools/safety_quality.py).
"""

from __future__ import annotations

import hashlib
import hmac
from pathlib import Path
from typing import Any

import can
import pytest
from cantools.database.can import Signal
from cantools.database.conversion import BaseConversion

from hil.codec import (
    COUNTER_MODULO,
    PROTOCOL_SIGNALS,
    RESYNC_RUN,
    Codec,
    EncodeError,
    Frame,
    Reason,
    Rejection,
    _Range,
    decode_values,
)
from hil.codec_setup import codec_from_security, security_parts
from hil.config.base import ConfigError
from hil.config.common import SecurityConfig
from hil.contract import Contract, default_contract
from hil.secoc import TripStore, generate_keys

CONTRACT = default_contract()


def valve(j1: float = 0.0, active: float = 1.0) -> dict[str, float]:
    return {"ACTIVE": active, "VALVE_J1": j1, "VALVE_J2": 0.0, "VALVE_J3": 0.0}


def keys_for(*names: str) -> dict[str, bytes]:
    return {n: hashlib.sha256(f"mobman-hil test key {n}".encode()).digest() for n in names}


def accepted(r: Frame | Rejection) -> Frame:
    assert isinstance(r, Frame), r
    return r


def rejected(r: Frame | Rejection, reason: Reason) -> Rejection:
    assert isinstance(r, Rejection) and r.reason is reason, r
    return r


def test_protocol_constants_are_the_contract() -> None:
    assert COUNTER_MODULO == 2 ** CONTRACT.by_name["VALVE_CMD"].get_signal_by_name("COUNTER").length == 16
    assert {"CRC", "COUNTER", "MAC"} == PROTOCOL_SIGNALS
    assert RESYNC_RUN == 3


# -- ranges -------------------------------------------------------------------------------------------------
def test_a_float_signal_is_range_checked_physically() -> None:
    s = Signal(
        "X",
        0,
        32,
        conversion=BaseConversion.factory(scale=1, offset=0, is_float=True),
        minimum=-1.5,
        maximum=2.5,
    )
    r = _Range.of(s)
    assert (r.raw_lo, r.raw_hi) == (None, None)
    assert r.contains(-1.5) and r.contains(2.5) and r.contains(0.0)
    assert not r.contains(-1.5000001) and not r.contains(2.5000001)


def test_a_scale_zero_signal_is_range_checked_physically() -> None:
    s = Signal("Y", 0, 8, conversion=BaseConversion.factory(scale=0, offset=3), minimum=2, maximum=4)
    r = _Range.of(s)
    assert (r.raw_lo, r.raw_hi) == (None, None)
    assert (
        r.contains(3.0)
        and r.contains(2.0)
        and r.contains(4.0)
        and not r.contains(4.5)
        and not r.contains(1.5)
    )


def test_an_integer_signal_is_range_checked_in_raw_counts() -> None:
    """VALVE_J1: 0.1 % per count, [-100, 100] %: counts -1000..1000, one count beyond is out."""
    r = _Range.of(CONTRACT.by_name["VALVE_CMD"].get_signal_by_name("VALVE_J1"))
    assert (r.raw_lo, r.raw_hi) == (-1000, 1000)
    assert r.contains(100.0) and r.contains(-100.0)
    assert r.contains(1000 * 0.1) and r.contains(100.04)  # the limit's count, whatever the float product
    assert not r.contains(100.1) and not r.contains(-100.1) and not r.contains(100.06)


def test_negative_scale_limits_are_ordered() -> None:
    s = Signal(
        "Z",
        0,
        8,
        is_signed=True,
        conversion=BaseConversion.factory(scale=-0.5, offset=1),
        minimum=-2,
        maximum=3,
    )
    r = _Range.of(s)
    assert (r.raw_lo, r.raw_hi) == (-4, 6)  # (3 - 1) / -0.5 = -4, (-2 - 1) / -0.5 = 6
    assert r.contains(-2.0) and r.contains(3.0) and not r.contains(3.5) and not r.contains(-2.5)


# -- encode ------------------------------------------------------------------------------------------------
def test_encode_refuses_a_value_outside_the_contract() -> None:
    tx = Codec("CTRL", keys=keys_for("VALVE_CMD"))
    with pytest.raises(EncodeError, match=r"^VALVE_CMD: ") as info:
        tx.encode("VALVE_CMD", valve(j1=120.0))
    assert info.value.__cause__ is None and info.value.__suppress_context__


def status() -> dict[str, float]:
    """CTRL_STATUS with every application signal at its minimum."""
    return {
        s.name: float(s.minimum or 0)
        for s in CONTRACT.by_name["CTRL_STATUS"].signals
        if s.name not in PROTOCOL_SIGNALS
    }


def test_unsecured_counter_runs_modulo_16_per_message() -> None:
    tx = Codec("CTRL")
    rx = Codec(None, require_auth=False)
    counters = []
    for _ in range(COUNTER_MODULO + 2):
        f = accepted(rx.decode(tx.encode("CTRL_STATUS", status())))
        counters.append(int(f.values["COUNTER"]))
        assert f.lost == 0
    assert counters == [*range(16), 0, 1]
    assert accepted(rx.decode(tx.encode("VALVE_CMD", valve()))).values["COUNTER"] == 0  # its own counter


def test_the_mac_is_hmac_sha256_of_data_id_payload_and_freshness() -> None:
    """SecOC by hand: HMAC-SHA256(key, data id (16 bit) | authentic payload | freshness (64 bit)), first 16 bits."""
    keys = keys_for("VALVE_CMD")
    tx = Codec("CTRL", keys=keys)
    for k in range(3):
        m = tx.encode("VALVE_CMD", valve(j1=10.0 * k))
        fv = (1 << 32) | k  # trip 1 (a fresh store), count k
        data = bytes(m.data)
        auth = (32).to_bytes(2, "big") + data[:6] + fv.to_bytes(8, "big")
        mac = int.from_bytes(hmac.new(keys["VALVE_CMD"], auth, hashlib.sha256).digest()[:2], "big")
        assert int.from_bytes(data[6:8], "little") == mac
        assert data[1] & 0x0F == k  # the COUNTER is the freshness value's low bits


# -- decode: the cases that need a crafted frame ---------------------------------------------------------------
def test_a_payload_cantools_cannot_decode_is_a_rejection_not_an_exception(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    contract = Contract()
    tx, rx = Codec("OPER", contract=contract), Codec("CTRL", contract=contract, require_auth=False)
    m = tx.encode("ESTOP", {"ESTOP_ACTIVE": 1})

    def broken(*_a: Any, **_k: Any) -> None:
        raise ValueError("no such choice")

    monkeypatch.setattr(contract.by_name["ESTOP"], "decode", broken)
    r = rejected(rx.decode(m), Reason.DECODE_ERROR)
    assert (r.name, r.detail, r.frame_id) == ("ESTOP", "no such choice", 16)
    assert rx.stats[("ESTOP", "decode_error")] == 1 and not rx.accepted


def secured_frame(tx: Codec, values: dict[str, float]) -> can.Message:
    """A VALVE_CMD with a valid CRC and MAC whatever its values (the encoder would refuse out of range)."""
    msg = tx.contract.by_name["VALVE_CMD"]
    fv = tx._fv_tx["VALVE_CMD"].next()
    sig = {**values, "COUNTER": fv & 0xF, "CRC": 0, "MAC": 0}
    data = tx._e2e["VALVE_CMD"].apply(msg.encode(sig, strict=False))
    sig["CRC"], sig["MAC"] = data[0], tx._mac(msg, bytes(data), fv)
    return can.Message(arbitration_id=msg.frame_id, data=msg.encode(sig, strict=False), is_extended_id=False)


def test_an_authentic_secured_frame_out_of_range_is_rejected_and_leaves_no_trace() -> None:
    keys = keys_for("VALVE_CMD")
    tx, rx = Codec("CTRL", keys=keys), Codec("VALVE", keys=keys)
    accepted(rx.decode(secured_frame(tx, valve(j1=10.0))))
    r = rejected(rx.decode(secured_frame(tx, valve(j1=102.3))), Reason.OUT_OF_RANGE)
    assert r.detail == "VALVE_J1=102.3 outside [-100, 100]"
    f = accepted(rx.decode(secured_frame(tx, valve(j1=-20.0))))
    assert f.values["VALVE_J1"] == pytest.approx(-20.0)
    assert rx.accepted["VALVE_CMD"] == 2 and rx.stats[("VALVE_CMD", "out_of_range")] == 1


def test_secured_frames_in_sequence_lose_nothing() -> None:
    keys = keys_for("VALVE_CMD")
    tx, rx = Codec("CTRL", keys=keys), Codec("VALVE", keys=keys)
    for _ in range(20):
        assert accepted(rx.decode(tx.encode("VALVE_CMD", valve()))).lost == 0
    assert not rx.lost and rx.accepted["VALVE_CMD"] == 20


# -- what the codec reports ------------------------------------------------------------------------------------
def test_auth_state_per_secured_message_received() -> None:
    keys = keys_for("VALVE_CMD", "OPERATOR_CMD")
    tx, rx = Codec("CTRL", keys=keys), Codec("VALVE", keys=keys)
    fresh = {"synced": False, "attack": False, "attacks": 0, "failures": 0, "trip": 0}
    assert rx.auth_state() == {"VALVE_CMD": fresh}
    for _ in range(2):
        accepted(rx.decode(tx.encode("VALVE_CMD", valve())))
    assert rx.auth_state() == {"VALVE_CMD": {**fresh, "synced": True, "trip": 1}}
    forged = Codec("CTRL", keys=keys_for("OTHER")).encode("VALVE_CMD", valve())
    for _ in range(3):
        rejected(rx.decode(forged), Reason.BAD_MAC)
    assert rx.auth_state() == {
        "VALVE_CMD": {"synced": True, "attack": True, "attacks": 1, "failures": 3, "trip": 1}
    }
    assert Codec("VALVE").auth_state() == {}  # no key, nothing authenticated


def test_rejection_totals_leave_out_frames_not_meant_for_this_node() -> None:
    tx = Codec(("CTRL", "OPER"))
    rx = Codec("VALVE", require_auth=False)
    rejected(rx.decode(tx.encode("CTRL_STATUS", status())), Reason.NOT_CONSUMED)
    rejected(rx.decode(tx.encode("CTRL_STATUS", status())), Reason.NOT_CONSUMED)
    rejected(
        rx.decode(can.Message(arbitration_id=0x7FF, data=b"\0", is_extended_id=False)), Reason.UNKNOWN_ID
    )
    m = tx.encode("ESTOP", {"ESTOP_ACTIVE": 0})
    accepted(rx.decode(m))
    rejected(rx.decode(m), Reason.COUNTER_REPEATED)
    assert rx.rejected_total == 2  # the unknown id and the repeat
    assert rx.rejected_by_reason() == {"not_consumed": 2, "unknown_id": 1, "counter_repeated": 1}
    assert rx.stats[("0x7FF", "unknown_id")] == 1 and rx.stats[("CTRL_STATUS", "not_consumed")] == 2


def test_decode_values_is_what_a_receiver_sees() -> None:
    tx = Codec("CTRL", keys=keys_for("VALVE_CMD"))
    seen = tx.decode_values("VALVE_CMD", {"VALVE_J1": 12.34, "ACTIVE": 1})
    assert seen["VALVE_J1"] == pytest.approx(12.3) and seen["ACTIVE"] == 1.0
    assert seen["VALVE_J2"] == 0.0 and seen["VALVE_J3"] == 0.0  # missing signals read 0
    assert set(seen) == {s.name for s in CONTRACT.by_name["VALVE_CMD"].signals}
    assert decode_values(CONTRACT, "ESTOP", {"ESTOP_ACTIVE": 1})["ESTOP_ACTIVE"] == 1.0
    assert tx._rx_counter == {} and tx._tx_counter == {}  # nothing of the codec moved


# -- the codec a program builds from [security] ------------------------------------------------------------------
def test_secoc_mode_loads_the_keys_and_persists_the_trips(tmp_path: Path) -> None:
    key_file = generate_keys(tmp_path / "keys.toml", ["VALVE_CMD", "OPERATOR_CMD"])
    sec = SecurityConfig(mode="secoc", key_file=key_file, state_dir=tmp_path / "state")
    keys, store, require_auth = security_parts(sec, "ctrl.json")
    assert set(keys) == {"VALVE_CMD", "OPERATOR_CMD"} and all(len(k) == 32 for k in keys.values())
    assert store.path == tmp_path / "state" / "ctrl.json" and require_auth
    tx = codec_from_security(sec, "CTRL", "ctrl.json")
    rx = codec_from_security(sec, "VALVE", "valve.json", consume=["VALVE_CMD"])
    assert tx.require_auth and rx.consumed == {"VALVE_CMD"}
    for _ in range(2):
        accepted(rx.decode(tx.encode("VALVE_CMD", valve())))
    assert TripStore(tmp_path / "state" / "ctrl.json").get("VALVE_CMD") == 1
    assert TripStore(tmp_path / "state" / "valve.json").get("VALVE_CMD") == 1


def test_off_mode_has_no_keys_and_requires_no_authentication() -> None:
    keys, store, require_auth = security_parts(SecurityConfig(mode="off"), "ctrl.json")
    assert keys == {} and store.path is None and not require_auth
    rx = codec_from_security(SecurityConfig(mode="off"), "CTRL", "ctrl.json")
    assert not rx.require_auth and rx.keys == {}


def test_a_key_file_others_can_read_is_a_config_error(tmp_path: Path) -> None:
    key_file = generate_keys(tmp_path / "keys.toml", ["VALVE_CMD"])
    key_file.chmod(0o644)
    with pytest.raises(ConfigError, match="accessible by group or others"):
        security_parts(SecurityConfig(mode="secoc", key_file=key_file), "ctrl.json")


# -- configuration of a codec -----------------------------------------------------------------------------------
def test_reason_names_are_the_counted_keys() -> None:
    """Stats and reports count by these strings (docs/reliability.md: bad_crc, unsynced, bad_mac, ...)."""
    assert {r.value for r in Reason} == {r.name.lower() for r in Reason}
    assert all(r.value == r.name.lower() for r in Reason)


def test_the_default_counter_window_is_four() -> None:
    for delta, ok in ((4, True), (5, False)):
        tx, rx = Codec("OPER"), Codec("CTRL", require_auth=False)  # the default max_counter_delta
        accepted(rx.decode(tx.encode("ESTOP", {"ESTOP_ACTIVE": 0})))
        for _ in range(delta - 1):
            tx.encode("ESTOP", {"ESTOP_ACTIVE": 0})
        r = rx.decode(tx.encode("ESTOP", {"ESTOP_ACTIVE": 0}))
        assert isinstance(r, Frame) is ok, delta
        if ok:
            assert accepted(r).lost == 3


def test_what_a_codec_consumes() -> None:
    everything = set(CONTRACT.info)
    assert Codec(None).consumed == everything and Codec(None).node is None
    both = Codec(("CTRL", "VALVE"))
    assert both.node == "CTRL+VALVE"
    assert both.consumed == set(CONTRACT.receives("CTRL")) | set(CONTRACT.receives("VALVE"))
    assert Codec("CTRL", consume=["ESTOP"]).consumed == {"ESTOP"}
    assert Codec(["CTRL"]).consumed == set(CONTRACT.receives("CTRL")) == Codec("CTRL").consumed
    r = rejected(
        Codec(("ENC", "INCL")).decode(Codec("CTRL").encode("CTRL_STATUS", status())), Reason.NOT_CONSUMED
    )
    assert r.detail == "ENC+INCL does not read CTRL_STATUS"


def test_a_secured_message_without_a_key() -> None:
    """No key: NO_KEY when authentication is required, else the counter decides (SecOC off)."""
    tx = Codec("CTRL")  # no key: MAC 0, plain counter
    strict, lax = Codec("VALVE"), Codec("VALVE", require_auth=False)
    m = tx.encode("VALVE_CMD", valve())
    r = rejected(strict.decode(m), Reason.NO_KEY)
    assert r.detail == "no key for VALVE_CMD"
    assert accepted(lax.decode(m)).values["MAC"] == 0
    rejected(lax.decode(m), Reason.COUNTER_REPEATED)


def test_a_keyed_receiver_authenticates_even_when_not_required() -> None:
    keys = keys_for("VALVE_CMD")
    rx = Codec("VALVE", keys=keys, require_auth=False)
    rejected(rx.decode(Codec("CTRL").encode("VALVE_CMD", valve())), Reason.UNSYNCED)  # unkeyed sender
    rx2 = Codec("VALVE", keys=keys)
    forged = Codec("CTRL", keys=keys_for("OTHER"))  # a key for another message only: VALVE_CMD unkeyed
    rejected(rx2.decode(forged.encode("VALVE_CMD", valve())), Reason.UNSYNCED)


def test_bad_frames_never_touch_the_counters() -> None:
    tx, rx = Codec("OPER"), Codec("CTRL", require_auth=False)
    accepted(rx.decode(tx.encode("ESTOP", {"ESTOP_ACTIVE": 0})))
    good = tx.encode("ESTOP", {"ESTOP_ACTIVE": 0})
    bad_crc = can.Message(
        arbitration_id=16, data=bytes([good.data[0] ^ 1, *good.data[1:]]), is_extended_id=False
    )
    rejected(rx.decode(bad_crc), Reason.BAD_CRC)
    short = can.Message(arbitration_id=16, data=bytes(good.data[:1]), is_extended_id=False)
    r = rejected(rx.decode(short), Reason.WRONG_DLC)
    assert r.detail == "1 bytes, expected 2"
    assert accepted(rx.decode(good)).lost == 0


# -- what a decoded frame and a rejection carry -------------------------------------------------------------------
def test_frames_and_rejections_are_values_that_cannot_be_changed() -> None:
    import dataclasses

    f = Frame("ESTOP", {"ESTOP_ACTIVE": 1.0}, 2.5)
    assert f.lost == 0  # a frame made elsewhere (replay, tests) reports no gap
    r = Rejection(Reason.BAD_CRC, 16, "ESTOP", "x", 2.5)
    rng = _Range.of(CONTRACT.by_name["VALVE_CMD"].get_signal_by_name("VALVE_J1"))
    for obj, field in ((f, "lost"), (r, "detail"), (rng, "hi")):
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(obj, field, 1)


def test_a_signal_without_both_limits_has_no_range() -> None:
    from hil.codec import _has_range

    conv = BaseConversion.factory(scale=1, offset=0)
    assert _has_range(Signal("A", 0, 8, conversion=conv, minimum=0, maximum=5))
    assert not _has_range(Signal("B", 0, 8, conversion=conv, minimum=0, maximum=None))
    assert not _has_range(Signal("C", 0, 8, conversion=conv, minimum=None, maximum=5))
    assert not _has_range(Signal("D", 0, 8, conversion=conv))


def test_frames_and_rejections_keep_the_receive_time() -> None:
    tx, rx = Codec("OPER"), Codec("CTRL", require_auth=False)
    m = tx.encode("ESTOP", {"ESTOP_ACTIVE": 0})
    m.timestamp = 12.25
    assert accepted(rx.decode(m)).timestamp == 12.25
    m.timestamp = 12.5
    assert rejected(rx.decode(m), Reason.COUNTER_REPEATED).timestamp == 12.5


def raw(fid: int, data: bytes, **kw: Any) -> can.Message:
    return can.Message(arbitration_id=fid, data=data, is_extended_id=kw.pop("is_extended_id", False), **kw)


def test_each_rejection_says_what_was_wrong() -> None:
    """The detail line an operator reads in the journal, for every reason."""
    keys = keys_for("VALVE_CMD")
    rx = Codec("VALVE", keys=keys)
    tx = Codec("CTRL", keys=keys)
    assert rejected(rx.decode(raw(0x20, bytes(8), is_extended_id=True)), Reason.BAD_FRAME_TYPE).detail == (
        "not a classic data frame"
    )
    assert rejected(rx.decode(raw(0x7F0, bytes(8))), Reason.UNKNOWN_ID).detail == "id 0x7F0 is not in the DBC"
    assert rejected(rx.decode(raw(0x20, bytes(8))), Reason.BAD_CRC).detail == "E2E profile 2 CRC mismatch"
    m = tx.encode("VALVE_CMD", valve())
    forged = Codec("CTRL", keys=keys_for("OTHER")).encode("VALVE_CMD", valve())
    assert rejected(rx.decode(forged), Reason.UNSYNCED).detail == "no later trip authenticates"
    accepted(rx.decode(m))
    assert rejected(rx.decode(forged), Reason.BAD_MAC).detail == "authenticator mismatch"
    assert rejected(rx.decode(m), Reason.FRESHNESS_REUSED).detail == "freshness value already used"
    store = TripStore(None)
    store.set("VALVE_CMD", 1)
    restarted = Codec("CTRL", keys=keys, trip_store=store)  # the sender's next trip: unexpected, pending
    assert rejected(rx.decode(restarted.encode("VALVE_CMD", valve())), Reason.AUTH_PENDING).detail == (
        "new trip not yet confirmed"
    )
    assert rx.auth_state()["VALVE_CMD"]["attack"]  # three failures in the window: reported ...
    accepted(rx.decode(tx.encode("VALVE_CMD", valve())))  # ... and no lock-out: the genuine sender goes on
    otx, orx = Codec("OPER"), Codec("CTRL", require_auth=False)
    e = otx.encode("ESTOP", {"ESTOP_ACTIVE": 0})
    accepted(orx.decode(e))
    assert rejected(orx.decode(e), Reason.COUNTER_REPEATED).detail == "counter 0 repeated"
    for _ in range(6):
        otx.encode("ESTOP", {"ESTOP_ACTIVE": 0})
    jump = otx.encode("ESTOP", {"ESTOP_ACTIVE": 0})
    assert rejected(orx.decode(jump), Reason.COUNTER_JUMP).detail == "counter 0 -> 7"


def test_a_sender_restarting_at_counter_zero_is_followed_after_three_in_sequence() -> None:
    tx, rx = Codec("OPER"), Codec("CTRL", require_auth=False)
    for _ in range(11):
        accepted(rx.decode(tx.encode("ESTOP", {"ESTOP_ACTIVE": 0})))  # counters 0..10
    restarted = Codec("OPER")  # counts from 0 again: 6 ahead of 10, a jump
    rejected(rx.decode(restarted.encode("ESTOP", {"ESTOP_ACTIVE": 0})), Reason.COUNTER_JUMP)  # 0
    rejected(rx.decode(restarted.encode("ESTOP", {"ESTOP_ACTIVE": 0})), Reason.COUNTER_JUMP)  # 1
    f = accepted(rx.decode(restarted.encode("ESTOP", {"ESTOP_ACTIVE": 0})))  # 2: three in sequence
    assert f.values["COUNTER"] == 2 and f.lost == 0


def test_losses_add_up_per_message() -> None:
    tx, rx = Codec("OPER"), Codec("CTRL", require_auth=False)
    accepted(rx.decode(tx.encode("ESTOP", {"ESTOP_ACTIVE": 0})))
    for gap in (2, 3):
        for _ in range(gap):
            tx.encode("ESTOP", {"ESTOP_ACTIVE": 0})
        assert accepted(rx.decode(tx.encode("ESTOP", {"ESTOP_ACTIVE": 0}))).lost == gap
    assert rx.lost["ESTOP"] == 5


def test_rejections_by_reason_add_up_over_messages() -> None:
    rx = Codec("CTRL", require_auth=False)
    rx.decode(raw(0x10, bytes(2)))  # ESTOP, bad CRC
    rx.decode(raw(0x30, bytes(8)))  # JOINT_ENCODERS, bad CRC
    rx.decode(raw(0x30, bytes(8)))
    assert rx.rejected_by_reason() == {"bad_crc": 3}
    assert rx.rejected_total == 3


def test_decode_values_refuses_what_the_contract_does_not_allow_and_gives_numbers() -> None:
    with pytest.raises(Exception, match="VALVE_J1"):
        decode_values(CONTRACT, "VALVE_CMD", {"VALVE_J1": 150.0})
    seen = decode_values(CONTRACT, "OPERATOR_CMD", {"LAW": 1, "SENSING": 4, "ENABLE": 1})
    assert (seen["LAW"], seen["SENSING"], seen["ENABLE"]) == (1.0, 4.0, 1.0)  # enums as their numbers
    assert all(type(v) is float for v in seen.values())


# -- the genuine sender behind a jump, and the TX allowlist -------------------------------------------------------
def test_the_genuine_stream_behind_a_jump_is_followed_again_without_a_loss() -> None:
    """A frame accepted far ahead (a forger's chance match of an in-step value, docs/reliability.md) must not
    make the receiver refuse the genuine sender: its next frame, among the counts jumped over, brings it back."""
    keys = keys_for("VALVE_CMD")
    tx, rx = Codec("CTRL", keys=keys), Codec("VALVE", keys=keys)
    frames = [tx.encode("VALVE_CMD", valve()) for _ in range(21)]  # counts 0..20 of trip 1
    accepted(rx.decode(frames[0]))
    accepted(rx.decode(frames[1]))
    assert accepted(rx.decode(frames[20])).lost == 18  # the value ahead: counts 2..19 jumped over
    assert accepted(rx.decode(frames[2])).lost == 0  # the genuine stream: accepted, back at count 2
    assert accepted(rx.decode(frames[3])).lost == 0
    assert rx.auth_state()["VALVE_CMD"]["failures"] == 0


def test_a_codec_sends_only_what_the_dbc_lets_its_nodes_send() -> None:
    ctrl, tool = Codec("CTRL"), Codec(None)
    assert ctrl.may_send("VALVE_CMD") and ctrl.may_send("CTRL_STATUS")
    assert not ctrl.may_send("JOINT_ENCODERS") and not ctrl.may_send("ESTOP")
    assert all(tool.may_send(n) for n in CONTRACT.info)  # a tool without a node may write anything
    assert Codec(("ENC", "VALVE")).sends == {"JOINT_ENCODERS", "PLANT_STATUS"}


def test_check_sends_passes_the_senders_and_refuses_each_misconfiguration_with_one_line() -> None:
    from hil.codec_setup import check_sends

    check_sends(CONTRACT, ("CTRL",), ("VALVE_CMD", "CTRL_STATUS"), "x")
    check_sends(CONTRACT, ("ENC", "VALVE"), ("JOINT_ENCODERS", "PLANT_STATUS"), "x")  # any of the nodes
    check_sends(CONTRACT, ("CTRL",), (), "x")
    nodes = "CTRL, ENC, INCL, USND, VALVE, OPER, BENCH"
    for args, line in (
        ((("CTRL", "NOPE"), ("VALVE_CMD",)), f"x: node 'NOPE' is not in the DBC (one of {nodes})"),
        ((("CTRL",), ("VALVE_CMD", "NO_SUCH")), "x: message 'NO_SUCH' is not in the DBC"),
        (
            (("CTRL", "OPER"), ("ESTOP", "JOINT_ENCODERS")),
            "x: CTRL+OPER may not send JOINT_ENCODERS (DBC sender: ENC)",
        ),
    ):
        with pytest.raises(ConfigError) as exc:
            check_sends(CONTRACT, *args, "x")
        assert str(exc.value) == line


def test_a_message_with_several_dbc_senders_names_them_all_in_the_refusal(tmp_path: Path) -> None:
    """BO_TX_BU_ gives BENCH_SYNC a second sender (OPER): either node may send it, any other is refused with
    the one line naming both senders."""
    from hil.codec import NotASenderError
    from hil.codec_setup import check_sends

    dbc = tmp_path / "two_senders.dbc"
    dbc.write_text(CONTRACT.path.read_text() + "\nBO_TX_BU_ 1024 : BENCH,OPER;\n")
    contract = Contract(dbc)
    assert contract.info["BENCH_SYNC"].senders == ("BENCH", "OPER")
    check_sends(contract, ("OPER",), ("BENCH_SYNC", "ESTOP"), "x")
    with pytest.raises(ConfigError) as exc:
        check_sends(contract, ("CTRL",), ("BENCH_SYNC",), "x")
    assert str(exc.value) == "x: CTRL may not send BENCH_SYNC (DBC sender: BENCH, OPER)"
    with pytest.raises(NotASenderError) as info:
        Codec("CTRL", contract=contract).encode("BENCH_SYNC", {})
    assert str(info.value) == "CTRL may not send BENCH_SYNC (DBC sender: BENCH, OPER)"
    assert Codec("OPER", contract=contract).may_send("BENCH_SYNC")


def test_a_message_not_in_the_dbc_is_refused_naming_no_sender() -> None:
    from hil.codec import NotASenderError

    with pytest.raises(NotASenderError) as info:
        Codec("CTRL").encode("NO_SUCH", {})
    assert str(info.value) == "CTRL may not send NO_SUCH (DBC sender: none)"
