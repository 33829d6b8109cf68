"""DBC-driven encode/decode through cantools, with the E2E counter and CRC (and SecOC MAC) on every frame.

`Codec.encode` fills COUNTER, CRC and MAC, and refuses a message the DBC does not let this node send (the TX
allowlist: `BO_ <id> NAME: <dlc> SENDER`). `Codec.decode` checks, in order: frame type, known id, consumed
by this node, DLC, CRC, MAC and freshness (secured messages) or the counter, value ranges.
A frame that fails a check changes no receive state except the SecOC failure counts (hil.secoc), so an
injected stale, repeated, forged or out-of-range frame cannot make the next genuine frame look out of
sequence. A frame failing a check comes back as a `Rejection` with its reason and is counted in
`Codec.stats`; nothing here raises into a control loop.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum

import can
from cantools.autosar.secoc import compute_authenticator
from cantools.database.can import Message, Signal

from hil.contract import Contract, default_contract
from hil.e2e import Profile2
from hil.secoc import FreshnessRx, FreshnessTx, TripStore, authenticator, roll_frames, truncate_mac

COUNTER_MODULO = 16
RESYNC_RUN = 3  # out-of-sequence frames in sequence with each other before the receiver follows them
PROTOCOL_SIGNALS = frozenset({"CRC", "COUNTER", "MAC"})


class Reason(StrEnum):
    BAD_FRAME_TYPE = "bad_frame_type"  # extended id, remote, error or FD frame
    UNKNOWN_ID = "unknown_id"
    NOT_CONSUMED = "not_consumed"  # a valid id that this node does not read
    WRONG_DLC = "wrong_dlc"
    BAD_CRC = "bad_crc"
    BAD_MAC = "bad_mac"
    UNSYNCED = "unsynced"  # a secured frame while the receiver is out of step (its start, a long gap)
    AUTH_PENDING = "auth_pending"  # authentic, of an unexpected trip not yet confirmed (hil.secoc.CONFIRM)
    FRESHNESS_REUSED = "freshness_reused"  # authentic, but a freshness value already passed (a replay)
    NO_KEY = "no_key"
    COUNTER_REPEATED = "counter_repeated"
    COUNTER_JUMP = "counter_jump"
    OUT_OF_RANGE = "out_of_range"
    DECODE_ERROR = "decode_error"


@dataclass(frozen=True, slots=True)
class Frame:
    """A frame that passed every check: physical signal values (enums as integers)."""

    name: str
    values: dict[str, float]
    timestamp: float
    lost: int = 0  # frames of this message missed just before this one (counter gap)


@dataclass(frozen=True, slots=True)
class Rejection:
    reason: Reason
    frame_id: int
    name: str | None
    detail: str
    timestamp: float


def _has_range(s: Signal) -> bool:
    return s.minimum is not None and s.maximum is not None


@dataclass(frozen=True, slots=True)
class _Range:
    """A signal's [min, max], checked in raw counts for integer signals.

    The physical value a receiver decodes is raw * scale + offset, which for a value the sender encoded
    exactly at a limit can land one rounding error outside it (78540 * 1e-5 > 0.7854); comparing the raw
    count with the limits' own counts accepts exactly what a strict encoder can produce.
    """

    name: str
    lo: float
    hi: float
    scale: float
    offset: float
    raw_lo: int | None  # None: a float signal, compared physically
    raw_hi: int | None

    @classmethod
    def of(cls, s: Signal) -> _Range:
        assert s.minimum is not None and s.maximum is not None
        lo, hi, scale, offset = float(s.minimum), float(s.maximum), float(s.scale), float(s.offset)
        if s.is_float or scale == 0.0:
            return cls(s.name, lo, hi, scale, offset, None, None)
        a, b = round((lo - offset) / scale), round((hi - offset) / scale)
        return cls(s.name, lo, hi, scale, offset, min(a, b), max(a, b))

    def contains(self, v: float) -> bool:
        if self.raw_lo is None or self.raw_hi is None:
            return self.lo <= v <= self.hi
        return self.raw_lo <= round((v - self.offset) / self.scale) <= self.raw_hi


def _numeric(raw: object) -> dict[str, float]:
    """cantools' decoded signals (decode_choices=False: all numbers) as floats."""
    assert isinstance(raw, dict)
    return {str(k): float(v) for k, v in raw.items()}


