"""AUTOSAR E2E profile 2 (CRC-8H2F over the payload after the CRC byte, then the counter's data id), the
same function as `cantools.autosar.end_to_end`, computed with a compiled CRC.

Why not cantools' own: it runs `crccheck`'s pure-Python bit loop, ~22 µs per frame; the loop encodes or
checks ~12 frames per 1 ms cycle on each side, so the CRC alone took a quarter of the lockstep step.
`fastcrc.crc8.autosar` is the identical CRC (poly 0x2F, init 0xFF, xor-out 0xFF; check value 0xDF) at
~0.3 µs. The data ids and the protected length still come from the DBC through cantools' message objects,
and tests/test_e2e.py asserts equality with cantools over random payloads and every counter value.
"""

from __future__ import annotations

from cantools.database.can import Message
from fastcrc import crc8


class Profile2:
    """The E2E parameters of one message, taken once from its cantools description."""

    __slots__ = ("data_ids", "length")

    def __init__(self, msg: Message) -> None:
        e2e = msg.autosar.e2e if msg.autosar is not None else None
        if e2e is None or e2e.data_ids is None or len(e2e.data_ids) != 16:
            raise ValueError(f"{msg.name} is not E2E profile-2 protected in the DBC")
        self.data_ids = tuple(int(d) for d in e2e.data_ids)
        self.length = int(e2e.payload_length)

    def crc(self, payload: bytes | bytearray) -> int:
        """The CRC byte for `payload` (its byte 0 ignored; the counter is the low nibble of byte 1)."""
        return int(crc8.autosar(bytes(payload[1 : self.length]) + bytes((self.data_ids[payload[1] & 0x0F],))))

    def apply(self, payload: bytes | bytearray) -> bytearray:
        out = bytearray(payload)
        out[0] = self.crc(out)
        return out

    def check(self, payload: bytes | bytearray) -> bool:
        return len(payload) >= 2 and payload[0] == self.crc(payload)
