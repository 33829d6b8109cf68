"""hil/contract.py against the DBC text itself (read here with a regex, not through cantools) and the
e-stop release rule: every value the contract hands the codec, the controller and the valve unit.

Targeted tests of hil/contract.py for `make coverage` and `make mutate` (tools/safety_quality.py).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

import hil.contract as contract_module
from hil.contract import DBC_NAME, ESTOP_RELEASE_S, FRESHNESS_BITS, Contract, EstopLatch, default_dbc_path

REPO = Path(__file__).resolve().parents[2]
DBC = REPO / "dbc" / DBC_NAME
TEXT = DBC.read_text()


def raw_attr(name: str) -> dict[int, str]:
    """`BA_ "name" BO_ <id> <value>;` of the DBC text, by frame id (quotes stripped)."""
    return {int(i): v.strip('"') for i, v in re.findall(rf'^BA_ "{name}" BO_ (\d+) (.+);$', TEXT, re.M)}


def raw_messages() -> dict[str, tuple[int, int, str]]:
    """name -> (frame id, DLC, sender) from the `BO_` lines."""
    return {
        n: (int(i), int(dlc), s) for i, n, dlc, s in re.findall(r"^BO_ (\d+) (\w+): (\d+) (\w+)$", TEXT, re.M)
    }


def raw_receivers() -> dict[str, set[str]]:
    out: dict[str, set[str]] = {}
    current = ""
    for line in TEXT.splitlines():
        if m := re.match(r"^BO_ \d+ (\w+):", line):
            current = m.group(1)
            out[current] = set()
        elif m := re.match(r'^\s+SG_ \w+ : .* "[^"]*"\s+(.*)$', line):
            out[current] |= {r for r in m.group(1).split(",") if r.strip()}
    return out


@pytest.fixture(scope="module")
def c() -> Contract:
    return Contract()


# -- the e-stop release rule ------------------------------------------------------------------------------
def test_release_time_is_two_console_periods() -> None:
    estop_id = raw_messages()["ESTOP"][0]
    assert pytest.approx(2 * int(raw_attr("GenMsgCycleTime")[estop_id]) / 1000.0) == ESTOP_RELEASE_S


def test_estop_latch_sets_at_once_and_releases_only_after_the_release_time() -> None:
    latch = EstopLatch()
    assert latch.active is False  # a bool: the valve unit reports it as float(active)
    latch.frame(False, 0.0)  # a release frame with no e-stop before it: nothing to release, stays off
    assert latch.active is False
    latch.frame(True, 1.0)
    assert latch.active  # at once
    latch.frame(False, 1.02)
    assert latch.active  # one period later: a lone release frame among active ones releases nothing
    latch.frame(False, 1.03)
    assert latch.active  # release frames do not restart the clock, but do not release early either
    latch.frame(True, 1.035)  # an active frame restarts it
    latch.frame(False, 1.06)
    assert latch.active
    latch.frame(False, 1.035 + ESTOP_RELEASE_S)
    assert not latch.active
    latch.frame(True, 2.0)
    assert latch.active


@pytest.mark.parametrize(
    ("after", "released"),
    [
        (ESTOP_RELEASE_S - 1e-9, True),
        (ESTOP_RELEASE_S, True),
        (ESTOP_RELEASE_S - 1.5e-9, False),
        (ESTOP_RELEASE_S - 3e-9, False),
        (0.02, False),
    ],
)
def test_estop_release_edge(after: float, released: bool) -> None:
    """Released from exactly ESTOP_RELEASE_S after the last active frame (1 ns float tolerance) on."""
    latch = EstopLatch()
    latch.frame(True, 0.0)
    latch.frame(False, after)
    assert latch.active is (not released)  # a bool: the valve unit reports it as float(active)


# -- where the DBC comes from -----------------------------------------------------------------------------
def test_the_checkout_dbc_is_used_in_a_source_tree() -> None:
    assert default_dbc_path() == DBC
    assert Contract().path == DBC


def test_an_installed_package_uses_its_bundled_copy(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """Without dbc/ beside the package (a wheel in site-packages) the copy inside the package is used."""
    monkeypatch.setattr(contract_module, "__file__", str(tmp_path / "site-packages" / "hil" / "contract.py"))
    bundled = default_dbc_path()
    assert bundled.parts[-3:] == ("hil", "_dbc", DBC_NAME) and bundled != DBC
    assert bundled.read_text() == TEXT  # the install ships the same contract


# -- what the contract reads from the DBC -----------------------------------------------------------------
def test_message_info_matches_the_dbc_text(c: Contract) -> None:
    msgs, cycle, bench = raw_messages(), raw_attr("GenMsgCycleTime"), raw_attr("BenchOnly")
    secured = {i for i, v in raw_attr("SecOCPayloadLength").items() if int(v)}
    receivers = raw_receivers()
    assert set(c.info) == set(msgs)
    for name, (fid, dlc, sender) in msgs.items():
        info = c.info[name]
        assert (info.name, info.frame_id, info.length) == (name, fid, dlc)
        assert info.cycle_time_s == int(cycle.get(fid, "0")) / 1000.0, name  # no cycle time: 0
        assert info.bench_only == (bench.get(fid) == "1"), name  # an ENUM attribute value is its index
        assert info.secured == (fid in secured), name
        assert info.senders == (sender,), name
        assert info.receivers == frozenset(receivers[name]), name
        assert c.by_id[fid] is c.by_name[name]


def test_receives_and_sends_per_node(c: Contract) -> None:
    msgs, receivers = raw_messages(), raw_receivers()
    for node in ("CTRL", "VALVE", "OPER", "ENC", "BENCH"):
        assert sorted(c.receives(node)) == sorted(n for n in msgs if node in receivers[n]), node
        assert sorted(c.sends(node)) == sorted(n for n, (_, _, s) in msgs.items() if s == node), node


def test_autosar_properties_match_the_dbc_attributes(c: Contract) -> None:
    ids, e2e_len = raw_attr("E2EDataIDList"), raw_attr("E2EPayloadLength")
    sec_len, sec_id, sec_bits = (
        raw_attr("SecOCPayloadLength"),
        raw_attr("SecOCDataID"),
        raw_attr("SecOCAuthTxBitLength"),
    )
    for name, (fid, dlc, _) in raw_messages().items():
        autosar = c.by_name[name].autosar
        assert autosar is not None and autosar.e2e is not None, name
        assert autosar.e2e.category == "Profile2"
        assert autosar.e2e.data_ids == [int(x, 16) for x in ids[fid].split(",")], name
        assert autosar.e2e.payload_length == int(e2e_len.get(fid, dlc)) and autosar.e2e.payload_length > 0, (
            name
        )
        if fid not in sec_len or not int(sec_len[fid]):
            assert autosar.secoc is None, name
            continue
        s = autosar.secoc
        assert s is not None, name
        assert (s.payload_length, s.data_id, s.auth_tx_bit_length) == (
            int(sec_len[fid]),
            int(sec_id[fid]),
            int(sec_bits[fid]),
        ), name
        assert (s.freshness_bit_length, s.freshness_tx_bit_length) == (FRESHNESS_BITS, 4) == (64, 4)
        assert (s.auth_algorithm_name, s.freshness_algorithm_name) == ("HMAC-SHA256", "trip+count")


# -- a DBC that breaks the contract is refused -------------------------------------------------------------
def write_without(tmp_path: Path, drop: str, add: str = "") -> Path:
    lines = [line for line in TEXT.splitlines() if not line.startswith(drop)]
    p = tmp_path / "broken.dbc"
    p.write_text("\n".join(lines) + "\n" + add)
    return p


def test_a_message_without_data_ids_is_refused(tmp_path: Path) -> None:
    path = write_without(tmp_path, 'BA_ "E2EDataIDList" BO_ 48 ')
    with pytest.raises(
        ValueError,
        match=rf"^{re.escape(str(path))}: message JOINT_ENCODERS has no E2EDataIDList \(every frame is protected\)$",
    ):
        Contract(path)


def test_a_message_without_a_cycle_time_has_none(tmp_path: Path) -> None:
    """No GenMsgCycleTime: cycle time 0 (not timed), from the attribute's default."""
    c = Contract(write_without(tmp_path, 'BA_ "GenMsgCycleTime" BO_ 1024 '))
    assert c.info["BENCH_SYNC"].cycle_time_s == 0.0
    assert c.info["ESTOP"].cycle_time_s == 0.020


