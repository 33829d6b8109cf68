"""Telemetry during bench runs (two processes on a bus, lockstep): a recorder in a third process gets every
cycle, equal to the controller's own record; and the operator interface moves the arm on the bench."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from pathlib import Path
from subprocess import Popen
from typing import Any

import numpy as np
import pytest
import zenoh
from mcap.reader import make_reader

from hil.bench.cli import load_scenario
from hil.bench.run import EXIT_INFRA, RunResult, run_scenario
from hil.config.common import ZenohConfig
from hil.config.scenario import ScenarioConfig
from hil.telemetry.keys import Keys
from hil.telemetry.operator import send_request
from hil.telemetry.schema import VECTORS
from hil.telemetry.session import open_session, release
from tests.telemetry.conftest import Collector, LogWatch

pytestmark = pytest.mark.slow
Spawn = Callable[..., Popen[str]]
SCALARS = ("t", "state", "law", "sensing", "move_id", "move_active", "faults", "estimator", "active",
           "nis_incl", "nis_usnd", "rejected")  # fmt: skip


def with_telemetry(
    scn: ScenarioConfig, vehicle: str, zenoh_cfg: dict[str, Any], **changes: Any
) -> ScenarioConfig:
    d = scn.model_dump(mode="json") | {"telemetry": True} | changes
    d["controller"]["telemetry"] |= {"vehicle": vehicle, "zenoh": zenoh_cfg}
    return ScenarioConfig.model_validate(d)


def decimated(t: np.ndarray, rate: float) -> np.ndarray:
    """Indices of the cycles the publisher's decimation picks (the rule of hil.telemetry.publisher)."""
    out, nxt = [], -1e300
    for i, ti in enumerate(t):
        if ti >= nxt - 1e-6:
            out.append(i)
            nxt = ti + 1.0 / rate
    return np.array(out)


