"""Telemetry over zenoh.ext: advanced publishers (cache, sample-miss detection) on the daemon's and the
plant's side, advanced subscribers (history, recovery) on the tools' side, and the count of every sample a
subscriber did not get.

Publisher: every telemetry key is a zenoh.ext AdvancedPublisher. Each sample carries the publisher's id and
a sequence number (0, 1, ...); the last `history_s` seconds of samples stay in a cache that answers the
subscribers' history and recovery queries; a heartbeat every HEARTBEAT_S announces the last sequence
number, so a subscriber notices a lost last sample too; a liveliness token announces the publisher.

Subscriber (Follower): for each key, a liveliness subscriber waits for a publisher first and only then
declares the AdvancedSubscriber, whose history query fetches the cache while live samples wait, then all
are delivered in order. Why not `HistoryConfig(detect_late_publishers=True)` for a subscriber that starts
before the publisher: in zenoh-ext 1.10 a live sample that arrives before the late publisher's history
reply is delivered first and the older history is then dropped as out of date (the first 4-5 samples at
1 kHz, in each of three runs, none reported as missed); enabled together with the gate it reopens the same
race. A publisher that appears after the declaration (a restarted daemon, another vehicle of a wildcard)
is followed from its first live sample.

Counts, per subscribed key:
* `received`;
* `missed`: zenoh.ext's Miss notifications, gaps in a publisher's sequence that recovery from its cache
  could not fill (the cache no longer held them, or the replies were dropped too);
* `before_first`: the first sequence number this subscriber got from each publisher, i.e. what that
  publisher sent before the first sample this subscriber got: older than its cache when the subscriber
  matched it, sent before a publisher that appeared later was matched, or (on a link so congested that
  the history replies were dropped too) in the cache but not delivered; zenoh.ext does not count these;
* `lost` = missed + before_first: every sample the subscriber did not get.
Up to the last sample seen of each publisher, received + lost is what it sent.
"""

from __future__ import annotations

import functools
import logging
import math
import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import zenoh
from zenoh.ext import (
    CacheConfig,
    HistoryConfig,
    Miss,
    MissDetectionConfig,
    RecoveryConfig,
    RepliesConfig,
    declare_advanced_publisher,
    declare_advanced_subscriber,
)

from hil.telemetry.session import release

log = logging.getLogger("hil.telemetry")
PRIORITY = zenoh.Priority.DATA_LOW  # below anything else on a link; one priority keeps telemetry in order
HEARTBEAT_S = 0.25  # s: a lost last sample is noticed (and asked for again) within about this
LINGER_S = 2 * HEARTBEAT_S  # s a closing publisher keeps its cache up after its final sample


def cache_depth(rate_hz: float, history_s: float) -> int:
    """Samples a key's cache holds: `history_s` seconds at the key's rate (0: no cache)."""
    return math.ceil(history_s * rate_hz) if history_s > 0 else 0


def declare_publisher(
    session: zenoh.Session, key: str, encoding: zenoh.Encoding, rate_hz: float, history_s: float
) -> Any:
    """An AdvancedPublisher for one telemetry key: congestion control DROP (a put never blocks), priority
    DATA_LOW, batched; cached replies go out the same way, so a slow subscriber's recovery cannot block
    the publisher either. Returns zenoh.ext.AdvancedPublisher (typed Any: its stubs are unstable API)."""
    depth = cache_depth(rate_hz, history_s)
    replies = RepliesConfig(congestion_control=zenoh.CongestionControl.DROP, priority=PRIORITY, express=False)
    return declare_advanced_publisher(
        session, key, encoding=encoding, congestion_control=zenoh.CongestionControl.DROP, priority=PRIORITY,
        express=False, cache=CacheConfig(max_samples=depth, replies_config=replies) if depth else None,
        sample_miss_detection=MissDetectionConfig(heartbeat=HEARTBEAT_S, sporadic_heartbeat=None),
        publisher_detection=True,
    )  # fmt: skip


@dataclass
class KeyCounts:
    """What a Follower got of one key (see the module docstring)."""

    received: int = 0
    missed: int = 0
    before_first: int = 0
    late: int = 0  # of `received`: fetched again after a history that came back short (Follower._ask_again)
    # per publisher (zid, eid): [first, last] sequence number delivered
    sources: dict[tuple[str, int], list[int]] = field(default_factory=dict)

    @property
    def accounted(self) -> int:
        """Samples known of: got, or known to be lost."""
        return self.received + self.missed + self.before_first

    def as_dict(self) -> dict[str, int]:
        return {"received": self.received, "missed": self.missed, "before_first": self.before_first,
                "lost": self.missed + self.before_first}  # fmt: skip


SampleCallback = Callable[[str, zenoh.Sample], None]
MissCallback = Callable[[str, int], None]
JoinCallback = Callable[[str, int], None]


