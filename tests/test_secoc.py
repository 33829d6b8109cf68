"""SecOC key files, MAC truncation and the freshness trip counter."""

from __future__ import annotations

import os
import re
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from hil.secoc import (
    ACQUIRE_TRIPS,
    ATTACK_LIMIT,
    ATTACK_WINDOW,
    CONFIRM,
    ROLL_FRAMES,
    SEARCH_AFTER,
    FreshnessRx,
    FreshnessTx,
    KeyFileError,
    TripStore,
    generate_keys,
    load_keys,
    roll_frames,
    truncate_mac,
)

KEY_HEX = "00112233445566778899aabbccddeeff"


def _key_file(path: Path, body: str, mode: int) -> Path:
    path.write_text(body)
    os.chmod(path, mode)
    return path


@pytest.mark.parametrize("mode", [0o640, 0o604, 0o660, 0o644, 0o700 | 0o070, 0o602])
def test_load_keys_refuses_group_or_other_access(tmp_path: Path, mode: int) -> None:
    p = _key_file(tmp_path / "keys.toml", f'[keys]\nVALVE_CMD = "{KEY_HEX}"\n', mode)
    with pytest.raises(KeyFileError) as exc:
        load_keys(p)
    msg = str(exc.value)
    assert "\n" not in msg
    assert str(p) in msg and f"chmod 600 {p}" in msg
    assert f"{mode:o}" in msg


@pytest.mark.parametrize("mode", [0o600, 0o400])
def test_load_keys_accepts_owner_only(tmp_path: Path, mode: int) -> None:
    p = _key_file(
        tmp_path / "keys.toml", f'[keys]\nVALVE_CMD = "{KEY_HEX}"\nOPERATOR_CMD = "{"ab" * 32}"\n', mode
    )
    keys = load_keys(p)
    assert keys == {"VALVE_CMD": bytes(range(0x00, 0x100, 0x11)), "OPERATOR_CMD": b"\xab" * 32}


@pytest.mark.parametrize(
    ("body", "problem"),
    [
        (f'[keys]\nVALVE_CMD = "{KEY_HEX[:-2]}"\n', "shorter than 128 bits"),  # 120 bits
        ('[keys]\nVALVE_CMD = ""\n', "shorter than 128 bits"),
        ('[keys]\nVALVE_CMD = "not hex at all, not hex at all!"\n', "not a hex string"),
        ("[keys]\n", "no [keys] entries"),
        ("keys = [", "not valid TOML"),
        ('keys = "00112233445566778899aabbccddeeff"\n', "'keys' must be a table"),
    ],
    ids=["short", "empty", "not-hex", "no-keys", "bad-toml", "not-a-table"],
)
def test_load_keys_refuses_bad_content(tmp_path: Path, body: str, problem: str) -> None:
    p = _key_file(tmp_path / "keys.toml", body, 0o600)
    with pytest.raises(KeyFileError, match=re.escape(problem)) as exc:
        load_keys(p)
    assert "\n" not in str(exc.value) and str(p) in str(exc.value)


def test_load_keys_unreadable_content(tmp_path: Path) -> None:
    p = tmp_path / "keys.toml"
    p.write_bytes(b'[keys]\nVALVE_CMD = "\xff\xfe"\n')
    p.chmod(0o600)
    with pytest.raises(KeyFileError, match="cannot read key file") as exc:
        load_keys(p)
    assert "\n" not in str(exc.value)
    d = tmp_path / "dir.toml"
    d.mkdir(mode=0o700)
    with pytest.raises(KeyFileError, match="cannot read key file"):
        load_keys(d)


def test_load_keys_missing_file(tmp_path: Path) -> None:
    with pytest.raises(KeyFileError, match="key file not found"):
        load_keys(tmp_path / "nope.toml")


def test_generate_keys_writes_mode_600_under_any_umask(tmp_path: Path) -> None:
    old = os.umask(0)
    try:
        p = tmp_path / "sub" / "keys.toml"
        generate_keys(p, ["VALVE_CMD", "OPERATOR_CMD"])
    finally:
        os.umask(old)
    assert stat.S_IMODE(p.stat().st_mode) == 0o600
    keys = load_keys(p)
    assert set(keys) == {"VALVE_CMD", "OPERATOR_CMD"}
    assert all(len(k) == 32 for k in keys.values())
    assert keys["VALVE_CMD"] != keys["OPERATOR_CMD"]


def test_generate_keys_tightens_an_existing_file(tmp_path: Path) -> None:
    p = _key_file(tmp_path / "keys.toml", "old", 0o666)
    generate_keys(p, ["VALVE_CMD"])
    assert stat.S_IMODE(p.stat().st_mode) == 0o600
    first = load_keys(p)
    generate_keys(p, ["VALVE_CMD"])
    assert load_keys(p) != first  # fresh randomness each time


