"""SecOC-style authentication of the safety-relevant commands (VALVE_CMD, OPERATOR_CMD).

* Authenticator: HMAC-SHA256 over cantools' SecOC authentication data (data id, authentic payload, 64-bit
  freshness value), truncated to the message's `SecOCAuthTxBitLength` and carried in its MAC signal.
* Freshness value: (trip << 32) | count. `count` advances by one per frame and its low four bits are the E2E
  COUNTER, so no extra freshness bits travel on the bus; `trip` advances by one each time a sender starts
  and about every second of frames (the roll), and is kept in a small state file next to the keys, so
  frames of an earlier trip (or recorded by an attacker) can never be fresh again. A receiver keeps the
  last accepted trip in its own state file.
* Resynchronisation: the roll. A receiver that lost step (31+ frames lost, its own restart) recognises the
  first frames of the sender's next trip and is back within a roll period; it never accepts the trip it
  lost track of again. Forged MACs: a narrow window (at most 4 candidates in step), no lock-out: a frame
  without the key never moves the receiver (`FreshnessRx`). docs/reliability.md has the numbers.
* Keys: one 128-bit (or longer) key per secured message in a TOML file that must not be readable or
  writable by others (`load_keys` refuses it otherwise). Provisioning: `hil keys generate FILE`.
"""

from __future__ import annotations

import atexit
import functools
import hashlib
import hmac
import json
import os
import secrets
import stat
import threading
import tomllib
import weakref
from collections import deque
from collections.abc import Callable, Iterator
from pathlib import Path

from cantools.database.can import Message

COUNTER_MODULO = 16
LOSS_WINDOW = 2  # in step: accept up to 2 * 16 - 1 lost frames within a trip
TRIP_WINDOW = 2  # the first 16 frames of the next two trips (a roll or a restart of the sender)
ACQUIRE_TRIPS = 64  # out of step: trips up to 64 ahead, at their first frame (64 roll periods away)
ROLL_S = 1.0  # a sender starts a new trip about every second of frames (the resynchronisation point)
ROLL_FRAMES = 1008  # the roll period in frames when the message's cycle time is not known (16 x 63)
CONFIRM = 4  # frames of an unexpected trip authenticated in sequence before the receiver follows it
SEARCH_AFTER = 16  # failures since the last accepted frame before the wide trip search opens
ATTACK_LIMIT = 3  # failures among the last ATTACK_WINDOW checks: reported as an attack (never a lock-out)
ATTACK_WINDOW = 64


class KeyFileError(Exception):
    """A key file that must not be used; the message is the one line shown to the user."""


