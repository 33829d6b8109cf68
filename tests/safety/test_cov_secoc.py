"""hil/secoc.py rule by rule: the documented windows and limits (module docstring, docs/reliability.md),
the sender's roll, the receiver's count-and-latch (a failure window, not a lifetime count; unlock after a
run; probation; out of step after 16 failures in a row), and the key file's 128-bit floor.

Targeted tests of hil/secoc.py for `make coverage` and `make mutate` (tools/safety_quality.py).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hil.secoc import (
    ACQUIRE_TRIPS,
    COUNTER_MODULO,
    FAIL_LIMIT,
    FAIL_WINDOW,
    LOSS_WINDOW,
    ROLL_FRAMES,
    ROLL_S,
    TRIP_WINDOW,
    UNLOCK_AFTER,
    UNSYNC_AFTER,
    FreshnessRx,
    FreshnessTx,
    KeyFileError,
    TripStore,
    load_keys,
    roll_frames,
    truncate_mac,
)

TRIP = 1 << 32


def test_the_documented_windows_and_limits() -> None:
    """The numbers docs/reliability.md and the module docstring give (31 frames lost, 4 candidates...)."""
    assert COUNTER_MODULO == 16 and LOSS_WINDOW * COUNTER_MODULO - 1 == 31
    assert (TRIP_WINDOW, ACQUIRE_TRIPS, ROLL_S, ROLL_FRAMES) == (2, 64, 1.0, 16 * 63)
    assert (FAIL_LIMIT, FAIL_WINDOW, UNLOCK_AFTER, UNSYNC_AFTER) == (3, 64, 4, 16)


@pytest.mark.parametrize(
    ("cycle_s", "frames"),
    [(0.001, 992), (0.010, 96), (0.020, 48), (0.5, 16), (2.0, 16), (-1.0, 1008), (0.0, 1008)],
)
def test_the_roll_is_a_whole_number_of_counter_periods_near_a_second(cycle_s: float, frames: int) -> None:
    assert roll_frames(cycle_s) == frames and frames % 16 == 0 and frames >= 16


def test_truncate_mac_keeps_the_leading_bits() -> None:
    digest = bytes([0b10110011, 0b01011100]) + bytes(30)
    assert truncate_mac(digest, 16) == 0b1011001101011100
    assert truncate_mac(digest, 9) == 0b101100110
    assert truncate_mac(digest, 8) == 0b10110011
    assert truncate_mac(digest, 7) == 0b1011001


# -- keys --------------------------------------------------------------------------------------------------
def write_keys(tmp_path: Path, body: str) -> Path:
    p = tmp_path / "keys.toml"
    p.write_text(body)
    p.chmod(0o600)
    return p


def test_a_128_bit_key_is_enough_and_one_byte_less_is_refused(tmp_path: Path) -> None:
    assert load_keys(write_keys(tmp_path, f'[keys]\nVALVE_CMD = "{"ab" * 16}"\n')) == {
        "VALVE_CMD": b"\xab" * 16
    }
    with pytest.raises(KeyFileError, match=r"\[keys\] VALVE_CMD: key shorter than 128 bits"):
        load_keys(write_keys(tmp_path, f'[keys]\nVALVE_CMD = "{"ab" * 15}"\n'))


def test_a_key_file_without_a_keys_table_is_refused(tmp_path: Path) -> None:
    with pytest.raises(KeyFileError, match="no \\[keys\\] entries"):
        load_keys(write_keys(tmp_path, 'other = "x"\n'))
    with pytest.raises(KeyFileError, match="'keys' must be a table"):
        load_keys(write_keys(tmp_path, 'keys = "x"\n'))


# -- trip store and sender ---------------------------------------------------------------------------------
def test_trip_store_writes_the_json_file_atomically(tmp_path: Path) -> None:
    path = tmp_path / "state" / "sub" / "trips.json"  # directories made as needed
    store = TripStore(path)
    store.set("VALVE_CMD", 7)
    store.set("OPERATOR_CMD", 2)
    assert json.loads(path.read_text()) == {"VALVE_CMD": 7, "OPERATOR_CMD": 2}
    assert sorted(p.name for p in path.parent.iterdir()) == ["trips.json"]
    assert TripStore(path).get("VALVE_CMD") == 7


def test_the_sender_rolls_to_a_new_persisted_trip_every_roll_frames(tmp_path: Path) -> None:
    store = TripStore(tmp_path / "trips.json")
    tx = FreshnessTx("VALVE_CMD", store, roll=16)
    assert store.get("VALVE_CMD") == 1  # a start is a new trip, persisted before the first frame
    fvs = [tx.next() for _ in range(33)]
    assert fvs[0] == TRIP | 0 and fvs[15] == TRIP | 15
    assert fvs[16] == 2 * TRIP | 0 and fvs[32] == 3 * TRIP | 0
    assert TripStore(tmp_path / "trips.json").get("VALVE_CMD") == 3
    with pytest.raises(ValueError, match="roll period 8 is not a multiple of 16"):
        FreshnessTx("VALVE_CMD", store, roll=8)
    FreshnessTx("VALVE_CMD", store, roll=32)


# -- receiver ----------------------------------------------------------------------------------------------
def synced_rx(count: int = 0) -> FreshnessRx:
    rx = FreshnessRx("VALVE_CMD", TripStore(None))
    assert rx.verified(TRIP | count) and rx.synced
    return rx


def test_in_step_candidates_cover_31_lost_frames_and_the_next_two_trips() -> None:
    rx = synced_rx(5)
    assert list(rx.candidates(6)) == [TRIP | 6, TRIP | 22, 2 * TRIP | 6, 3 * TRIP | 6]
    assert list(rx.candidates(5)) == [TRIP | 21, TRIP | 37, 2 * TRIP | 5, 3 * TRIP | 5]  # never count 5 again
    assert max(c & 0xFFFFFFFF for c in rx.candidates(5) if c >> 32 == 1) - 5 - 1 == 31


def test_failures_lock_only_when_three_fall_within_the_last_64_checks() -> None:
    rx = synced_rx()
    count = 0
    for _ in range(5):  # a failure every 32 checks: never 3 within 64
        rx.failed()
        for _ in range(31):
            count += 1
            assert rx.verified(TRIP | count)
    assert not rx.locked and rx.locks == 0
    rx.failed()
    rx.failed()
    assert rx.locked and rx.locks == 1  # with the one 32 checks ago: 3 within 64


def test_a_failure_64_checks_old_no_longer_counts() -> None:
    rx = synced_rx()  # check 1
    rx.failed()  # check 2
    for c in range(1, 63):  # checks 3..64
        assert rx.verified(TRIP | c)
    rx.failed()  # check 65: the failure at check 2 is 63 checks back, in the window
    assert not rx.locked
    rx.failed()  # check 66: it is 64 back, out of the window: two failures left
    assert not rx.locked
    rx.failed()  # check 67: three within the window
    assert rx.locked


def test_locked_receiver_needs_four_in_a_row_and_a_failure_restarts_the_run() -> None:
    rx = synced_rx()
    for _ in range(FAIL_LIMIT):
        rx.failed()
    assert rx.locked
    assert [rx.verified(TRIP | c) for c in (1, 2, 3)] == [False] * 3
    rx.failed()  # the run starts again
    assert [rx.verified(TRIP | c) for c in (4, 5, 6)] == [False] * 3
    assert rx.verified(TRIP | 7) is False and not rx.locked  # the 4th in a row unlocks, itself refused
    assert rx.verified(TRIP | 8)
    assert rx.locks == 1
    rx.failed()  # probation: one more failure within the window locks again
    assert rx.locked and rx.locks == 2


def test_sixteen_failures_in_a_row_put_the_receiver_out_of_step() -> None:
    rx = synced_rx()
    for k in range(UNSYNC_AFTER - 1):
        rx.failed()
        assert rx.synced, k
    rx.failed()
    assert not rx.synced and rx.trip == 1
    assert list(rx.candidates(3)) == [2 * TRIP | 3, 3 * TRIP | 3]  # never its own trip again
    rx2 = synced_rx()
    for _ in range(UNSYNC_AFTER - 1):
        rx2.failed()
    rx2.verified(TRIP | 1)  # a success in between restarts the count
    for _ in range(UNSYNC_AFTER - 1):
        rx2.failed()
    assert rx2.synced


def test_a_new_trip_is_persisted_when_accepted() -> None:
    store = TripStore(None)
    rx = FreshnessRx("VALVE_CMD", store)
    assert rx.verified(2 * TRIP | 3)  # trip 2 is within TRIP_WINDOW of trip 0
    assert (rx.trip, rx.count, store.get("VALVE_CMD")) == (2, 3, 2)
    rx.accept(2 * TRIP | 4)
    assert rx.count == 4


def test_a_lead_of_another_far_trip_replaces_the_first() -> None:
    rx = FreshnessRx("VALVE_CMD", TripStore(None))
    assert not rx.verified(10 * TRIP)
    assert rx.lead == 10 * TRIP
    assert next(iter(rx.candidates(1))) == 10 * TRIP | 1  # the lead's next count is tried first
    assert not rx.verified(20 * TRIP)  # another far trip: a new lead, not a confirmation
    assert rx.lead == 20 * TRIP and rx.lead_run == 0
    assert [rx.verified(20 * TRIP | c) for c in (1, 2, 3)] == [False, False, False]
    assert rx.trip == 20 and rx.synced and not rx.locked and rx.lead is None  # committed after 4 in sequence
    assert rx.verified(20 * TRIP | 4)


def test_the_authenticator_is_the_full_hmac_sha256_of_the_authentication_data() -> None:
    import hashlib
    import hmac

    from hil.contract import default_contract
    from hil.secoc import authenticator

    msg = default_contract().by_name["VALVE_CMD"]
    data = bytes(range(16))
    for key in (b"k" * 16, b"j" * 32):
        assert authenticator(key)(msg, data, 5) == hmac.new(key, data, hashlib.sha256).digest()
    assert authenticator(b"k" * 16)(msg, data, 5) != authenticator(b"k" * 16)(msg, data + b"\0", 5)


# -- the one line a user sees for a bad key file -----------------------------------------------------------
@pytest.mark.parametrize(
    ("body", "mode", "line"),
    [
        (None, 0o600, "{p}: key file not found"),
        (
            '[keys]\nVALVE_CMD = "00"\n',
            0o640,
            "{p}: key file is accessible by group or others (mode 640); run 'chmod 600 {p}'",
        ),
        (
            '[keys]\nVALVE_CMD = "00"\n',
            0o604,
            "{p}: key file is accessible by group or others (mode 604); run 'chmod 600 {p}'",
        ),
        ("keys = [", 0o600, "{p}: not valid TOML: "),
        ('keys = "x"\n', 0o600, "{p}: 'keys' must be a table ([keys] NAME = \"hex\")"),
        ('[keys]\nVALVE_CMD = "zz"\n', 0o600, "{p}: [keys] VALVE_CMD: not a hex string"),
        ('[keys]\nVALVE_CMD = "0011"\n', 0o600, "{p}: [keys] VALVE_CMD: key shorter than 128 bits"),
        ("[keys]\n", 0o600, "{p}: no [keys] entries"),
    ],
    ids=["missing", "group", "others", "toml", "not-table", "not-hex", "short", "empty"],
)
def test_each_bad_key_file_is_refused_with_its_one_line(
    tmp_path: Path, body: str | None, mode: int, line: str
) -> None:
    p = tmp_path / "keys.toml"
    if body is not None:
        p.write_text(body)
        p.chmod(mode)
    with pytest.raises(KeyFileError) as info:
        load_keys(p)
    text = str(info.value)
    expected = line.format(p=p)
    assert text.startswith(expected) and (text == expected or expected.endswith(": "))
    assert "\n" not in text and info.value.__cause__ is None  # one line, no chained traceback


def test_an_unreadable_key_file_is_refused_with_its_one_line(tmp_path: Path) -> None:
    p = tmp_path / "keys.toml"
    p.write_bytes(b'[keys]\nVALVE_CMD = "\xff\xfe"\n')
    p.chmod(0o600)
    with pytest.raises(KeyFileError) as info:
        load_keys(p)
    assert str(info.value).startswith(f"{p}: cannot read key file: ")
    assert info.value.__cause__ is None and info.value.__suppress_context__


def test_generate_keys_makes_the_directories_and_replaces_an_older_longer_file(tmp_path: Path) -> None:
    from hil.secoc import generate_keys

    p = tmp_path / "a" / "b" / "keys.toml"
    generate_keys(p, ["VALVE_CMD", "OPERATOR_CMD", "ESTOP"])
    first = load_keys(p)
    generate_keys(p, ["VALVE_CMD"])  # shorter than the file it replaces: nothing of the old one may remain
    second = load_keys(p)
    assert set(second) == {"VALVE_CMD"} and second["VALVE_CMD"] != first["VALVE_CMD"]
    assert len(second["VALVE_CMD"]) == 32 and (p.stat().st_mode & 0o777) == 0o600