@pytest.mark.parametrize("n", [15, 17])
def test_profile2_needs_sixteen_data_ids(tmp_path: Path, n: int) -> None:
    ids = ",".join(f"0x{0x30 + k:02X}" for k in range(n))
    path = write_without(tmp_path, 'BA_ "E2EDataIDList" BO_ 48 ', f'BA_ "E2EDataIDList" BO_ 48 "{ids}";\n')
    with pytest.raises(ValueError, match=rf"JOINT_ENCODERS: profile 2 needs 16 data ids, got {n}$"):
        Contract(path)


def test_the_default_contract_is_loaded_once() -> None:
    from hil.contract import default_contract

    assert default_contract() is default_contract()
    assert default_contract().path == DBC


def test_a_dbc_with_overlapping_signals_is_refused(tmp_path: Path) -> None:
    """Loaded strictly: a signal laid over another (ACTIVE over COUNTER's last bit) is an error, not a frame."""
    path = tmp_path / "overlap.dbc"
    path.write_text(TEXT.replace(" SG_ ACTIVE : 12|1@1+", " SG_ ACTIVE : 11|1@1+", 1))
    assert path.read_text() != TEXT
    with pytest.raises(Exception, match=r"(?i)overlap"):
        Contract(path)


def test_the_message_info_cannot_be_changed(c: Contract) -> None:
    """One contract is shared by every codec of a process: its facts are frozen."""
    import dataclasses

    with pytest.raises(dataclasses.FrozenInstanceError):
        c.info["VALVE_CMD"].cycle_time_s = 1.0  # type: ignore[misc]


def test_the_nodes_are_the_dbcs_bu_line_in_order() -> None:
    """`Contract.nodes` (the names a program's node must be one of, hil.codec_setup.check_sends) is the DBC's
    `BU_:` line, read here from the text."""
    m = re.search(r"^BU_:(.*)$", TEXT, re.M)
    assert m is not None
    assert (
        Contract().nodes
        == tuple(m.group(1).split())
        == ("CTRL", "ENC", "INCL", "USND", "VALVE", "OPER", "BENCH")
    )