def load_keys(path: str | Path) -> dict[str, bytes]:
    """Keys by message name from a TOML file `[keys] VALVE_CMD = "hex"`; refuses a file others can read."""
    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        raise KeyFileError(f"{p}: key file not found") from None
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise KeyFileError(
            f"{p}: key file is accessible by group or others (mode {stat.S_IMODE(st.st_mode):o}); "
            f"run 'chmod 600 {p}'"
        )
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise KeyFileError(f"{p}: not valid TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise KeyFileError(f"{p}: cannot read key file: {exc}") from None
    table = data.get("keys", {})
    if not isinstance(table, dict):
        raise KeyFileError(f"{p}: 'keys' must be a table ([keys] NAME = \"hex\")")
    keys: dict[str, bytes] = {}
    for name, value in table.items():
        try:
            key = bytes.fromhex(str(value))
        except ValueError:
            raise KeyFileError(f"{p}: [keys] {name}: not a hex string") from None
        if len(key) < 16:
            raise KeyFileError(f"{p}: [keys] {name}: key shorter than 128 bits")
        keys[name] = key
    if not keys:
        raise KeyFileError(f"{p}: no [keys] entries")
    return keys


def generate_keys(path: str | Path, names: list[str]) -> Path:
    """Write fresh random 256-bit keys for `names`, readable by the owner only."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    body = "[keys]\n" + "".join(f'{n} = "{secrets.token_hex(32)}"\n' for n in names)
    fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(body)
    os.chmod(p, 0o600)
    return p


def authenticator(key: bytes) -> Callable[[Message, bytes, int], bytes]:
    """cantools' SecOCAuthenticatorFn for `key`: the full HMAC-SHA256 of the authentication data."""

    def fn(_msg: Message, auth_data: bytes, _freshness: int) -> bytes:
        return hmac.new(key, auth_data, hashlib.sha256).digest()

    return fn


def truncate_mac(digest: bytes, bits: int) -> int:
    """The first `bits` bits of the authenticator, as the integer the MAC signal carries."""
    return int.from_bytes(digest[: (bits + 7) // 8], "big") >> ((8 - bits % 8) % 8)


RETRY_S = 1.0  # a failed trip-file write is retried after this (or at the next set)
_LIVE_STORES: weakref.WeakValueDictionary[str, TripStore] = weakref.WeakValueDictionary()


class TripStore:
    """Trip counters by message name in a JSON file (written atomically); in memory when path is None.

    `set` never waits for the disk: a writer thread puts the latest counters in the file (many sets between
    two writes are one write). Sets come from inside the 1 kHz cycle (a sender's roll, a receiver's new trip:
    each about once a second) and a synchronous write cost ~1 ms there, a missed cycle each time. The file
    lags the counters by one write (~1 ms): a sender killed in that window after a roll starts again on the
    trip it was on, which its receivers refuse as replays until its next roll (<= 1 s), never accept.
    `flush()` (called at exit) returns when the file holds every set."""

    def __init__(self, path: str | Path | None) -> None:
        self.path = Path(path).absolute() if path is not None else None
        self._trips: dict[str, int] = {}
        if self.path is not None:
            prev = _LIVE_STORES.get(str(self.path))
            if prev is not None:  # a restart within this process (tests, a bench): the file first
                prev.flush()
            _LIVE_STORES[str(self.path)] = self
            if self.path.exists():
                self._trips = {k: int(v) for k, v in json.loads(self.path.read_text()).items()}
        self._cond = threading.Condition()
        self._wanted = self._written = 0  # sets made, sets in the file
        self._writer: threading.Thread | None = None
        self.error: OSError | None = None  # the last write's failure, until a write succeeds

    def get(self, name: str) -> int:
        return self._trips.get(name, 0)

    def set(self, name: str, trip: int) -> None:
        with self._cond:
            self._trips[name] = trip
            if self.path is None:
                return
            self._wanted += 1
            if self._writer is None:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                self._writer = threading.Thread(target=self._write_loop, name="trip-store", daemon=True)
                self._writer.start()
                atexit.register(self.flush)
            self._cond.notify_all()

    def _write_loop(self) -> None:
        assert self.path is not None
        tmp = self.path.with_suffix(".tmp")
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._written < self._wanted)
                wanted, text = self._wanted, json.dumps(self._trips)
            try:
                tmp.write_text(text)
                os.replace(tmp, self.path)
            except OSError as exc:  # the disk refused: flush() says so; again at the next set, or in 1 s
                self.error = exc
                with self._cond:
                    self._cond.wait_for(functools.partial(self._set_since, wanted), RETRY_S)
                continue
            with self._cond:
                self._written, self.error = wanted, None
                self._cond.notify_all()

    def _set_since(self, wanted: int) -> bool:
        return self._wanted > wanted

    def flush(self, timeout: float = 5.0) -> bool:
        """Wait until the file holds every set so far (False: the disk did not answer within `timeout`)."""
        with self._cond:
            return self._cond.wait_for(lambda: self._written >= self._wanted, timeout)


def roll_frames(cycle_time_s: float) -> int:
    """The roll period of a message sent every `cycle_time_s`: about ROLL_S, a whole number of COUNTER
    periods, so the E2E COUNTER runs on without a jump across the roll (receivers without the key see no
    gap)."""
    if cycle_time_s <= 0:
        return ROLL_FRAMES
    return COUNTER_MODULO * max(1, round(ROLL_S / cycle_time_s / COUNTER_MODULO))


class FreshnessTx:
    """A sender's freshness value: a new trip at start and every `roll` frames, one count per frame.

    The periodic roll is the resynchronisation point: a receiver that lost track (a long gap, its own
    restart) recognises the first frames of a new trip from the 4-bit COUNTER alone, so it is back in step
    within one roll period without any extra frame on the bus.
    """

    def __init__(self, name: str, store: TripStore, roll: int = ROLL_FRAMES) -> None:
        if roll < COUNTER_MODULO or roll % COUNTER_MODULO:
            raise ValueError(f"{name}: roll period {roll} is not a multiple of {COUNTER_MODULO} frames")
        self.name = name
        self.store = store
        self.roll = roll
        self.trip = store.get(name) + 1
        store.set(name, self.trip)
        self.count = -1

    def next(self) -> int:
        self.count += 1
        if self.count >= self.roll:
            self.trip += 1
            self.store.set(self.name, self.trip)
            self.count = 0
        return (self.trip << 32) | self.count


class FreshnessRx:
    """A receiver's view of one sender's freshness: reconstructs the full value from the 4-bit COUNTER, and
    decides what an authenticated frame may do to that view. No lock-out: a frame without the key can neither
    stop genuine frames being accepted nor move the view (docs/reliability.md, "SecOC under a forged burst").

    Acceptance window (each candidate is one chance in 2**bits for a forger, so it is kept small):
    * in step (`synced`): the next two counts with the frame's low bits (up to 31 frames lost), running on
      into the next trip across the sender's roll (the receiver knows the roll period from the DBC): such a
      frame is accepted at once;
    * an unexpected trip: the first 16 frames of the next `TRIP_WINDOW` trips (the sender restarted), and,
      after `SEARCH_AFTER` failures since the last accepted frame (or at start), trips up to `ACQUIRE_TRIPS`
      ahead at their very first frame (COUNTER 0). Such a frame is pending: nothing is accepted or persisted
      until `CONFIRM` frames of that trip authenticate in sequence (a chance MAC match of a forged frame
      must not move the receiver away from the genuine sender). The one exception is the receiver's own
      start: with nothing in step yet, the next `TRIP_WINDOW` trips' first 16 frames are accepted at once.
    A frame that authenticates against a value already passed (one of the last 16 counts) is a replay or a
    duplicate (`reused`). A failure or a replay changes nothing but the counters: `attack` is raised while
    `ATTACK_LIMIT` of the last `ATTACK_WINDOW` checks failed (a report for status and logs, never a lock).
    """

    def __init__(self, name: str, store: TripStore, roll: int = ROLL_FRAMES) -> None:
        self.name = name
        self.store = store
        self.roll = roll
        self.trip = store.get(name)
        self.count = -1  # -1: out of step (nothing accepted since start)
        self.checks = 0
        self.fail_at: deque[int] = deque()  # check numbers of the failures within the attack window
        self.failures = 0  # frames that did not authenticate (or replayed a value), in total
        self.fails_since_ok = 0  # ... since the last accepted frame (opens the wide search)
        self.attack = False
        self.attacks = 0  # times `attack` was raised
        self.pending: int | None = None  # an unexpected trip's last authenticated frame, not yet confirmed
        self.pending_run = 0
        # (trip, first, last): the counts the last accepted frame skipped
        self.behind: tuple[int, int, int] | None = None

    @property
    def synced(self) -> bool:
        return self.count >= 0

    def _in_step(self, counter: int) -> list[int]:
        base = self.count + 1 + ((counter - (self.count + 1)) % COUNTER_MODULO)
        out = []
        for k in range(LOSS_WINDOW):
            p = base + k * COUNTER_MODULO
            out.append((self.trip << 32) | p if p < self.roll else ((self.trip + 1) << 32) | (p - self.roll))
        return out

    def candidates(self, counter: int) -> Iterator[int]:
        """Freshness values the sender may have used for a frame carrying `counter`, most likely first."""
        if self.pending is not None:  # an unexpected trip found earlier: its next count first
            base = (self.pending & 0xFFFFFFFF) + 1
            yield (self.pending & ~0xFFFFFFFF) | (base + ((counter - base) % COUNTER_MODULO))
        steps = self._in_step(counter) if self.synced else []
        yield from steps
        for t in range(1, TRIP_WINDOW + 1):  # a new trip (a restart): its count began again at 0
            fv = ((self.trip + t) << 32) | counter
            if fv not in steps:
                yield fv
        searching = not self.synced or self.fails_since_ok >= SEARCH_AFTER
        if searching and counter == 0 and self.pending is None:
            for t in range(TRIP_WINDOW + 1, ACQUIRE_TRIPS + 1):
                yield (self.trip + t) << 32

    def late(self, counter: int) -> list[int]:
        """Counts the last accepted frame jumped over that carry `counter`. A frame authenticating there came
        from the genuine sender after the jump, so the jump was a forged frame's chance match: the receiver
        goes back to the genuine stream instead of refusing it (a forgery cannot desynchronise it)."""
        if self.behind is None:
            return []
        trip, lo, hi = self.behind
        return [
            (trip << 32) | p for p in range(lo + ((counter - lo) % COUNTER_MODULO), hi + 1, COUNTER_MODULO)
        ]

    def reused(self, counter: int) -> int | None:
        """The latest value already passed that carries `counter` (a replay of one of the last 16 frames)."""
        if not self.synced:
            return None
        p = self.count - ((self.count - counter) % COUNTER_MODULO)
        return (self.trip << 32) | p if p >= 0 else None

    def back(self, fv: int) -> int:
        """Record a frame found by `late`: back in the genuine stream at its count (nothing lost)."""
        self._check(False)
        return self._commit(fv >> 32, fv & 0xFFFFFFFF, 0)

    def _check(self, failed: bool) -> None:
        self.checks += 1
        if failed:
            self.fail_at.append(self.checks)
        while self.fail_at and self.fail_at[0] <= self.checks - ATTACK_WINDOW:
            self.fail_at.popleft()
        attack = len(self.fail_at) >= ATTACK_LIMIT
        if attack and not self.attack:
            self.attacks += 1
        self.attack = attack

    def verified(self, fv: int) -> int | None:
        """Record an authenticated frame (one of `candidates`): the frames lost before it when it is accepted,
        None while it is pending (an unexpected trip, not yet confirmed)."""
        self._check(False)
        trip, count = fv >> 32, fv & 0xFFFFFFFF
        if self.synced and fv in self._in_step(count % COUNTER_MODULO):
            pos = count if trip == self.trip else self.roll + count
            skipped = (
                (trip, self.count + 1, count - 1) if trip == self.trip and count > self.count + 1 else None
            )
            lost = self._commit(trip, count, pos - self.count - 1)
            self.behind = skipped
            return lost
        if self.pending is not None and trip == self.pending >> 32 and count > self.pending & 0xFFFFFFFF:
            self.pending, self.pending_run = fv, self.pending_run + 1
        else:
            self.pending, self.pending_run = fv, 1
        if not self.synced and trip <= self.trip + TRIP_WINDOW:
            return self._commit(trip, count, count)  # the receiver's start: nothing in step to protect
        if self.pending_run < CONFIRM:
            return None
        return self._commit(trip, count, count + 1 - CONFIRM)

    def _commit(self, trip: int, count: int, lost: int) -> int:
        self.pending, self.pending_run, self.behind = None, 0, None
        if trip != self.trip:
            self.trip = trip
            self.store.set(self.name, trip)
        self.count = count
        self.fails_since_ok = 0
        return lost

    def failed(self) -> None:
        """Record a frame that did not authenticate, or replayed a value already passed: counted, nothing
        else (a forger can neither move the receiver's view nor make it refuse the genuine sender)."""
        self.failures += 1
        self.fails_since_ok += 1
        self._check(True)

    def accept(self, fv: int) -> None:
        """Take `fv` as the last accepted value (tests and tools; the codec uses `verified`)."""
        self._commit(fv >> 32, fv & 0xFFFFFFFF, 0)
