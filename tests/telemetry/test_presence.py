"""The daemon's presence and queryables on Zenoh, and access control on the goal queryable.

The daemon runs alone (lockstep, nobody on its bus), so it is up and READY but never cycles: enough for
presence, status, config and the operator interface's refusals."""

from __future__ import annotations

import json
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path
from subprocess import Popen

import pytest
import zenoh
from mcap.reader import make_reader

from hil.config.base import ConfigError
from hil.config.common import ZenohConfig
from hil.telemetry.keys import Keys
from hil.telemetry.operator import send_request
from hil.telemetry.session import open_session, release, wait_session
from tests.telemetry.conftest import REPO, Collector, LogWatch, write_controller_toml

Spawn = Callable[..., Popen[str]]


def test_liveliness_token_goes_within_1s_of_sigkill(
    tmp_path: Path, udp_spec: str, endpoint: str, vehicle: str, spawn: Spawn
) -> None:
    keys = Keys("mobman", vehicle)
    session = open_session(ZenohConfig(listen=(endpoint,)), "tool")
    events = Collector()
    gone = threading.Event()

    def on_token(s: zenoh.Sample) -> None:
        events.add((s.kind, str(s.key_expr)))
        if s.kind == zenoh.SampleKind.DELETE:
            gone.set()

    sub = session.liveliness().declare_subscriber(keys.alive, on_token, history=True)
    toml = write_controller_toml(tmp_path / "c.toml", udp_spec, vehicle, {"connect": [endpoint]})
    daemon = spawn("-m", "controller.daemon", "--config", str(toml))
    events.wait_for(lambda e: e == (zenoh.SampleKind.PUT, keys.alive), timeout=120)

    status = [json.loads(r.ok.payload.to_bytes()) for r in session.get(keys.status, timeout=10) if r.ok]
    assert len(status) == 1 and status[0]["vehicle"] == vehicle and status[0]["cycling"] is False
    assert status[0]["pid"] == daemon.pid
    deadline = time.monotonic() + 30.0  # the runtime report is filled in just after the token appears
    while not status[0]["runtime"] and time.monotonic() < deadline:
        status = [json.loads(r.ok.payload.to_bytes()) for r in session.get(keys.status, timeout=10) if r.ok]
    rt = status[0][
        "runtime"
    ]  # what the process runs with: engine, scheduler, CPUs, memory lock, the loop's GC
    assert (
        rt["engine"] == "compiled"
        and rt["sched"]["policy"] == "SCHED_OTHER"
        and not rt["mlockall"]["applied"]
    )
    assert rt["cpu_affinity"]["cpus"] and rt["gc"]["automatic"] is False and rt["gc"]["frozen_objects"] > 0
    config = [json.loads(r.ok.payload.to_bytes()) for r in session.get(keys.config, timeout=10) if r.ok]
    assert config[0]["telemetry"]["vehicle"] == vehicle and config[0]["cycle"]["clock"] == "lockstep"
    v = send_request(session, keys, {"target": [1.0, 0.0, 0.3]})
    assert not v["accepted"] and "not cycling" in v["reason"]
    v = send_request(session, keys, {"target": [1.0, 0.0]})
    assert not v["accepted"] and "malformed" in v["reason"]

    daemon.send_signal(signal.SIGKILL)
    t_kill = time.monotonic()
    assert gone.wait(timeout=10.0), "the token never disappeared"
    elapsed = time.monotonic() - t_kill
    assert elapsed <= 1.0, f"liveliness token disappeared {elapsed:.3f} s after SIGKILL"
    release(sub, session)


def _client(cfg_file: str, endpoint: str) -> zenoh.Session:
    return open_session(ZenohConfig(config_file=REPO / "config" / cfg_file, connect=(endpoint,)), "tool")


def test_acl_only_the_operator_may_call_the_goal_queryable(
    tmp_path: Path, udp_spec: str, endpoint: str, vehicle: str, spawn: Spawn
) -> None:
    keys = Keys("mobman", vehicle)
    acl = str(REPO / "config" / "zenoh-acl.json5")
    toml = write_controller_toml(
        tmp_path / "c.toml", udp_spec, vehicle, {"config_file": acl, "listen": [endpoint]}
    )
    daemon = spawn("-m", "controller.daemon", "--config", str(toml))
    watch = LogWatch(daemon, "controller READY")  # logged once its SIGTERM handler is in place
    assert watch.ready.wait(120) and daemon.poll() is None, watch.text()

    operator, viewer = _client("zenoh-operator.json5", endpoint), _client("zenoh-viewer.json5", endpoint)
    for s in (operator, viewer):  # both see the daemon's presence and status: they are connected and allowed
        seen = Collector()

        def on_token(smp: zenoh.Sample, c: Collector = seen) -> None:
            c.add(str(smp.key_expr))

        sub = s.liveliness().declare_subscriber(keys.alive, on_token, history=True)
        seen.wait_for(lambda k: k == keys.alive, timeout=30)
        release(sub)
        assert [r for r in s.get(keys.status, timeout=10) if r.ok], "status refused to an allowed reader"

    v = send_request(operator, keys, {"target": [1.0, 0.0, 0.3]})
    assert not v["accepted"] and "not cycling" in v["reason"], v  # the daemon itself answered
    v = send_request(viewer, keys, {"target": [1.0, 0.0, 0.3]}, timeout=3.0)
    assert not v["accepted"] and v["reason"].startswith("no reply"), v  # access control: never reached it
    assert "access control refused" in v["reason"], v  # and the tool says so: its status query is answered
    with pytest.raises(ConfigError):  # no credentials: the daemon does not even accept the link
        open_session(ZenohConfig(mode="client", connect=(endpoint,)), "tool")
    for mode in ("client", "peer"):  # a tool that waits for the daemon says it is refused, at once
        t0 = time.monotonic()
        with pytest.raises(ConfigError, match=r"refused this \w+ session: authentication"):
            wait_session(ZenohConfig(mode=mode, connect=(endpoint,)), deadline_s=60.0)
        assert time.monotonic() - t0 < 10.0
    release(operator, viewer)
    daemon.send_signal(signal.SIGTERM)
    assert daemon.wait(30) == 0, watch.text()


def test_a_recording_until_final_ends_when_the_daemon_is_killed_and_says_so(
    tmp_path: Path, udp_spec: str, endpoint: str, vehicle: str, spawn: Spawn
) -> None:
    """`record --until-final` waits for the daemon's final health sample; a daemon killed by SIGKILL never
    sends one, and the withdrawal of its liveliness token ends the recording instead of a wait forever: the
    summary says `daemon_gone`, the exit is 1 (not provably complete) and the MCAP file is finished."""
    toml = write_controller_toml(tmp_path / "c.toml", udp_spec, vehicle, {"listen": [endpoint]})
    daemon = spawn("-m", "controller.daemon", "--config", str(toml))
    out = tmp_path / "r.mcap"
    rec = spawn("-m", "hil.cli", "telemetry", "record", str(out), "--connect", endpoint,
                "--vehicle", vehicle, "--until-final")  # fmt: skip
    watch = LogWatch(rec, "the daemon is up")
    assert watch.ready.wait(180) and rec.poll() is None, watch.text()
    daemon.send_signal(signal.SIGKILL)
    assert rec.wait(60) == 1, watch.text()
    watch._t.join(10)
    summary = json.loads(watch.lines[-1])
    assert summary["daemon_gone"] and not summary["final_seen"] and not summary["complete"], summary
    assert "went away without its final health sample" in watch.text()
    with out.open("rb") as fh:
        assert make_reader(fh).get_summary() is not None  # finished: the summary section was written
