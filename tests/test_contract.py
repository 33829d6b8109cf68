"""The bus contract (dbc/): loadable by the standard tools and complete in the ways the issue demands."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cantools
import pytest
from cantools.database.can import Database, Message

from hil.contract import Contract

REPO = Path(__file__).resolve().parents[1]
DBC_DIR = REPO / "dbc"
DBC_FILES = sorted(p for p in DBC_DIR.iterdir() if p.is_file())
PROTOCOL = ("CRC", "COUNTER", "MAC")


def _raw_db() -> Database:
    """The DBC through plain cantools, without hil.contract in between."""
    db = cantools.database.load_file(str(DBC_DIR / "mobile_manipulator.dbc"), strict=True)
    assert isinstance(db, Database)
    return db


DB = _raw_db()
MESSAGES = sorted(DB.messages, key=lambda m: m.frame_id)
IDS = [m.name for m in MESSAGES]


def _attr(msg: Message, name: str) -> object:
    assert msg.dbc is not None and DB.dbc is not None
    if name in msg.dbc.attributes:
        return msg.dbc.attributes[name].value
    return DB.dbc.attribute_definitions[name].default_value


def _bench_only(msg: Message) -> bool:
    return _attr(msg, "BenchOnly") in (1, "Yes")


def test_dbc_dir_has_files() -> None:
    assert DBC_FILES, "dbc/ is empty"


@pytest.mark.parametrize("path", DBC_FILES, ids=[p.name for p in DBC_FILES])
def test_cantools_dump_loads_every_file(path: Path) -> None:
    r = subprocess.run(
        [sys.executable, "-m", "cantools", "dump", str(path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    # the dump lists every message of the file
    db = cantools.database.load_file(str(path))
    assert isinstance(db, Database)
    for m in db.messages:
        assert f"Name:           {m.name}" in r.stdout


def test_contract_is_classic_can_standard_ids() -> None:
    assert DB.dbc is not None
    assert DB.dbc.attributes["Baudrate"].value == 1_000_000
    for m in MESSAGES:
        assert not m.is_extended_frame, m.name
        assert not m.is_fd, m.name
        assert 0 < m.frame_id <= 0x7FF, m.name
        assert 1 <= m.length <= 8, m.name


@pytest.mark.parametrize("msg", MESSAGES, ids=IDS)
def test_e2e_profile2_signal_positions(msg: Message) -> None:
    """AUTOSAR E2E profile 2: CRC in byte 0 (bits 0-7), COUNTER in the low nibble of byte 1 (bits 8-11)."""
    crc = msg.get_signal_by_name("CRC")
    counter = msg.get_signal_by_name("COUNTER")
    for s, start, length in ((crc, 0, 8), (counter, 8, 4)):
        assert (s.start, s.length, s.byte_order, s.is_signed) == (start, length, "little_endian", False)
        assert (s.scale, s.offset) == (1, 0)
    # no other signal overlaps the protocol bits
    for s in msg.signals:
        if s.name not in ("CRC", "COUNTER"):
            assert s.start >= 12, f"{msg.name}.{s.name} overlaps CRC/COUNTER"


@pytest.mark.parametrize("msg", MESSAGES, ids=IDS)
def test_e2e_data_id_list(msg: Message) -> None:
    ids = [int(x, 0) for x in str(_attr(msg, "E2EDataIDList")).split(",")]
    assert len(ids) == 16 and len(set(ids)) == 16
    assert all(0 <= i <= 0xFF for i in ids)
    payload = int(str(_attr(msg, "E2EPayloadLength"))) or msg.length
    assert 2 <= payload <= msg.length


def test_no_two_messages_share_e2e_data_ids() -> None:
    seen: dict[int, str] = {}
    for m in MESSAGES:
        for i in (int(x, 0) for x in str(_attr(m, "E2EDataIDList")).split(",")):
            assert i not in seen, f"data id 0x{i:02X} of {m.name} also used by {seen[i]}"
            seen[i] = m.name
    assert len(seen) == 16 * len(MESSAGES)


@pytest.mark.parametrize("msg", MESSAGES, ids=IDS)
def test_secoc_layout(msg: Message) -> None:
    """A secured message carries its MAC right after the authentic payload; others carry none."""
    payload = int(str(_attr(msg, "SecOCPayloadLength")))
    names = {s.name for s in msg.signals}
    if not payload:
        assert "MAC" not in names
        return
    mac = msg.get_signal_by_name("MAC")
    bits = int(str(_attr(msg, "SecOCAuthTxBitLength")))
    assert bits >= 16
    assert (mac.start, mac.length, mac.byte_order) == (8 * payload, bits, "little_endian")
    assert 8 * payload + bits <= 8 * msg.length
    assert int(str(_attr(msg, "E2EPayloadLength"))) == payload  # CRC over the authentic payload only
    for s in msg.signals:
        if s.name != "MAC":
            assert s.start + s.length <= 8 * payload, f"{msg.name}.{s.name} is outside the authentic payload"


def test_safety_commands_are_secured() -> None:
    secured = {m.name for m in MESSAGES if int(str(_attr(m, "SecOCPayloadLength")))}
    assert secured == {"VALVE_CMD", "OPERATOR_CMD"}


@pytest.mark.parametrize("msg", MESSAGES, ids=IDS)
def test_cycle_time_comment_senders_receivers(msg: Message) -> None:
    assert DB.dbc is not None
    nodes = {n.name for n in DB.nodes}
    assert msg.cycle_time is not None and msg.cycle_time > 0, msg.name
    assert msg.comment and len(msg.comment) > 10, msg.name
    assert msg.senders and set(msg.senders) <= nodes
    for s in msg.signals:
        assert s.receivers, f"{msg.name}.{s.name} has no receiver"
        assert set(s.receivers) <= nodes, f"{msg.name}.{s.name}: unknown receiver"
        assert msg.senders[0] not in s.receivers, f"{msg.name}: the sender receives its own signal"


@pytest.mark.parametrize("msg", MESSAGES, ids=IDS)
def test_units_and_ranges(msg: Message) -> None:
    """Every signal has a [min, max] its raw bits can hold; every scaled (physical) signal has a unit."""
    for s in msg.signals:
        where = f"{msg.name}.{s.name}"
        assert s.minimum is not None and s.maximum is not None, where
        assert s.minimum < s.maximum, where
        raw_lo = -(2 ** (s.length - 1)) if s.is_signed else 0
        raw_hi = 2 ** (s.length - 1) - 1 if s.is_signed else 2**s.length - 1
        assert raw_lo * s.scale + s.offset <= s.minimum + abs(s.scale) / 2, f"{where}: min not representable"
        assert raw_hi * s.scale + s.offset >= s.maximum - abs(s.scale) / 2, f"{where}: max not representable"
        if s.name in PROTOCOL:
            continue
        physical = s.scale != 1 or s.offset != 0
        if physical:
            assert s.unit, f"{where}: physical signal without a unit"
        else:  # counts, flags and enums: unitless integers
            assert not s.unit, f"{where}: a unit on an integer signal"
            assert float(s.minimum).is_integer() and float(s.maximum).is_integer(), where
        if s.choices:
            assert set(s.choices) == set(range(int(s.minimum), int(s.maximum) + 1)), where


def test_physical_signals_have_the_expected_units() -> None:
    units = {(m.name, s.name): s.unit for m in MESSAGES for s in m.signals}
    assert units[("JOINT_ENCODERS", "Q1")] == "rad"
    assert units[("INCLINOMETER", "PITCH")] == "rad"
    assert units[("ULTRASONIC", "RANGE")] == "m"
    assert units[("VALVE_CMD", "VALVE_J2")] == "%"
    assert units[("BENCH_VEH_RATE", "WZ")] == "rad/s"


def test_encoder_resolution_at_reach() -> None:
    """One encoder count moves the end-effector by less than 0.1 mm at the 1.9 m reach (issue 2)."""
    enc = DB.get_message_by_name("JOINT_ENCODERS")
    for name in ("Q1", "Q2", "Q3"):
        s = enc.get_signal_by_name(name)
        assert s.length >= 17
        assert s.scale * 1.9 < 1e-4
        # and the range covers a full turn
        assert s.maximum is not None and s.minimum is not None
        assert s.maximum - s.minimum >= 2 * 3.14159 - 2 * s.scale


@pytest.mark.parametrize("msg", MESSAGES, ids=IDS)
def test_bench_only_comment(msg: Message) -> None:
    assert msg.comment is not None
    if _bench_only(msg):
        assert "BENCH-ONLY" in msg.comment, msg.name
        assert msg.senders == ["BENCH"]
    else:
        assert "BENCH-ONLY" not in msg.comment, msg.name
        assert "BENCH" not in msg.senders


def test_bench_only_set() -> None:
    bench = {m.name for m in MESSAGES if _bench_only(m)}
    assert bench == {
        "BENCH_SYNC",
        "BENCH_EE_POS",
        "BENCH_EE_VEL",
        "BENCH_VEH_POS",
        "BENCH_VEH_ATT",
        "BENCH_VEH_VEL",
        "BENCH_VEH_RATE",
    }


def test_ids_ordered_by_criticality() -> None:
    by_id = [m.name for m in MESSAGES]
    assert by_id[0] == "ESTOP", "e-stop must win arbitration"
    assert by_id[1] == "VALVE_CMD"
    ids = {m.name: m.frame_id for m in MESSAGES}
    sensors = [ids[n] for n in ("JOINT_ENCODERS", "INCLINOMETER", "ULTRASONIC")]
    status = [ids[n] for n in ("PLANT_STATUS", "CTRL_STATUS")]
    assert max(sensors) < min(status)
    deployable = [m.frame_id for m in MESSAGES if not _bench_only(m)]
    bench = [m.frame_id for m in MESSAGES if _bench_only(m)]
    assert max(deployable) < min(bench), "bench-only frames must lose arbitration to every real frame"
    assert len(set(ids.values())) == len(ids)


def test_contract_matches_raw_dbc() -> None:
    """hil.contract reads the same attributes plain cantools sees."""
    c = Contract()
    assert set(c.info) == {m.name for m in MESSAGES}
    for m in MESSAGES:
        info = c.info[m.name]
        assert info.frame_id == m.frame_id and info.length == m.length
        assert info.cycle_time_s == pytest.approx(m.cycle_time / 1000.0)  # type: ignore[operator]
        assert info.bench_only == _bench_only(m)
        assert info.secured == bool(int(str(_attr(m, "SecOCPayloadLength"))))
        assert info.receivers == frozenset(r for s in m.signals for r in s.receivers)
        autosar = c.by_name[m.name].autosar
        assert autosar is not None and autosar.e2e is not None
        assert autosar.e2e.data_ids == [int(x, 0) for x in str(_attr(m, "E2EDataIDList")).split(",")]
    assert set(c.receives("CTRL")) >= {
        "ESTOP",
        "JOINT_ENCODERS",
        "INCLINOMETER",
        "ULTRASONIC",
        "OPERATOR_CMD",
    }
    assert set(c.sends("CTRL")) == {"VALVE_CMD", "CTRL_STATUS"}


def test_contract_refuses_a_message_without_e2e(tmp_path: Path) -> None:
    text = (DBC_DIR / "mobile_manipulator.dbc").read_text()
    broken = "\n".join(
        line for line in text.splitlines() if not line.startswith('BA_ "E2EDataIDList" BO_ 72 ')
    )
    path = tmp_path / "broken.dbc"
    path.write_text(broken)
    with pytest.raises(ValueError, match="ULTRASONIC has no E2EDataIDList"):
        Contract(path)