class EncodeError(ValueError):
    """A sender asked for a value the contract does not allow (a bug in the caller, not bus input)."""


class NotASenderError(EncodeError):
    """A node asked to send a message whose DBC sender it is not (the TX allowlist)."""


def node_view(
    contract: Contract, node: str | Sequence[str] | None, consume: Iterable[str] | None
) -> tuple[tuple[str, ...], str | None, frozenset[str], frozenset[str]]:
    """What a codec of `node` (one node, the several one process emulates, or None: a tool) reads and may send:
    (nodes, its name, consumed, the TX allowlist). `consume` overrides what it reads; None reads and may send
    everything. Both codecs' constructors (this one and hil.codec_compiled's) take it from here."""
    nodes: tuple[str, ...] = () if node is None else (node,) if isinstance(node, str) else tuple(node)
    if consume is not None:
        consumed = frozenset(consume)
    elif not nodes:
        consumed = frozenset(contract.info)
    else:
        consumed = frozenset(m for n in nodes for m in contract.receives(n))
    # the TX allowlist: what the DBC lets the node send (no node: a tool that may write anything)
    sends = frozenset(m for n in nodes for m in contract.sends(n)) if nodes else frozenset(contract.info)
    return nodes, "+".join(nodes) if nodes else None, consumed, sends


