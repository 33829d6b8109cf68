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
    FreshnessRx,
    FreshnessTx,
    KeyFileError,
    TripStore,
    generate_keys,
    load_keys,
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


def test_freshness_tx_counts_from_zero() -> None:
    tx = FreshnessTx("VALVE_CMD", TripStore(None))
    assert [tx.next() for _ in range(3)] == [(1 << 32) | 0, (1 << 32) | 1, (1 << 32) | 2]


def test_freshness_rx_candidates() -> None:
    """The receiver's guesses for COUNTER c: next values of its trip with low bits c, then restarts."""
    rx = FreshnessRx("VALVE_CMD", TripStore(None))
    rx.accept((1 << 32) | 37)  # trip 1, count 37 (low nibble 5)
    cands = list(rx.candidates(7))
    same_trip = [(1 << 32) | c for c in (39, 55, 71, 87)]  # 39 is the next count with low bits 7
    assert cands[:4] == same_trip
    assert cands[4:8] == [(2 << 32) | c for c in (7, 23, 39, 55)]
    assert all(c & 0xF == 7 for c in cands)
    assert all(c > (1 << 32) | 37 for c in cands)  # never an old value: replays cannot match
