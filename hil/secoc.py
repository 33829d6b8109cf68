"""SecOC-style authentication of the safety-relevant commands (VALVE_CMD, OPERATOR_CMD).

* Authenticator: HMAC-SHA256 over cantools' SecOC authentication data (data id, authentic payload, 64-bit
  freshness value), truncated to the message's `SecOCAuthTxBitLength` and carried in its MAC signal.
* Freshness value: (trip << 32) | count. `count` advances by one per frame and its low four bits are the E2E
  COUNTER, so no extra freshness bits travel on the bus; `trip` advances by one each time a sender starts
  and is kept in a small state file next to the keys, so frames of an earlier run (or recorded by an
  attacker) can never be fresh again. A receiver keeps the last accepted trip in its own state file.
* Keys: one 128-bit (or longer) key per secured message in a TOML file that must not be readable or
  writable by others (`load_keys` refuses it otherwise). Provisioning: `hil keys generate FILE`.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import secrets
import stat
import tomllib
from collections.abc import Callable, Iterator
from pathlib import Path

from cantools.database.can import Message

COUNTER_MODULO = 16
LOSS_WINDOW = 4  # accept up to 4 * 16 - 1 lost frames within a trip
TRIP_WINDOW = 4  # accept a sender that restarted up to 4 times unseen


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


class TripStore:
    """Trip counters by message name in a JSON file (written atomically); in memory when path is None."""

    def __init__(self, path: str | Path | None) -> None:
        self.path = Path(path) if path is not None else None
        self._trips: dict[str, int] = {}
        if self.path is not None and self.path.exists():
            self._trips = {k: int(v) for k, v in json.loads(self.path.read_text()).items()}

    def get(self, name: str) -> int:
        return self._trips.get(name, 0)

    def set(self, name: str, trip: int) -> None:
        self._trips[name] = trip
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            tmp = self.path.with_suffix(".tmp")
            tmp.write_text(json.dumps(self._trips))
            os.replace(tmp, self.path)


class FreshnessTx:
    """A sender's freshness value: a new trip at start, then one count per frame."""

    def __init__(self, name: str, store: TripStore) -> None:
        self.trip = store.get(name) + 1
        store.set(name, self.trip)
        self.count = -1

    def next(self) -> int:
        self.count += 1
        return (self.trip << 32) | self.count


class FreshnessRx:
    """A receiver's view of one sender's freshness: reconstructs the full value from the 4-bit COUNTER."""

    def __init__(self, name: str, store: TripStore) -> None:
        self.name = name
        self.store = store
        self.trip = store.get(name)
        self.count = -1  # nothing accepted in this trip yet

    def candidates(self, counter: int) -> Iterator[int]:
        """Freshness values the sender may have used for a frame carrying `counter`, most likely first."""
        base = self.count + 1 + ((counter - (self.count + 1)) % COUNTER_MODULO)
        for k in range(LOSS_WINDOW):
            yield (self.trip << 32) | (base + k * COUNTER_MODULO)
        for t in range(1, TRIP_WINDOW + 1):  # the sender restarted: its count began again at 0
            for k in range(LOSS_WINDOW):
                yield ((self.trip + t) << 32) | (counter + k * COUNTER_MODULO)

    def accept(self, fv: int) -> None:
        trip, count = fv >> 32, fv & 0xFFFFFFFF
        if trip != self.trip:
            self.trip = trip
            self.store.set(self.name, trip)
        self.count = count