def test_keys_generate_command(tmp_path: Path) -> None:
    p = tmp_path / "keys.toml"
    r = subprocess.run(
        [sys.executable, "-m", "hil.cli", "keys", "generate", str(p)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert stat.S_IMODE(p.stat().st_mode) == 0o600
    assert set(load_keys(p)) == {"VALVE_CMD", "OPERATOR_CMD"}
    assert "mode 600" in r.stdout


DIGEST = bytes.fromhex("abcdef0123456789") + bytes(24)


@pytest.mark.parametrize(
    ("bits", "expected"),
    [
        (16, 0xABCD),  # the first two bytes
        (32, 0xABCDEF01),
        (8, 0xAB),
        (12, 0xABC),  # 1010 1011 1100 -> the first 12 bits
        (4, 0xA),
        (1, 1),  # 0xAB = 1010 1011: first bit 1
        (3, 0b101),
        (20, 0xABCDE),
        (64, 0xABCDEF0123456789),
    ],
)
def test_truncate_mac_by_hand(bits: int, expected: int) -> None:
    assert truncate_mac(DIGEST, bits) == expected


def test_truncate_mac_fits_the_signal() -> None:
    ones = b"\xff" * 32
    for bits in range(1, 65):
        assert truncate_mac(ones, bits) == 2**bits - 1


def test_trip_store_persists_and_sender_trip_advances(tmp_path: Path) -> None:
    path = tmp_path / "state" / "trips.json"
    trips = [FreshnessTx("VALVE_CMD", TripStore(path)).trip for _ in range(3)]
    assert trips == [1, 2, 3]
    assert TripStore(path).get("VALVE_CMD") == 3
    assert TripStore(path).get("OPERATOR_CMD") == 0
    assert not path.with_suffix(".tmp").exists()


def test_in_memory_trip_store_writes_nothing(tmp_path: Path) -> None:
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        store = TripStore(None)
        store.set("VALVE_CMD", 5)
        assert store.get("VALVE_CMD") == 5
    finally:
        os.chdir(cwd)
    assert list(tmp_path.iterdir()) == []


def test_freshness_tx_counts_from_zero_and_rolls() -> None:
    tx = FreshnessTx("VALVE_CMD", TripStore(None), roll=32)
    fvs = [tx.next() for _ in range(34)]
    assert fvs[:3] == [(1 << 32) | 0, (1 << 32) | 1, (1 << 32) | 2]
    assert fvs[31:] == [(1 << 32) | 31, (2 << 32) | 0, (2 << 32) | 1]  # a new trip every `roll` frames
    with pytest.raises(ValueError):
        FreshnessTx("VALVE_CMD", TripStore(None), roll=40)  # the COUNTER must run on across a roll


@pytest.mark.parametrize(("cycle_s", "frames"), [(0.001, 992), (0.020, 48), (0.0, ROLL_FRAMES)])
def test_roll_period_is_about_a_second_of_whole_counter_periods(cycle_s: float, frames: int) -> None:
    assert roll_frames(cycle_s) == frames


def test_freshness_rx_candidates() -> None:
    """In step, COUNTER c: the next two values of the trip with low bits c, then the next trips' starts."""
    rx = FreshnessRx("VALVE_CMD", TripStore(None))
    rx.accept((1 << 32) | 37)  # trip 1, count 37 (low nibble 5)
    cands = list(rx.candidates(7))
    assert cands == [(1 << 32) | 39, (1 << 32) | 55, (2 << 32) | 7, (3 << 32) | 7]
    assert all(c & 0xF == 7 for c in cands)
    assert all(c > (1 << 32) | 37 for c in cands)  # never an old value: replays cannot match


def test_freshness_rx_out_of_step_searches_later_trips_only() -> None:
    store = TripStore(None)
    store.set("VALVE_CMD", 5)
    rx = FreshnessRx("VALVE_CMD", store)
    assert not rx.synced
    assert list(rx.candidates(3)) == [(6 << 32) | 3, (7 << 32) | 3]  # never trip 5 again
    far = list(rx.candidates(0))  # a trip's first frame: searched up to ACQUIRE_TRIPS ahead
    assert far == [(t << 32) for t in range(6, 6 + ACQUIRE_TRIPS)]


def test_failures_never_move_or_lock_the_receiver() -> None:
    """Any number of frames without the key: counted and reported as an attack, nothing else. The genuine
    sender's next frame is accepted as if they had not been there (no lock-out, no desynchronisation)."""
    rx = FreshnessRx("VALVE_CMD", TripStore(None), roll=992)
    rx.accept((1 << 32) | 10)
    before = list(rx.candidates(11 & 0xF))
    for _ in range(ATTACK_LIMIT - 1):
        rx.failed()
    assert not rx.attack
    for _ in range(5000):
        rx.failed()
    assert rx.attack and rx.attacks == 1 and rx.failures == 5000 + ATTACK_LIMIT - 1
    assert (rx.trip, rx.count, rx.synced) == (1, 10, True)
    assert list(rx.candidates(11 & 0xF))[: len(before)] == before  # the in-step window is where it was
    assert rx.verified((1 << 32) | 11) == 0  # accepted at once, nothing lost
    for c in range(12, 12 + ATTACK_WINDOW):  # the report slides: clean checks clear it
        assert rx.verified((1 << 32) | c) == 0
    assert not rx.attack and rx.attacks == 1


def test_search_window_opens_only_after_failures() -> None:
    """In step, far trips are searched only after SEARCH_AFTER failures since the last accepted frame."""
    rx = FreshnessRx("VALVE_CMD", TripStore(None), roll=992)
    rx.accept((1 << 32) | 5)
    narrow = list(rx.candidates(0))
    assert len(narrow) == 4 and (10 << 32) not in narrow
    for _ in range(SEARCH_AFTER):
        rx.failed()
    wide = list(rx.candidates(0))
    assert wide[:4] == narrow and len(wide) == 4 + ACQUIRE_TRIPS - 2 and (10 << 32) in wide
    assert rx.verified((1 << 32) | 6) == 0
    assert list(rx.candidates(0)) == list(rx.candidates(0))[:4]  # closed again by the accepted frame


def test_unexpected_trip_needs_confirmation_and_a_forgery_cannot_break_it() -> None:
    """A restarted sender (trip + 1) is followed after CONFIRM frames in sequence; failures in between (a
    forger talking at the same time) neither reset nor advance the confirmation."""
    store = TripStore(None)
    rx = FreshnessRx("VALVE_CMD", store, roll=992)
    rx.accept((3 << 32) | 100)
    store.set("VALVE_CMD", 3)
    results = []
    for c in range(CONFIRM):
        results.append(rx.verified((4 << 32) | c))
        rx.failed()
        assert rx.trip == 3 or c == CONFIRM - 1
    assert results == [None] * (CONFIRM - 1) + [0]  # pending, then followed with nothing lost
    assert (rx.trip, rx.count, store.get("VALVE_CMD")) == (4, CONFIRM - 1, 4)


def test_predicted_roll_is_in_step() -> None:
    """The sender's roll (a new trip every `roll` frames) is expected: accepted at once, losses counted."""
    rx = FreshnessRx("VALVE_CMD", TripStore(None), roll=32)
    rx.accept((1 << 32) | 30)
    assert rx.verified((1 << 32) | 31) == 0
    assert rx.verified((2 << 32) | 0) == 0
    assert rx.verified((2 << 32) | 3) == 2


def test_reused_is_the_latest_value_with_the_counter() -> None:
    rx = FreshnessRx("VALVE_CMD", TripStore(None), roll=992)
    assert rx.reused(0) is None
    rx.accept((1 << 32) | 37)
    assert rx.reused(37 & 0xF) == (1 << 32) | 37
    assert rx.reused(3) == (1 << 32) | 35
    assert rx.reused(6) == (1 << 32) | 22


def test_freshness_rx_far_lead_is_confirmed_before_anything_moves() -> None:
    """A frame found by the wide search (64 trips ahead) is pending: nothing is accepted or persisted until
    CONFIRM frames of that trip authenticate in sequence, so a chance MAC match cannot ratchet the trip; a
    failure in between (a forged frame) does not drop it."""
    store = TripStore(None)
    store.set("VALVE_CMD", 10)
    rx = FreshnessRx("VALVE_CMD", store)
    far = (40 << 32) | 0
    assert far in list(rx.candidates(0))
    assert rx.verified(far) is None
    assert rx.trip == 10 and store.get("VALVE_CMD") == 10 and not rx.synced  # pending only
    rx.failed()
    assert next(iter(rx.candidates(1))) == (40 << 32) | 1  # still followed first
    results = [rx.verified((40 << 32) | c) for c in range(1, CONFIRM)]
    assert results == [None] * (CONFIRM - 2) + [0]
    assert rx.trip == 40 and store.get("VALVE_CMD") == 40  # confirmed: committed
    assert rx.verified((40 << 32) | CONFIRM) == 0
