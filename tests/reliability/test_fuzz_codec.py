"""Hypothesis fuzz of the codec with SecOC on: whatever arrives, decode never raises, and a frame is only
ever accepted if a genuine sender produced exactly those bytes, at most once, in the sender's order.

The receiver under test sees a genuine stream of every message it consumes (in order) with other frames
mixed in. On the SecOC ids anything: random bytes, bit flips, replays, arbitrary payloads with a valid CRC
(a masquerade: the CRC is no secret). On the E2E-only ids the faults E2E profile 2 is made for: 1-3 bit
flips outside the COUNTER (CRC-8 0x2F has Hamming distance 4 at these lengths) and frames of unknown ids;
a masquerade, a replay whose COUNTER fits, or a flipped COUNTER (caught with probability 255/256) is beyond
the profile's certainty there (docs/reliability.md) and not asked of it.
"""

from __future__ import annotations

import hashlib

import can
from cantools.autosar.end_to_end import apply_profile2_crc
from hypothesis import Phase, given, settings
from hypothesis import strategies as st

from hil.codec import Codec, Frame, Rejection
from hil.contract import default_contract

C = default_contract()
KEYS = {n: hashlib.sha256(f"fuzz {n}".encode()).digest() for n, i in C.info.items() if i.secured}
NODES = {"CTRL": ("OPER",), "VALVE": ("CTRL",)}  # receiver -> the senders of what it consumes (secured)
KNOWN = sorted(i.frame_id for i in C.info.values())
SECURED_IDS = {i.frame_id for i in C.info.values() if i.secured}


def _values(name: str, k: int) -> dict[str, float]:
    msg = C.by_name[name]
    out: dict[str, float] = {}
    for s in msg.signals:
        if s.name in ("CRC", "COUNTER", "MAC"):
            continue
        assert s.minimum is not None and s.maximum is not None
        lo, hi = float(s.minimum), float(s.maximum)
        v = lo + ((k * 7 + len(s.name)) % 11) / 10 * (hi - lo)
        out[s.name] = float(round(v)) if float(s.scale) == 1.0 and not s.is_float else v
    return out


@st.composite
def noise(draw: st.DrawFn, genuine: list[can.Message]) -> can.Message:
    kind = draw(st.sampled_from(["random", "flip", "replay", "valid_crc"]))
    if not genuine:
        kind = "random"
    g = genuine[draw(st.integers(0, len(genuine) - 1))] if genuine else None
    if g is not None and g.arbitration_id not in SECURED_IDS and kind != "random":
        kind = "flip"
    if kind == "random":
        n = draw(st.integers(0, 8))
        fid = draw(
            st.sampled_from(sorted(SECURED_IDS)) | st.integers(0, 0x7FF).filter(lambda i: i not in KNOWN)
        )
        return can.Message(
            arbitration_id=fid, data=draw(st.binary(min_size=n, max_size=n)), is_extended_id=False
        )
    assert g is not None
    data = bytearray(g.data)
    if kind == "flip":
        # outside the COUNTER nibble: profile 2's data id depends on the counter, so a flipped counter is
        # caught with probability 255/256 only; elsewhere 1-3 flipped bits are always caught
        bits = [b for b in range(8 * len(data)) if not 8 <= b < 12]
        for bit in draw(st.sets(st.sampled_from(bits), min_size=1, max_size=3)):
            data[bit // 8] ^= 1 << (bit % 8)
    elif kind == "valid_crc":  # any payload of a known id, then a correct CRC
        data = bytearray(draw(st.binary(min_size=len(data), max_size=len(data))))
        out = apply_profile2_crc(bytes(data), C.by_id[g.arbitration_id])
        assert out is not None
        data = out
    return can.Message(arbitration_id=g.arbitration_id, data=bytes(data), is_extended_id=False)


@settings(max_examples=60, phases=[Phase.explicit, Phase.reuse, Phase.generate])
@given(data=st.data(), receiver=st.sampled_from(["CTRL", "VALVE"]), n=st.integers(5, 60))
def test_only_genuine_frames_are_accepted_once_in_order(data: st.DataObject, receiver: str, n: int) -> None:
    rx = Codec(receiver, keys=KEYS)
    senders = {name: Codec(C.info[name].senders[0], keys=KEYS) for name in sorted(rx.consumed)}
    produced: dict[bytes, tuple[str, int]] = {}  # bytes -> (message, sequence number)
    genuine: list[can.Message] = []
    last: dict[str, int] = {}
    for k in range(n):
        for name, tx in senders.items():
            m = tx.encode(name, _values(name, k))
            produced[bytes(m.data) + bytes([m.arbitration_id & 0xFF])] = (
                name,
                k,
            )  # the latest of equal frames
            genuine.append(m)
            stream = [m, *data.draw(st.lists(noise(genuine), max_size=3))]
            for msg in data.draw(st.permutations(stream)):
                r = rx.decode(msg)
                assert isinstance(r, Frame | Rejection)
                if isinstance(r, Rejection):
                    continue
                key = bytes(msg.data) + bytes([msg.arbitration_id & 0xFF])
                assert key in produced, f"accepted a frame no sender produced: {msg}"
                msg_name, seq = produced[key]
                assert msg_name == r.name
                assert seq > last.get(r.name, -1), f"{r.name}: frame {seq} accepted after {last[r.name]}"
                last[r.name] = seq
