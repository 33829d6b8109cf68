"""hil.e2e computes exactly cantools' AUTOSAR E2E profile-2 CRC, for every protected message and counter."""

from __future__ import annotations

import pytest
from cantools.autosar.end_to_end import check_profile2_crc, compute_profile2_crc
from hypothesis import given
from hypothesis import strategies as st

from hil.contract import Contract
from hil.e2e import Profile2


def test_the_crc_is_crc8_autosar() -> None:
    from fastcrc import crc8

    assert crc8.autosar(b"123456789") == 0xDF  # the catalogue's check value of CRC-8/AUTOSAR (0x2F)


@given(data=st.data())
def test_profile2_equals_cantools_for_every_message(contract: Contract, data: st.DataObject) -> None:
    name = data.draw(st.sampled_from(sorted(contract.by_name)))
    msg = contract.by_name[name]
    p2 = Profile2(msg)
    payload = bytearray(data.draw(st.binary(min_size=msg.length, max_size=msg.length)))
    assert p2.crc(payload) == compute_profile2_crc(bytes(payload), msg)
    applied = p2.apply(payload)
    assert check_profile2_crc(bytes(applied), msg)
    assert p2.check(applied)
    flipped = bytearray(applied)
    flipped[data.draw(st.integers(0, msg.length - 1))] ^= 1 << data.draw(st.integers(0, 7))
    assert p2.check(flipped) == bool(check_profile2_crc(bytes(flipped), msg))


@pytest.mark.parametrize("counter", range(16))
def test_each_counter_selects_its_data_id(contract: Contract, counter: int) -> None:
    msg = contract.by_name["VALVE_CMD"]
    payload = bytearray(msg.length)
    payload[1] = counter
    assert Profile2(msg).crc(payload) == compute_profile2_crc(bytes(payload), msg)