class Follower:
    """Follows telemetry keys with zenoh.ext advanced subscribers and counts what it did not get.

    `on_sample(key, sample)` runs in Zenoh's thread, once per sample, in each publisher's order (`key` is
    the subscribed key expression); `on_miss(key, n)` when n samples are known lost; `on_join(key, sn)`
    when a publisher's first sample is its sample number `sn` > 0 (the samples before it are not coming).
    """

    def __init__(self, session: zenoh.Session, keys: Iterable[str], on_sample: SampleCallback,
                 on_miss: MissCallback | None = None, on_join: JoinCallback | None = None,
                 history_samples: int | None = None) -> None:  # fmt: skip
        self._session = session
        self._history_samples = history_samples  # None: the whole cache (a test bounds it to provoke a gap)
        self._on_sample, self._on_miss, self._on_join = on_sample, on_miss, on_join
        self._cv = threading.Condition()
        self._closed = False
        self.counts: dict[str, KeyCounts] = {}
        self._subs: dict[str, tuple[Any, Any]] = {}  # key -> (AdvancedSubscriber, SampleMissListener)
        self._declaring: set[str] = set()  # keys whose subscriber is being declared (outside the lock)
        self._watch: list[Any] = []
        for key in keys:
            self.counts[key] = KeyCounts()
            self._watch.append(session.liveliness().declare_subscriber(
                f"{key}/@adv/pub/**", functools.partial(self._publisher_seen, key), history=True))  # fmt: skip

    def _publisher_seen(self, key: str, token: zenoh.Sample) -> None:
        if token.kind != zenoh.SampleKind.PUT:
            return
        with self._cv:
            if self._closed or key in self._subs or key in self._declaring:
                return
            self._declaring.add(key)
        # declared without the lock: its history arrives on Zenoh's threads while the declaration may still
        # wait for it, and _sample takes the lock (declared under it, the two waited on each other for ever)
        sub = declare_advanced_subscriber(
            self._session, key, lambda s: self._sample(key, s),
            history=HistoryConfig(detect_late_publishers=False, max_samples=self._history_samples), recovery=RecoveryConfig(periodic_queries=None, heartbeat=True),
        )  # fmt: skip
        listener = sub.sample_miss_listener(lambda m: self._miss(key, m))
        with self._cv:
            self._declaring.discard(key)
            closed = self._closed
            if not closed:
                self._subs[key] = (sub, listener)
                self._cv.notify_all()
        if closed:  # close() came meanwhile and did not see this one
            release(listener, sub)

    def _sample(self, key: str, sample: zenoh.Sample) -> None:
        si = sample.source_info
        joined = 0
        if si is not None:
            src, sn = (str(si.source_id.zid), int(si.source_id.eid)), int(si.source_sn)
            with self._cv:
                c = self.counts[key]
                span = c.sources.get(src)
                if span is None:
                    c.sources[src] = [sn, sn]
                    c.before_first += sn
                    joined = sn
                else:
                    span[1] = sn
        if joined:
            self._ask_again(key, src, joined)
            if self._on_join is not None:
                self._on_join(key, joined)
        self._on_sample(key, sample)
        with self._cv:  # counted once handled: a waiter that sees it counted sees it handled
            self.counts[key].received += 1
            self._cv.notify_all()

    def _ask_again(self, key: str, src: tuple[str, int], first: int) -> None:
        """A publisher's first sample here is its number `first` > 0: ask its cache once more for the ones
        before it. Usually it no longer holds them (the tool joined later than `history_s`) and this gets
        nothing; but zenoh-ext 1.10's history query sometimes comes back empty although the cache held
        them (docs/telemetry.md, "Late joiners and lost samples"): those are delivered now, after the first
        live ones, and counted as received instead of `before_first`."""
        zid, eid = src
        try:
            self._session.get(
                f"{key}/@adv/*/{zid}/{eid}/**?_sn=..{first - 1}", functools.partial(self._late, key, src),
                accept_replies=zenoh.ReplyKeyExpr.ANY, consolidation=zenoh.ConsolidationMode.NONE,
            )  # fmt: skip
        except zenoh.ZError as exc:  # a closing session
            log.info("%s: history not asked again: %s", key, exc)

    def _late(self, key: str, src: tuple[str, int], reply: zenoh.Reply) -> None:
        """A reply of `_ask_again`: a sample the history should have brought (older than the first one)."""
        sample = reply.ok
        si = sample.source_info if sample is not None else None
        if sample is None or si is None:
            return
        sn = int(si.source_sn)
        with self._cv:
            c = self.counts[key]
            span = c.sources.get(src)
            if self._closed or span is None or sn >= span[0] or c.before_first <= 0:
                return
            c.before_first -= 1
            c.late += 1
            first_late = c.late == 1
        if first_late:
            log.info("%s: the history came back short; fetched again from the publisher's cache", key)
        self._on_sample(key, sample)
        with self._cv:
            c.received += 1
            self._cv.notify_all()

    def _miss(self, key: str, miss: Miss) -> None:
        with self._cv:
            self.counts[key].missed += int(miss.nb)
            self._cv.notify_all()
        log.info("%s: %d samples missed", key, miss.nb)
        if self._on_miss is not None:
            self._on_miss(key, int(miss.nb))

    @property
    def following(self) -> list[str]:
        """Keys whose publisher has appeared (their advanced subscriber is declared)."""
        with self._cv:
            return list(self._subs)

    def wait(self, pred: Callable[[dict[str, KeyCounts]], bool], timeout: float) -> bool:
        """Wait (at most `timeout` s) until `pred(counts)` holds; re-checked after every sample and miss."""
        with self._cv:
            return self._cv.wait_for(lambda: pred(self.counts), timeout)

    def report(self) -> dict[str, dict[str, int]]:
        with self._cv:
            return {k: c.as_dict() for k, c in self.counts.items()}

    def close(self) -> None:
        with self._cv:
            self._closed = True
            subs = list(self._subs.values())
        release(*self._watch)
        for sub, listener in subs:
            release(listener, sub)