class Codec:
    """Encoder/decoder of one node (or of the several nodes one process emulates).

    `node=None` consumes everything (the bench's logger); `consume` overrides what the node(s) read.
    """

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
        nodes, self.node, self.consumed, self.sends = node_view(self.contract, node, consume)
        self.keys = dict(keys or {})
        self.require_auth = require_auth
        self.max_delta = max_counter_delta
        store = trip_store or TripStore(None)
        self._auth = {name: authenticator(k) for name, k in self.keys.items()}
        self._roll = {n: roll_frames(i.cycle_time_s) for n, i in self.contract.info.items()}
        self._fv_tx = {  # the node's own secured messages (a tool that may write anything keeps no freshness)
            n: FreshnessTx(n, store, self._roll[n])
            for n in (self.sends if nodes else ())
            if self.contract.info[n].secured and n in self._auth
        }
        self._fv_rx = {
            n: FreshnessRx(n, store, self._roll[n])
            for n in self.consumed
            if self.contract.info[n].secured and n in self._auth
        }
        self._tx_counter: dict[str, int] = {}
        self._rx_counter: dict[int, int] = {}
        self._rx_pending: dict[int, tuple[int, int]] = {}  # out-of-sequence counter and run length
        self._ranges: dict[str, list[_Range]] = {
            m.name: [_Range.of(s) for s in m.signals if s.name not in PROTOCOL_SIGNALS and _has_range(s)]
            for m in self.contract.db.messages
        }
        # E2E profile 2 of every message, with the compiled CRC (hil.e2e: equal to cantools', 70x faster)
        self._e2e = {m.name: Profile2(m) for m in self.contract.db.messages}
        self.stats: Counter[tuple[str, str]] = Counter()  # (message or hex id, reason) -> count
        self.accepted: Counter[str] = Counter()
        self.lost: Counter[str] = Counter()

    # -- send ------------------------------------------------------------------------------------------
    def encode(self, name: str, values: Mapping[str, float]) -> can.Message:
        """A ready-to-send frame of message `name`; COUNTER, CRC and MAC are filled here."""
        if name not in self.sends:
            raise NotASenderError(
                f"{self.node} may not send {name} (DBC sender: {_senders(self.contract, name)})"
            )
        msg = self.contract.by_name[name]
        sig = dict(values)
        fv = None
        if name in self._fv_tx:
            fv = self._fv_tx[name].next()
            counter = fv & (COUNTER_MODULO - 1)
        else:
            counter = self._tx_counter.get(name, 0)
            self._tx_counter[name] = (counter + 1) % COUNTER_MODULO
        sig["COUNTER"] = counter
        sig["CRC"] = 0
        secured = msg.autosar is not None and msg.autosar.secoc is not None
        if secured:
            sig["MAC"] = 0
        try:
            data = msg.encode(sig, strict=True)
        except Exception as exc:  # cantools raises several types for range and missing-signal errors
            raise EncodeError(f"{name}: {exc}") from None
        protected = self._e2e[name].apply(data)
        if fv is not None:
            sig["CRC"] = protected[0]
            sig["MAC"] = self._mac(msg, bytes(protected), fv)
            protected = bytearray(msg.encode(sig, strict=True))
        return can.Message(
            arbitration_id=msg.frame_id, data=bytes(protected), is_extended_id=False, dlc=msg.length
        )

    def decode_values(self, name: str, values: Mapping[str, float]) -> dict[str, float]:
        """The values as a receiver would see them after this message's encoding (quantisation, ranges),
        without touching this codec's counters or freshness (for replay and tests)."""
        return decode_values(self.contract, name, values)

    def may_send(self, name: str) -> bool:
        return name in self.sends

    def _mac(self, msg: Message, data: bytes, fv: int) -> int:
        assert msg.autosar is not None and msg.autosar.secoc is not None
        bits = int(msg.autosar.secoc.auth_tx_bit_length or 0)
        digest = compute_authenticator(data, msg, self._auth[msg.name], fv)
        return truncate_mac(digest, bits)

    # -- receive ---------------------------------------------------------------------------------------
    def _reject(self, reason: Reason, frame_id: int, name: str | None, detail: str, ts: float) -> Rejection:
        self.stats[(name or f"0x{frame_id:03X}", reason.value)] += 1
        return Rejection(reason, frame_id, name, detail, ts)

    def decode(self, m: can.Message) -> Frame | Rejection:
        """Check and decode one received frame. Never raises."""
        ts = float(m.timestamp)
        fid = int(m.arbitration_id)
        if m.is_extended_id or m.is_remote_frame or m.is_error_frame or m.is_fd:
            return self._reject(Reason.BAD_FRAME_TYPE, fid, None, "not a classic data frame", ts)
        msg = self.contract.by_id.get(fid)
        if msg is None:
            return self._reject(Reason.UNKNOWN_ID, fid, None, f"id 0x{fid:03X} is not in the DBC", ts)
        name = msg.name
        if name not in self.consumed:
            return self._reject(Reason.NOT_CONSUMED, fid, name, f"{self.node} does not read {name}", ts)
        data = bytes(m.data)
        if len(data) != msg.length:
            return self._reject(Reason.WRONG_DLC, fid, name, f"{len(data)} bytes, expected {msg.length}", ts)
        if not self._e2e[name].check(data):
            return self._reject(Reason.BAD_CRC, fid, name, "E2E profile 2 CRC mismatch", ts)
        try:
            values = _numeric(msg.decode(data, decode_choices=False, scaling=True))
        except Exception as exc:  # a payload cantools cannot decode
            return self._reject(Reason.DECODE_ERROR, fid, name, str(exc), ts)
        counter = int(values["COUNTER"])
        if "MAC" in values:
            rx = self._fv_rx.get(name)
            if rx is not None:
                return self._decode_secured(msg, data, values, counter, rx, ts)
            if self.require_auth:
                return self._reject(Reason.NO_KEY, fid, name, f"no key for {name}", ts)
        last = self._rx_counter.get(fid)
        lost = 0
        if last is not None:
            delta = (counter - last) % COUNTER_MODULO
            if delta == 0 or delta > self.max_delta:
                # Out of sequence. A stale or repeated frame (injected, delayed) must not disturb the stream,
                # so the last accepted counter stays; the sender is taken to have moved on (restarted) only
                # when RESYNC_RUN frames in a row follow each other with no gap at all.
                pend, run = self._rx_pending.get(fid, (-1, 0))
                run = run + 1 if pend >= 0 and (counter - pend) % COUNTER_MODULO == 1 else 1
                if run < RESYNC_RUN:
                    self._rx_pending[fid] = (counter, run)
                    if delta == 0:
                        return self._reject(
                            Reason.COUNTER_REPEATED, fid, name, f"counter {counter} repeated", ts
                        )
                    return self._reject(Reason.COUNTER_JUMP, fid, name, f"counter {last} -> {counter}", ts)
            else:
                lost = delta - 1
        bad = self._out_of_range(name, values)
        if bad is not None:  # checked before the counter moves on: a bad frame leaves no trace
            return self._reject(Reason.OUT_OF_RANGE, fid, name, bad, ts)
        self._rx_counter[fid] = counter
        self._rx_pending.pop(fid, None)
        return self._accept(name, values, ts, lost)

    def _decode_secured(
        self, msg: Message, data: bytes, values: dict[str, float], counter: int, rx: FreshnessRx, ts: float
    ) -> Frame | Rejection:
        """MAC against the few freshness values the sender may have used; the receiver's freshness rules
        (hil.secoc.FreshnessRx) decide acceptance."""
        name, fid = msg.name, msg.frame_id
        mac = int(values["MAC"])
        fv_ok = next((fv for fv in rx.candidates(counter) if self._mac(msg, data, fv) == mac), None)
        if fv_ok is None:
            late = next((fv for fv in rx.late(counter) if self._mac(msg, data, fv) == mac), None)
            if late is not None:  # the genuine sender behind a forged frame's chance match: back in step
                return self._accepted_secured(msg, values, counter, rx.back(late), ts)
            synced = rx.synced
            old = rx.reused(counter)
            rx.failed()
            if old is not None and self._mac(msg, data, old) == mac:
                return self._reject(Reason.FRESHNESS_REUSED, fid, name, "freshness value already used", ts)
            if not synced:
                return self._reject(Reason.UNSYNCED, fid, name, "no later trip authenticates", ts)
            return self._reject(Reason.BAD_MAC, fid, name, "authenticator mismatch", ts)
        lost = rx.verified(fv_ok)
        if lost is None:
            return self._reject(Reason.AUTH_PENDING, fid, name, "new trip not yet confirmed", ts)
        return self._accepted_secured(msg, values, counter, lost, ts)

    def _accepted_secured(
        self, msg: Message, values: dict[str, float], counter: int, lost: int, ts: float
    ) -> Frame | Rejection:
        name, fid = msg.name, msg.frame_id
        bad = self._out_of_range(name, values)
        if bad is not None:
            return self._reject(Reason.OUT_OF_RANGE, fid, name, bad, ts)
        self._rx_counter[fid] = counter
        return self._accept(name, values, ts, lost)

    def _out_of_range(self, name: str, values: Mapping[str, float]) -> str | None:
        for r in self._ranges[name]:
            v = values[r.name]
            if not r.contains(v):
                return f"{r.name}={v:g} outside [{r.lo:g}, {r.hi:g}]"
        return None

    def _accept(self, name: str, values: dict[str, float], ts: float, lost: int) -> Frame:
        if lost:
            self.lost[name] += lost
        self.accepted[name] += 1
        return Frame(name, values, ts, lost)

    def auth_state(self) -> dict[str, dict[str, int | bool]]:
        """Per secured message this node receives: in step, under attack now, times an attack was reported,
        failed frames in total, trip (for status and reports)."""
        return {n: _auth_state(rx) for n, rx in self._fv_rx.items()}

    @property
    def rejected_total(self) -> int:
        return sum(n for (_, reason), n in self.stats.items() if reason != Reason.NOT_CONSUMED.value)

    def rejected_by_reason(self) -> dict[str, int]:
        out: Counter[str] = Counter()
        for (_, reason), n in self.stats.items():
            out[reason] += n
        return dict(out)


def _auth_state(rx: FreshnessRx) -> dict[str, int | bool]:
    return {
        "synced": rx.synced,
        "attack": rx.attack,
        "attacks": rx.attacks,
        "failures": rx.failures,
        "trip": rx.trip,
    }


def _senders(contract: Contract, name: str) -> str:
    info = contract.info.get(name)
    return ", ".join(info.senders) if info is not None and info.senders else "none"


def decode_values(contract: Contract, name: str, values: Mapping[str, float]) -> dict[str, float]:
    """`values` as a receiver sees them after message `name`'s encoding (quantisation, ranges)."""
    msg = contract.by_name[name]
    sig = dict(values)
    for s in msg.signals:
        sig.setdefault(s.name, 0)
    return _numeric(msg.decode(msg.encode(sig, strict=True), decode_choices=False, scaling=True))
