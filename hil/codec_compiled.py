"""The compiled DBC codec (native/hil/codec.cpp) behind hil.codec's API.

The same encode/decode contract as `hil.codec.Codec`, the reference: pack/unpack generated from the DBC by
cantools' C source generator, the E2E profile-2 CRC (Boost.CRC), the DBC's ranges, the SecOC MAC (OpenSSL's
HMAC-SHA256) with hil.secoc's freshness and latch, the same `Reason`s and counters (stats, accepted, lost)
and the same persisted trip counters (the TripStore stays Python's: it is called at start and at each roll).
tests/native/test_codec_native.py feeds both codecs the same streams and asserts identical results; the
compiled cores (plant_emulator._native, controller._native) run the same C++ codec inside their cycle.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Mapping, Sequence

import can

from hil._native import Codec as _NativeCodec
from hil._native import EncodeError as _NativeEncodeError
from hil._native import NotASender as _NativeNotASenderError
from hil.codec import EncodeError, Frame, NotASenderError, Reason, Rejection, decode_values, node_view
from hil.contract import Contract, default_contract
from hil.frames import ERROR, EXTENDED, FD, REMOTE
from hil.secoc import TripStore

_REASONS = {r.value: r for r in Reason}


class CompiledCodec:
    """`hil.codec.Codec`, compiled: same constructor, methods and counters."""

    def __init__(
        self,
        node: str | Sequence[str] | None,
        contract: Contract | None = None,
        keys: Mapping[str, bytes] | None = None,
        trip_store: TripStore | None = None,
        require_auth: bool = True,
        max_counter_delta: int = 4,
        consume: Iterable[str] | None = None,
    ) -> None:
        self.contract = contract or default_contract()
        if self.contract.path.resolve() != default_contract().path.resolve():
            raise ValueError("the compiled codec is generated from the shipped DBC; use the Python codec")
        nodes, self.node, self.consumed, self.sends = node_view(self.contract, node, consume)
        self.keys = dict(keys or {})
        self.require_auth = require_auth
        store = trip_store or TripStore(None)
        self._c = _NativeCodec(
            list(nodes), sorted(self.consumed), self.keys, require_auth, max_counter_delta, str(self.node),
            store.get, store.set,
        )  # fmt: skip

    def encode(self, name: str, values: Mapping[str, float]) -> can.Message:
        """A ready-to-send frame of message `name`; COUNTER, CRC and MAC are filled here."""
        try:
            fid, data = self._c.encode(name, dict(values))
        except _NativeNotASenderError as exc:  # the TX allowlist, refused in C++ with the reference's line
            raise NotASenderError(str(exc)) from None
        except _NativeEncodeError as exc:
            raise EncodeError(str(exc)) from None
        return can.Message(arbitration_id=fid, data=data, is_extended_id=False, dlc=len(data))

    def decode(self, m: can.Message) -> Frame | Rejection:
        """Check and decode one received frame. Never raises."""
        flags = (EXTENDED if m.is_extended_id else 0) | (REMOTE if m.is_remote_frame else 0)
        flags |= (ERROR if m.is_error_frame else 0) | (FD if m.is_fd else 0)
        ts = float(m.timestamp)
        reason, name, values, lost, detail = self._c.decode(int(m.arbitration_id), bytes(m.data), flags, ts)
        if not reason:
            return Frame(name, values, ts, lost)
        return Rejection(_REASONS[reason], int(m.arbitration_id), name, detail, ts)

    def may_send(self, name: str) -> bool:
        return name in self.sends

    def decode_values(self, name: str, values: Mapping[str, float]) -> dict[str, float]:
        """As `hil.codec.Codec.decode_values` (not a hot path: the reference's cantools round trip)."""
        return decode_values(self.contract, name, values)

    @property
    def stats(self) -> Counter[tuple[str, str]]:
        return Counter(self._c.stats())

    @property
    def accepted(self) -> Counter[str]:
        return Counter(self._c.accepted())

    @property
    def lost(self) -> Counter[str]:
        return Counter(self._c.lost())

    def auth_state(self) -> dict[str, dict[str, int | bool]]:
        state: dict[str, dict[str, int | bool]] = self._c.auth_state()
        return state

    @property
    def rejected_total(self) -> int:
        return int(self._c.rejected_total)

    def rejected_by_reason(self) -> dict[str, int]:
        out: Counter[str] = Counter()
        for (_, reason), n in self.stats.items():
            out[reason] += n
        return dict(out)
