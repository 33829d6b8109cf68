"""hil/secoc.py rule by rule: the documented windows and limits (module docstring, docs/reliability.md),
the sender's roll, the receiver's rules without a lock-out (a failure changes only the counters; the attack
report over a sliding window; an unexpected trip pending until CONFIRM frames in sequence; the wide search
only after SEARCH_AFTER failures; back to the genuine stream after a forged chance match; replays), and the
key file's 128-bit floor.

Targeted tests of hil/secoc.py for `make coverage` and `make mutate` (tools/safety_quality.py).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from hil.secoc import (
    ACQUIRE_TRIPS,
    ATTACK_LIMIT,
    ATTACK_WINDOW,
    CONFIRM,
    COUNTER_MODULO,
    LOSS_WINDOW,
    ROLL_FRAMES,
    ROLL_S,
    SEARCH_AFTER,
    TRIP_WINDOW,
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
    assert (CONFIRM, SEARCH_AFTER, ATTACK_LIMIT, ATTACK_WINDOW) == (4, 16, 3, 64)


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
    assert store.flush()
    assert json.loads(path.read_text()) == {"VALVE_CMD": 7, "OPERATOR_CMD": 2}
    assert sorted(p.name for p in path.parent.iterdir()) == ["trips.json"]
    assert TripStore(path).get("VALVE_CMD") == 7


def test_trip_store_sets_never_wait_and_the_last_one_reaches_the_file(tmp_path: Path) -> None:
    """Many sets (a writer thread coalesces them) end as the latest counters in the file; a store opened on
    the same path in this process (a restart in a test or a bench) first waits for the pending write."""
    path = tmp_path / "trips.json"
    store = TripStore(path)
    for trip in range(1, 201):
        store.set("VALVE_CMD", trip)
    assert TripStore(path).get("VALVE_CMD") == 200  # the restart sees the last set, not a stale one
    assert json.loads(path.read_text()) == {"VALVE_CMD": 200} and store.error is None


def test_trip_store_writes_every_set_that_follows_a_write(tmp_path: Path) -> None:
    """A set after the file was written is written too (each roll reaches the file, not only the first)."""
    path = tmp_path / "trips.json"
    store = TripStore(path)
    for trip in (1, 2, 3):
        store.set("VALVE_CMD", trip)
        assert store.flush() and json.loads(path.read_text()) == {"VALVE_CMD": trip}


def failed_write(store: TripStore, within_s: float = 30.0) -> OSError | None:
    """The store's write failure once its writer thread has tried (flush never succeeds meanwhile: the file
    cannot be written). A fixed wait would race the thread on a loaded machine: a slow first attempt left
    `error` still None after 0.5 s."""
    deadline = time.monotonic() + within_s
    while store.error is None and time.monotonic() < deadline:
        assert not store.flush(timeout=0.01)
    return store.error


def test_trip_store_reports_a_failing_write_and_recovers(tmp_path: Path) -> None:
    path = tmp_path / "trips.json"
    (tmp_path / "trips.tmp").mkdir()  # the atomic write's temporary file cannot be made
    store = TripStore(path)
    store.set("VALVE_CMD", 4)
    assert isinstance(failed_write(store), OSError)
    assert not path.exists() and store.get("VALVE_CMD") == 4  # in memory the counter holds
    (tmp_path / "trips.tmp").rmdir()
    store.set("VALVE_CMD", 5)
    assert store.flush() and store.error is None
    assert json.loads(path.read_text()) == {"VALVE_CMD": 5}


def test_trip_store_retries_a_failed_write_by_itself(tmp_path: Path) -> None:
    """A write the disk refused is tried again after RETRY_S (a second) even when no new set comes (a
    receiver's trip changes rarely): the file catches up once the disk is back; no failure before any write."""
    from hil.secoc import RETRY_S

    assert RETRY_S == 1.0
    path = tmp_path / "trips.json"
    store = TripStore(path)
    assert store.error is None  # nothing written yet, nothing failed
    (tmp_path / "trips.tmp").mkdir()
    store.set("VALVE_CMD", 4)
    assert isinstance(failed_write(store), OSError)
    (tmp_path / "trips.tmp").rmdir()
    assert store.flush(timeout=10.0) and store.error is None  # no further set: the retry wrote it
    assert json.loads(path.read_text()) == {"VALVE_CMD": 4}


def test_trip_store_is_written_at_exit(tmp_path: Path) -> None:
    """A process that ends normally (a daemon after SIGTERM) leaves its last counters in the file."""
    import subprocess
    import sys

    path = tmp_path / "trips.json"
    code = f"from hil.secoc import TripStore; s = TripStore({str(path)!r}); [s.set('VALVE_CMD', t) for t in range(1, 51)]"
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
    assert json.loads(path.read_text()) == {"VALVE_CMD": 50}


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
def synced_rx(count: int = 0, roll: int = ROLL_FRAMES) -> FreshnessRx:
    rx = FreshnessRx("VALVE_CMD", TripStore(None), roll)
    assert rx.verified(TRIP | count) == count and rx.synced  # the start: the next trips at once
    return rx


def test_in_step_candidates_cover_31_lost_frames_and_the_next_two_trips() -> None:
    rx = synced_rx(5)
    assert list(rx.candidates(6)) == [TRIP | 6, TRIP | 22, 2 * TRIP | 6, 3 * TRIP | 6]
    assert list(rx.candidates(5)) == [TRIP | 21, TRIP | 37, 2 * TRIP | 5, 3 * TRIP | 5]  # never count 5 again
    assert max(c & 0xFFFFFFFF for c in rx.candidates(5) if c >> 32 == 1) - 5 - 1 == 31


def test_in_step_frames_are_accepted_at_once_with_the_frames_lost_before_them() -> None:
    rx = synced_rx()
    assert rx.verified(TRIP | 1) == 0
    assert rx.verified(TRIP | 20) == 18  # counts 2..19 lost
    assert (rx.trip, rx.count) == (1, 20)


def test_the_predicted_roll_is_in_step_and_counts_the_frames_lost_across_it() -> None:
    rx = synced_rx(29, roll=32)
    assert list(rx.candidates(0)) == [2 * TRIP | 0, 2 * TRIP | 16, 3 * TRIP | 0]  # across the roll
    assert rx.verified(2 * TRIP | 0) == 2  # counts 30 and 31 of trip 1 lost, accepted at once
    assert (rx.trip, rx.count, rx.store.get("VALVE_CMD")) == (2, 0, 2)


def test_the_attack_report_needs_three_failures_within_the_last_64_checks_and_never_locks() -> None:
    rx = synced_rx()
    count = 0
    for _ in range(5):  # a failure every 32 checks: never 3 within 64
        rx.failed()
        for _ in range(31):
            count += 1
            assert rx.verified(TRIP | count) == 0
    assert not rx.attack and rx.attacks == 0 and rx.failures == 5
    rx.failed()
    rx.failed()
    assert rx.attack and rx.attacks == 1  # with the one 32 checks ago: 3 within 64
    rx.failed()
    assert rx.attacks == 1  # raised once while it holds
    assert rx.verified(TRIP | count + 1) == 0  # no lock-out: the genuine sender is accepted under attack
    assert rx.attack and rx.failures == 8


def test_a_failure_64_checks_old_no_longer_counts() -> None:
    rx = synced_rx()  # check 1
    rx.failed()  # check 2
    for c in range(1, 63):  # checks 3..64
        assert rx.verified(TRIP | c) == 0
    rx.failed()  # check 65: the failure at check 2 is 63 checks back, in the window
    assert not rx.attack
    rx.failed()  # check 66: it is 64 back, out of the window: two failures left
    assert not rx.attack
    rx.failed()  # check 67: three within the window
    assert rx.attack and rx.attacks == 1
    for c in range(63, 63 + 64):  # 64 clean checks: the report clears, the count of attacks stays
        rx.verified(TRIP | c)
    assert not rx.attack and rx.attacks == 1


def test_failures_never_move_the_receiver() -> None:
    rx = synced_rx(7)
    before = list(rx.candidates(8))
    for _ in range(SEARCH_AFTER - 1):
        rx.failed()
    assert (rx.synced, rx.trip, rx.count, rx.pending) == (True, 1, 7, None)
    assert list(rx.candidates(8)) == before
    for _ in range(100):
        rx.failed()
    assert (rx.synced, rx.trip, rx.count, rx.failures) == (True, 1, 7, 115)
    assert rx.verified(TRIP | 8) == 0 and rx.fails_since_ok == 0


def test_the_wide_search_opens_after_sixteen_failures_since_the_last_accepted_frame() -> None:
    rx = synced_rx()
    narrow = [TRIP | 16, TRIP | 32, 2 * TRIP, 3 * TRIP]
    for _ in range(SEARCH_AFTER - 1):
        rx.failed()
    assert list(rx.candidates(0)) == narrow
    rx.failed()
    wide = list(rx.candidates(0))
    assert wide == narrow + [t * TRIP for t in range(TRIP_WINDOW + 2, ACQUIRE_TRIPS + 2)]
    assert list(rx.candidates(1)) == [TRIP | 1, TRIP | 17, 2 * TRIP | 1, 3 * TRIP | 1]  # first frame only
    assert rx.verified(TRIP | 1) == 0
    assert list(rx.candidates(0)) == narrow  # an accepted frame closes it again


def test_out_of_step_the_receiver_searches_later_trips_only() -> None:
    rx = FreshnessRx("VALVE_CMD", TripStore(None))
    rx.store.set("VALVE_CMD", 5)
    rx = FreshnessRx("VALVE_CMD", rx.store)  # a restart: the last accepted trip from its state file
    assert list(rx.candidates(3)) == [6 * TRIP | 3, 7 * TRIP | 3]  # never its own trip again
    assert list(rx.candidates(0)) == [t * TRIP for t in range(6, 5 + ACQUIRE_TRIPS + 1)]


def test_at_start_the_next_two_trips_are_accepted_at_once_and_persisted() -> None:
    store = TripStore(None)
    rx = FreshnessRx("VALVE_CMD", store)
    assert rx.verified(2 * TRIP | 3) == 3  # trip 2 is within TRIP_WINDOW of trip 0
    assert (rx.trip, rx.count, store.get("VALVE_CMD")) == (2, 3, 2)
    rx.accept(2 * TRIP | 4)
    assert rx.count == 4


def test_a_far_trip_at_start_is_pending_until_confirmed() -> None:
    store = TripStore(None)
    rx = FreshnessRx("VALVE_CMD", store)
    assert rx.verified(10 * TRIP) is None
    assert (rx.pending, rx.synced, store.get("VALVE_CMD")) == (10 * TRIP, False, 0)  # nothing persisted
    assert next(iter(rx.candidates(1))) == 10 * TRIP | 1  # the pending trip's next count is tried first
    assert 20 * TRIP not in set(rx.candidates(0))  # no second far trip while one is pending


def test_an_unexpected_trip_is_followed_after_four_frames_in_sequence() -> None:
    store = TripStore(None)
    rx = FreshnessRx("VALVE_CMD", store)
    rx.verified(TRIP | 9)
    assert [rx.verified(3 * TRIP | c) for c in range(CONFIRM - 1)] == [None] * (CONFIRM - 1)
    assert (rx.trip, rx.count, store.get("VALVE_CMD")) == (1, 9, 1)  # pending: nothing moved
    rx.failed()  # a forged frame in between neither resets nor advances the run
    assert rx.pending_run == CONFIRM - 1
    assert rx.verified(3 * TRIP | CONFIRM - 1) == 0  # the restarted sender lost its first CONFIRM - 1 frames
    assert (rx.trip, rx.count, rx.pending, store.get("VALVE_CMD")) == (3, CONFIRM - 1, None, 3)


def test_a_pending_run_restarts_on_another_trip_or_a_count_not_later() -> None:
    rx = synced_rx()
    assert rx.verified(2 * TRIP | 5) is None and rx.pending_run == 1
    assert rx.verified(2 * TRIP | 6) is None and rx.pending_run == 2
    assert rx.verified(2 * TRIP | 6) is None and rx.pending_run == 1  # not later: the run starts again
    assert rx.verified(3 * TRIP | 7) is None and (rx.pending, rx.pending_run) == (3 * TRIP | 7, 1)
    assert rx.verified(TRIP | 1) == 0  # the genuine stream in step: accepted, the pending trip dropped
    assert (rx.pending, rx.pending_run, rx.trip) == (None, 0, 1)


def test_the_genuine_sender_behind_a_forged_chance_match_brings_the_receiver_back() -> None:
    rx = synced_rx()
    assert rx.late(1) == []  # nothing jumped over
    assert rx.verified(TRIP | 1) == 0 and rx.behind is None  # no jump: nothing skipped
    assert rx.verified(TRIP | 20) == 18  # the chance match: counts 2..19 jumped over
    assert rx.behind == (1, 2, 19)
    assert rx.late(2) == [TRIP | 2, TRIP | 18] and rx.late(5) == [TRIP | 5]
    assert rx.back(TRIP | 2) == 0  # the genuine sender's next frame: back at its count, nothing lost
    assert (rx.trip, rx.count, rx.behind) == (1, 2, None)
    assert rx.verified(TRIP | 3) == 0


def test_a_jump_across_the_roll_leaves_nothing_behind() -> None:
    rx = synced_rx(20, roll=32)
    assert rx.verified(2 * TRIP | 1) == 12  # counts 21..31 and 0 of the next trip
    assert rx.behind is None and rx.late(5) == []


def test_a_replay_is_the_latest_passed_value_with_its_counter() -> None:
    assert FreshnessRx("VALVE_CMD", TripStore(None)).reused(0) is None  # nothing passed yet
    rx = synced_rx(20)
    assert rx.reused(4) == TRIP | 20  # the frame just accepted, sent again
    assert rx.reused(5) == TRIP | 5
    rx2 = synced_rx(5)
    assert rx2.reused(6) is None  # count -10: before the trip began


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


# -- the rules the mutation run found unpinned (docs/mutation.md) ------------------------------------------
def test_a_bad_roll_period_is_refused_with_its_one_line() -> None:
    with pytest.raises(ValueError) as info:
        FreshnessTx("VALVE_CMD", TripStore(None), roll=40)
    assert str(info.value) == "VALVE_CMD: roll period 40 is not a multiple of 16 frames"


def test_a_fresh_receiver_reports_no_attack() -> None:
    """Before any frame: out of step, no attack reported (status shows a boolean false, not null)."""
    rx = FreshnessRx("VALVE_CMD", TripStore(None))
    assert rx.attack is False and rx.attacks == 0 and rx.failures == 0 and not rx.synced
    assert rx.late(0) == [] and rx.late(7) == []  # nothing accepted, so nothing jumped over


def test_every_raised_attack_report_is_counted() -> None:
    """`attacks` counts the times the report was raised: twice after two separate bursts."""
    rx = synced_rx()
    count = 0
    for burst in (1, 2):
        for _ in range(ATTACK_LIMIT):
            rx.failed()
        assert rx.attack and rx.attacks == burst
        for _ in range(ATTACK_WINDOW):  # 64 clean checks: the report clears
            count += 1
            assert rx.verified(TRIP | count) == 0
        assert not rx.attack
    assert rx.attacks == 2 and rx.failures == 2 * ATTACK_LIMIT


def test_the_pending_trips_next_count_is_the_first_later_one_with_the_counter() -> None:
    """Pending at count 5 of trip 3: a frame with COUNTER c is tried first at the next count after 5 with
    low bits c (6 for c=6, 20 for c=4, 21 for c=5: never count 5 or an earlier one again)."""
    rx = synced_rx()
    assert rx.verified(3 * TRIP | 5) is None and rx.pending == 3 * TRIP | 5
    first = {c: next(iter(rx.candidates(c))) for c in (4, 5, 6)}
    assert first == {4: 3 * TRIP | 20, 5: 3 * TRIP | 21, 6: 3 * TRIP | 6}
    # beyond the trip's first 16 counts: pending at count 16 (found at 15, then 16), COUNTER 1 -> count 17
    rx = synced_rx()
    assert rx.verified(3 * TRIP | 15) is None and rx.verified(next(iter(rx.candidates(0)))) is None
    assert rx.pending == 3 * TRIP | 16 and next(iter(rx.candidates(1))) == 3 * TRIP | 17


def test_a_single_skipped_frame_can_be_brought_back() -> None:
    """A jump over one count (0 -> 2) is remembered: the genuine frame at count 1 brings the receiver back."""
    rx = synced_rx()
    assert rx.verified(TRIP | 2) == 1 and rx.behind == (1, 1, 1)
    assert rx.late(1) == [TRIP | 1]
    assert rx.back(TRIP | 1) == 0 and (rx.count, rx.behind) == (1, None)


def test_the_jumping_frame_itself_is_never_late() -> None:
    """Counts 2..19 jumped over by the frame at count 20: a frame carrying COUNTER 4 may be the genuine one
    at count 4, but never count 20 again (that is the accepted frame, replayed)."""
    rx = synced_rx()
    rx.verified(TRIP | 1)
    assert rx.verified(TRIP | 20) == 18 and rx.behind == (1, 2, 19)
    assert rx.late(4) == [TRIP | 4]
    assert rx.late(3) == [TRIP | 3, TRIP | 19]


def test_back_in_the_genuine_stream_is_a_good_check_not_a_failure() -> None:
    """Two failures, then the genuine frame behind a chance match: still only two failures in the window."""
    rx = synced_rx()
    assert rx.verified(TRIP | 20) == 19
    rx.failed()
    rx.failed()
    assert rx.back(TRIP | 1) == 0
    assert not rx.attack and rx.failures == 2 and len(rx.fail_at) == ATTACK_LIMIT - 1


def test_a_replay_of_the_trips_first_frame_is_recognised() -> None:
    """Count 0 is a value already passed once the receiver is past it: a frame with COUNTER 0 replays it."""
    rx = synced_rx(5)
    assert rx.reused(0) == TRIP | 0
    assert synced_rx(0).reused(0) == TRIP | 0  # the frame just accepted, sent again