def test_a_recorder_started_2s_before_the_daemon_holds_every_sample_of_the_run(
    tmp_path: Path, udp_spec: str, endpoint: str, vehicle: str, spawn: Spawn
) -> None:
    """`hil telemetry record --until-final` connects to a daemon that is not up yet (the usual order on a
    vehicle); 2 s later the bench run starts the daemon (listening) and the plant (its truth publisher
    connects to the daemon). The MCAP holds every cycle bit for bit as the controller recorded it, every
    decimated JSON sample, every plant/truth sample until the final one, each stamped with its own time."""
    base = load_scenario("ci-vcan-short.toml")
    d = with_telemetry(base, vehicle, {"listen": [endpoint]}).model_dump(mode="json")
    d["plant"]["truth"]["zenoh"] = True
    d["plant"]["telemetry"] |= {"vehicle": vehicle, "zenoh": {"connect": [endpoint]}}
    # the default ring (256 slots, ~40 ms at the lockstep's ~6x real time, which a loaded host's SCHED_BATCH
    # sidecar was once kept off the CPU for longer than: 141 dropped): in lockstep a full ring waits for it
    scn = ScenarioConfig.model_validate(d)
    out_mcap = tmp_path / "run.mcap"
    t_start = time.time_ns()
    rec = spawn("-m", "hil.cli", "telemetry", "record", str(out_mcap), "--connect", endpoint,
                "--vehicle", vehicle, "--until-final")  # fmt: skip
    watch = LogWatch(rec, "waiting for")
    assert watch.ready.wait(120) and rec.poll() is None, watch.text()
    time.sleep(2.0)  # not synchronisation: the scenario under test is a recorder 2 s ahead of the daemon

    res = run_scenario(scn, tmp_path / "run", bus=udp_spec, progress=False, plots=False)
    assert res.rc != EXIT_INFRA, res.failures
    assert rec.wait(120) == 0, watch.text()  # it stops once the final health sample's totals are in
    t_end = time.time_ns()
    summary = json.loads(watch.lines[-1])
    assert summary["final_seen"] and summary["complete"], summary

    keys = Keys("mobman", vehicle)
    with (tmp_path / "run" / "controller.npz").open("rb") as fh, np.load(fh) as z:
        log = {k: z[k] for k in z.files}
    with (tmp_path / "run" / "truth.npz").open("rb") as fh, np.load(fh) as z:
        truth = {k: z[k] for k in z.files}
    n = len(log["t"])
    msgs: dict[str, list[dict[str, Any]]] = {}
    stamps: dict[str, list[tuple[int, int, int]]] = {}
    with out_mcap.open("rb") as fh:
        reader = make_reader(fh)
        summ = reader.get_summary()
        assert summ is not None
        channels = {c.topic: c for c in summ.channels.values()}
        assert set(channels) == {keys.state, keys.estimate, keys.health, keys.raw, keys.truth}
        for c in channels.values():
            assert c.message_encoding == "json" and summ.schemas[c.schema_id].encoding == "jsonschema"
        for _, channel, message in reader.iter_messages(log_time_order=False):
            msgs.setdefault(channel.topic, []).append(json.loads(message.data))
            stamps.setdefault(channel.topic, []).append(
                (message.publish_time, message.log_time, message.sequence)
            )
        assert summ.statistics is not None
        counts = {channels_by_id.topic: k for channels_by_id, k in
                  ((summ.channels[i], k) for i, k in summ.statistics.channel_message_counts.items())}  # fmt: skip
    assert counts == {k: len(v) for k, v in msgs.items()}
    for (
        topic,
        docs,
    ) in msgs.items():  # publish time: the sample's own (controller or plant) time; log: reception
        for doc, (publish, logged, _) in zip(docs, stamps[topic], strict=True):
            assert publish == round(doc["t"] * 1e9) and t_start <= logged <= t_end, topic
        assert [s[2] for s in stamps[topic]] == list(range(len(docs))), topic  # each publisher's numbers

    final = msgs[keys.health][-1]
    assert final["final"] and final["telemetry"]["offered"] == n
    assert final["telemetry"]["dropped"] == 0 and final["telemetry"]["errors"] == 0
    # every cycle at the full loop rate, each equal to the controller's own record of that cycle
    raw = msgs[keys.raw]
    assert [m["seq"] for m in raw] == list(range(n))
    for m in raw:
        i = m["seq"]
        for k in SCALARS:
            assert float(m[k]) == log[k][i], (i, k)
        for k, _ in VECTORS:
            assert np.array_equal(np.array(m[k]), log[k][i]), (i, k)
    # the JSON forms at the configured rate of controller time, the same values
    rate = scn.controller.telemetry.json_rate_hz
    picks = decimated(log["t"], rate)
    state = msgs[keys.state]
    assert [m["seq"] for m in state] == picks.tolist()
    assert np.allclose(np.diff([m["t"] for m in state]), 1.0 / rate, atol=1e-9)
    for m in state:
        assert np.array_equal(m["q"], log["q"][m["seq"]]) and np.array_equal(m["cmd"], log["cmd"][m["seq"]])
    assert [m["seq"] for m in msgs[keys.estimate]] == picks.tolist()
    assert len(msgs[keys.health]) == len(picks) + 1  # and the final one
    # the plant's truth from its first publication on (until the recorder stopped), rows of truth.npz
    docs = msgs[keys.truth]
    assert len(docs) > 50 and summary["samples"][keys.truth] == {"received": len(docs), "missed": 0,
                                                                 "before_first": 0, "lost": 0}  # fmt: skip
    period, dt = 1.0 / scn.plant.telemetry.json_rate_hz, scn.plant.dt
    assert np.all(np.abs(np.diff([doc["t"] for doc in docs]) - period) <= dt + 1e-9)  # none left out
    for doc in docs:
        assert doc["t"] == truth["t"][doc["step"]] and np.array_equal(doc["ee"], truth["ee"][doc["step"]])
    for k in (keys.state, keys.estimate, keys.health, keys.raw):
        assert summary["samples"][k]["not_seen"] == 0 and summary["samples"][k]["missed"] == 0, k


