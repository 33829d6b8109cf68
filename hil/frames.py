"""CAN frames on the boundary between Python and the compiled engines: fixed 24-byte records
(`<IBBH8sd`: id, dlc, flags, pad, data, timestamp; native/hil/frames.hpp is the same struct).

Why: a python-can `Message` costs ~2 us to build and the compiled plant and controller exchange ~10 frames
a step; across the boundary a whole step's frames travel as one `bytes` object, and only the runner that
owns a python-can bus turns them into `Message`s (and back).
"""

from __future__ import annotations

import struct
from collections.abc import Iterable

import can

RECORD = struct.Struct("<IBBH8sd")
SIZE = RECORD.size
EXTENDED, REMOTE, ERROR, FD = 1, 2, 4, 8


def pack(msgs: Iterable[can.Message]) -> bytes:
    """python-can messages -> records (data beyond 8 bytes, as on an FD frame, is cut: such a frame is
    refused by its flag anyway)."""
    out = bytearray()
    for m in msgs:
        flags = (EXTENDED if m.is_extended_id else 0) | (REMOTE if m.is_remote_frame else 0)
        flags |= (ERROR if m.is_error_frame else 0) | (FD if m.is_fd else 0)
        data = bytes(m.data)
        dlc = m.dlc if m.is_remote_frame else min(len(data), 8)  # a remote frame asks for dlc bytes, has none
        out += RECORD.pack(m.arbitration_id, dlc, flags, 0, data[:8], float(m.timestamp))
    return bytes(out)


def unpack(blob: bytes, channel: str | None = None) -> list[can.Message]:
    """Records -> python-can messages, ready to send."""
    msgs = []
    for fid, dlc, flags, _, data, ts in RECORD.iter_unpack(blob):
        msgs.append(
            can.Message(
                arbitration_id=fid,
                data=data[:dlc],
                is_extended_id=bool(flags & EXTENDED),
                is_remote_frame=bool(flags & REMOTE),
                is_error_frame=bool(flags & ERROR),
                is_fd=bool(flags & FD),
                dlc=dlc,
                timestamp=ts,
                channel=channel,
            )
        )
    return msgs
