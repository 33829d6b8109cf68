"""Late joiners and lossy links (hil.telemetry.reliable over zenoh.ext): a subscriber that joins late gets
the publisher's history, one that starts first gets every sample, a throttled one counts exactly what it
did not get; tools wait for the daemon; the docs' enum tables are the code's enums.

Each test has its own loopback port and vehicle; every wait is on samples, with a deadline."""

from __future__ import annotations

import importlib
import json
import re
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from controller.record import CycleRecord
from hil.config.base import ConfigError
from hil.config.common import TelemetryConfig, ZenohConfig
from hil.telemetry.keys import Keys
from hil.telemetry.link import TelemetryLink
from hil.telemetry.reliable import Follower, KeyCounts
from hil.telemetry.schema import unpack_raw
from hil.telemetry.session import open_session, release, wait_session
from tests.telemetry.conftest import REPO, Collector

# Small socket buffers make a slow subscriber's link back up within a few hundred samples (a thin radio
# link, not loopback's megabytes), so the test stays short and the publisher really has to drop.
THIN = "#so_rcvbuf=65536;so_sndbuf=65536"


def _tel(endpoint: str, keys: Keys, **fields: Any) -> TelemetryLink:
    tcfg = TelemetryConfig(
        vehicle=keys.vehicle, queue=100000, zenoh=ZenohConfig(connect=(endpoint,)), **fields
    )
    return TelemetryLink(tcfg, "{}", None, loop_hz=1000.0)  # the daemon's hand-off, its sidecar process


def _offer(tel: TelemetryLink, n: int, start: int = 0) -> None:
    rec = CycleRecord()
    for i in range(start, start + n):
        rec.t = i * 1e-3
        tel.offer(rec)


