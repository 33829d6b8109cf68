"""The compiled E2E profile-2 CRC (Boost.CRC) against cantools' own (the reference the Python codec is held to)."""

from __future__ import annotations

from cantools.autosar.end_to_end import compute_profile2_crc
from hypothesis import given, settings
from hypothesis import strategies as st

from hil._native import e2e_crc
from hil.contract import default_contract

MESSAGES = [m.name for m in default_contract().db.messages]


@settings(max_examples=400, deadline=None)
@given(name=st.sampled_from(MESSAGES), data=st.data())
def test_the_crc_equals_cantools(name: str, data: st.DataObject) -> None:
    msg = default_contract().by_name[name]
    payload = data.draw(st.binary(min_size=msg.length, max_size=msg.length))
    assert e2e_crc(payload, name) == compute_profile2_crc(payload, msg)