def test_goals_are_validated_and_a_valid_goal_moves_the_arm(
    tmp_path: Path, udp_spec: str, endpoint: str, vehicle: str
) -> None:
    base = load_scenario("ci-vcan-short.toml")
    scn = with_telemetry(base, vehicle, {"connect": [endpoint]}, move=None, duration=2.5,
                         expect=base.expect.model_dump() | {"settling_s": False})  # fmt: skip
    d = scn.model_dump(mode="json")
    d["plant"]["truth"]["zenoh"] = True  # and the plant publishes its ground truth (plant/truth)
    d["plant"]["telemetry"] |= {"vehicle": vehicle, "zenoh": {"connect": [endpoint]}}
    scn = ScenarioConfig.model_validate(d)
    keys = Keys("mobman", vehicle)
    session = open_session(ZenohConfig(listen=(endpoint,)), "tool")
    states, truths = Collector(), Collector()
    sub = session.declare_subscriber(keys.state, lambda s: states.add(json.loads(s.payload.to_bytes())))
    sub_truth = session.declare_subscriber(keys.truth, lambda s: truths.add(json.loads(s.payload.to_bytes())))
    result: list[RunResult] = []
    runner = threading.Thread(target=lambda: result.append(
        run_scenario(scn, tmp_path / "run", bus=udp_spec, progress=False, plots=False)))  # fmt: skip
    runner.start()
    try:
        states.wait_for(lambda d: d["state"] == "ENABLED", timeout=300)  # the console enabled at 0.2 s

        def ask(body: dict[str, Any]) -> dict[str, Any]:
            return send_request(session, keys, body, timeout=30.0)

        v = ask({"target": [4.0, 0.0, 0.0]})
        assert not v["accepted"] and "reach" in v["reason"], v
        v = ask({"target": [1.6, 0.0, -0.2], "duration": 0.5})  # reachable, but 1 m in 0.5 s: not feasible
        assert not v["accepted"] and "needs" in v["reason"] and "feasibility_headroom" in v["reason"], v
        v = ask({"move": "no-such-move"})
        assert not v["accepted"] and "not configured" in v["reason"], v
        v = ask({"enable": False})
        assert v["accepted"] and v["reason"] == "READY", v
        target = [1.0, 0.0, 0.2]
        v = ask({"target": target, "duration": 1.0})
        assert not v["accepted"] and "READY" in v["reason"], v
        v = ask({"enable": True})  # the console still holds ENABLE: the remote enable replaces its edge
        assert v["accepted"], v
        v = ask({"target": target, "duration": 1.0})
        assert v["accepted"], v
        t_goal = v["t"]
        v = ask({"move": "short"})
        assert not v["accepted"] and "still running" in v["reason"], v
    finally:
        runner.join(600)
        release(sub, sub_truth, session)
    res = result[0]
    assert res.rc != EXIT_INFRA, res.failures
    from plant_emulator.truth import load_truth

    truth, meta = load_truth(tmp_path / "run" / "truth.npz")
    goal_I = np.array(meta["shoulder_V"]) + np.array(target)
    at_goal = int(np.searchsorted(truth["t"], t_goal))
    assert np.linalg.norm(truth["ee"][at_goal] - goal_I) > 0.1  # it had somewhere to go
    assert np.linalg.norm(truth["ee"][-1] - goal_I) < 0.005  # ground truth: it got there (5 mm)
    assert res.info["final_state"] == "ENABLED"
    assert len(truths.items) > 50  # ~50 Hz of 2.5 s plant time, each the plant's own record of that step
    for doc in truths.items:
        assert doc["t"] == truth["t"][doc["step"]] and np.array_equal(doc["ee"], truth["ee"][doc["step"]])


def test_zenoh_sample_encodings_are_declared(endpoint: str) -> None:
    """The encodings the publisher declares carry the schema version (what subscribers dispatch on)."""
    from hil.telemetry.schema import JSON_ENCODINGS, RAW_ENCODING, SCHEMA_VERSION

    assert str(RAW_ENCODING) == f"application/octet-stream;mobman.cycle.v{SCHEMA_VERSION}"
    assert str(JSON_ENCODINGS["state"]).startswith(str(zenoh.Encoding.APPLICATION_JSON))