def _expected(keys: Keys, cycles: int) -> dict[str, int]:
    """What the publisher sends of `cycles` cycles at 1 kHz: every one raw, each JSON key at 50 Hz."""
    return {keys.raw: cycles, **dict.fromkeys(keys.json_topics, (cycles + 19) // 20)}


def _published(tel: TelemetryLink, keys: Keys) -> dict[str, int]:
    c = tel.counters()
    return {keys.raw: c["published_raw"], keys.state: c["published_state"],
            keys.estimate: c["published_estimate"], keys.health: c["published_health"]}  # fmt: skip


def _all_accounted(exp: dict[str, int]) -> Any:
    return lambda counts: all(counts[k].accounted >= n for k, n in exp.items())


@pytest.fixture
def listener(endpoint: str) -> Iterator[zenoh.Session]:
    s = open_session(ZenohConfig(listen=(endpoint + THIN,)), "tool")
    yield s
    release(s)


def _sentinel(listener: zenoh.Session, keys: Keys) -> tuple[Any, Collector]:
    """A plain subscriber to the raw key (its declaration, and the cycle numbers it got)."""
    got = Collector()
    sub = listener.declare_subscriber(keys.raw, lambda s: got.add(unpack_raw(s.payload.to_bytes())["seq"]))
    return sub, got


def _publish_all(tel: TelemetryLink, sentinel: Collector, n: int) -> None:
    """Cycles 0 .. n-1 offered and seen published by `sentinel`: the first alone, until the link is up."""
    _offer(tel, 1)
    sentinel.wait_for(lambda s: s == 0, 30)  # the link is up
    _offer(tel, n - 1, start=1)
    sentinel.wait_for(lambda s: s == n - 1, 60)  # all n published


def _raw_seqs(follower_keys: Keys) -> tuple[list[int], Any]:
    seqs: list[int] = []

    def on_sample(key: str, s: zenoh.Sample) -> None:
        if key == follower_keys.raw:
            seqs.append(unpack_raw(s.payload.to_bytes())["seq"])

    return seqs, on_sample


def test_a_throttled_subscriber_counts_exactly_the_samples_it_did_not_get(
    listener: zenoh.Session, endpoint: str, vehicle: str
) -> None:
    """A subscriber whose callback takes 2 ms gets 20000 cycles offered at once: the publisher drops what
    the backed-up link cannot take, the subscriber asks the cache for the gaps, and what it still lacks
    is reported as missed, sample for sample (the cycle numbers in the payloads are the independent check)."""
    keys = Keys("mobman", vehicle)
    seqs: list[int] = []

    def slow(key: str, s: zenoh.Sample) -> None:
        if key == keys.raw:
            seqs.append(unpack_raw(s.payload.to_bytes())["seq"])
        time.sleep(2e-3)  # the throttle under test: this subscriber handles at most 500 samples/s

    follower = Follower(listener, (keys.raw, *keys.json_topics), slow)
    tel = _tel(endpoint + THIN, keys, history_s=0.5)
    exp = _expected(keys, 20000)
    try:
        _offer(tel, 20000)
        # the last samples lost are revealed by the publishers' heartbeats, so the publisher stays up
        assert follower.wait(_all_accounted(exp), 120), (follower.report(), exp)
        counts = follower.report()
    finally:
        tel.close()
        follower.close()
    # every loss below is Zenoh's, none the hand-off's (and close added the final health sample)
    assert tel.dropped == 0 and _published(tel, keys) == exp | {keys.health: exp[keys.health] + 1}
    raw = counts[keys.raw]
    assert raw["missed"] > 1000, counts  # the throttle really lost samples (else this proves nothing)
    assert seqs == sorted(set(seqs))  # in order, no duplicates (recovered ones included)
    not_got = set(range(20000)) - set(seqs)
    # lost = missed (zenoh.ext's gaps) + before_first (a start whose history replies the congested link
    # dropped too: it happens, rarely, and zenoh.ext does not report it)
    assert raw["lost"] == raw["missed"] + raw["before_first"] == len(not_got), (
        counts,
        len(not_got),
        seqs[:3],
    )
    assert raw["before_first"] == min(seqs) and raw["received"] == len(seqs) == 20000 - len(not_got)
    for k in keys.json_topics:  # the JSON keys share the backed-up link: the same bookkeeping
        assert counts[k]["received"] + counts[k]["lost"] == exp[k], k


def test_a_late_subscriber_gets_the_history_and_counts_what_is_older(
    listener: zenoh.Session, endpoint: str, vehicle: str
) -> None:
    """1500 cycles before a subscriber joins, with 1 s of history (1000 raw samples, 50 of each JSON key):
    it gets the last 1000 cycles, then the live ones, and counts the 500 before as older than the history."""
    keys = Keys("mobman", vehicle)
    sub, sentinel = _sentinel(listener, keys)
    tel = _tel(endpoint, keys, history_s=1.0)
    seqs, on_sample = _raw_seqs(keys)
    follower = None
    try:
        _publish_all(tel, sentinel, 1500)
        follower = Follower(listener, (keys.raw, *keys.json_topics), on_sample)
        assert follower.wait(_all_accounted(_expected(keys, 1500)), 60), follower.report()
        _offer(tel, 100, start=1500)  # and live after the history, in order
        assert follower.wait(_all_accounted(_expected(keys, 1600)), 60), follower.report()
        counts = follower.report()
    finally:
        tel.close()
        release(sub)
        if follower is not None:
            follower.close()
    assert seqs == list(range(500, 1600))
    assert counts[keys.raw] == {"received": 1100, "missed": 0, "before_first": 500, "lost": 500}
    for k in keys.json_topics:  # 75 before the join, the cache held the last 50; 5 live after it
        assert counts[k] == {"received": 55, "missed": 0, "before_first": 25, "lost": 25}, k


def test_a_subscriber_started_before_the_publisher_gets_every_sample(
    listener: zenoh.Session, endpoint: str, vehicle: str
) -> None:
    """The follower waits for the publishers; the daemon publishes from its first instant (before the
    follower's subscribers can be known to it): the cache fills the start, nothing is lost."""
    keys = Keys("mobman", vehicle)
    seqs, on_sample = _raw_seqs(keys)
    follower = Follower(listener, (keys.raw, *keys.json_topics), on_sample)
    tel = _tel(endpoint, keys)
    exp = _expected(keys, 3000)
    try:
        _offer(tel, 3000)
        assert follower.wait(_all_accounted(exp), 60), (follower.report(), exp)
        counts = follower.report()
    finally:
        tel.close()
        follower.close()
    assert seqs == list(range(3000))
    for k, n in exp.items():
        assert counts[k] == {"received": n, "missed": 0, "before_first": 0, "lost": 0}, k


@pytest.mark.parametrize("mode", ["peer", "client"])
def test_a_tool_waits_for_the_daemon_and_joins_when_it_appears(mode: str, endpoint: str) -> None:
    said, result = threading.Event(), Collector()

    def tool() -> None:
        try:
            result.add(wait_session(ZenohConfig(mode=mode, connect=(endpoint,)), deadline_s=60.0,
                                    say=lambda _: said.set()))  # fmt: skip
        except ConfigError as exc:
            result.add(exc)

    threading.Thread(target=tool, daemon=True).start()
    assert said.wait(30), "the tool never said it was waiting"
    assert not result.items  # still waiting: nothing listens yet
    daemon = open_session(ZenohConfig(listen=(endpoint,)), "daemon")
    try:
        session = result.wait_for(lambda _: True, 30)
        assert isinstance(session, zenoh.Session), session
        assert daemon.zid() in (session.info.peers_zid() + session.info.routers_zid())
        release(session)
    finally:
        release(daemon)
    with pytest.raises(ConfigError, match="nothing took a session"):  # and a deadline ends the wait
        wait_session(ZenohConfig(mode=mode, connect=(endpoint,)), deadline_s=0.5)


@pytest.mark.parametrize("name", ["zenoh-viewer.json5", "zenoh-operator.json5"])
def test_the_shipped_client_configs_retry_until_the_daemon_appears(name: str) -> None:
    cfg = zenoh.Config.from_file(str(REPO / "config" / name))
    assert json.loads(cfg.get_json("mode")) == "client"
    assert json.loads(cfg.get_json("connect/timeout_ms")) == -1  # zenoh: wait without end
    assert json.loads(cfg.get_json("connect/exit_on_failure")) is False
    assert json.loads(cfg.get_json("connect/retry"))["period_max_ms"] <= 1000  # joins within history_s


def _doc_enums() -> dict[str, tuple[str, dict[int, str]]]:
    """The enumeration table of docs/telemetry.md: field -> (dotted enum path, {value: name})."""
    text = (REPO / "docs" / "telemetry.md").read_text()
    rows = re.findall(r"^\| `(\w+)` \| `(controller\.[\w.]+)` \| ([^|]+) \|$", text, flags=re.M)
    out = {}
    for field, enum, values in rows:
        pairs = re.findall(r"(?:bit )?(\d+) ([A-Z_]+)", values)
        bits = "bit " in values
        out[field] = (enum, {(1 << int(v)) if bits else int(v): n for v, n in pairs})
    return out


def test_the_docs_enum_tables_are_the_codes_enums() -> None:
    from hil.telemetry.schema import _SMALL

    doc = _doc_enums()
    assert set(doc) == {"state", "law", "sensing", "estimator", "faults"}
    assert set(doc) - {"faults"} <= set(_SMALL)  # fields of the binary record's u8 block
    for field, (path, values) in doc.items():
        mod, _, name = path.rpartition(".")
        enum = getattr(importlib.import_module(mod), name)
        assert values == {int(m.value): str(m.name) for m in enum}, field


def test_follower_counts_add_up() -> None:
    c = KeyCounts(received=7, missed=2, before_first=5)
    assert c.accounted == 14 and c.as_dict() == {"received": 7, "missed": 2, "before_first": 5, "lost": 7}


def test_every_telemetry_key_has_a_schema_for_the_recorder() -> None:
    from hil.telemetry.schema import SCHEMAS

    keys = Keys("mobman", "v0")
    for key in (*keys.json_topics, keys.raw, keys.truth):
        assert key.rsplit("/", 1)[-1] in SCHEMAS, key
    assert Path(REPO / "config" / "zenoh-acl.json5").read_text().count("@adv/**") >= 10  # readers may query


def test_a_history_that_comes_back_short_is_fetched_again_from_the_cache(
    listener: zenoh.Session, endpoint: str, vehicle: str
) -> None:
    """zenoh-ext's history query sometimes comes back empty although the cache holds the samples (a race,
    docs/telemetry.md); here it is made short on purpose (the subscriber asks for the last sample only): the
    Follower asks the cache again for what comes before its first sample and counts none of it as lost."""
    keys = Keys("mobman", vehicle)
    sub, sentinel = _sentinel(listener, keys)
    tel = _tel(endpoint, keys)  # 2 s of cache: all 300 cycles stay in it
    seqs, on_sample = _raw_seqs(keys)
    follower = None
    try:
        _publish_all(tel, sentinel, 300)
        follower = Follower(listener, (keys.raw,), on_sample, history_samples=1)
        assert follower.wait(lambda c: c[keys.raw].received >= 300, 30), follower.report()
        counts, late = follower.report()[keys.raw], follower.counts[keys.raw].late
    finally:
        tel.close()
        release(sub)
        if follower is not None:
            follower.close()
    assert seqs[0] == 299 and sorted(seqs[1:]) == list(range(299))  # the last first, then the rest
    assert counts == {"received": 300, "missed": 0, "before_first": 0, "lost": 0} and late == 299
