"""A bench run with telemetry and no Zenoh endpoints of its own takes the daemon's default endpoint only
when it is free: with a daemon (or another bench) on it, the run gets a free loopback port instead of a
controller that cannot open its session, and the plant's truth publisher follows it."""

from __future__ import annotations

import socket
from pathlib import Path

from hil.bench.cli import load_scenario
from hil.bench.run import _telemetry_endpoint, effective_configs
from hil.telemetry.session import DAEMON_ENDPOINT


def test_an_occupied_default_endpoint_gives_the_run_a_port_of_its_own(tmp_path: Path) -> None:
    scn = load_scenario("ci-vcan-short.toml")
    d = scn.model_dump(mode="json") | {"telemetry": True, "security": False}
    d["plant"]["truth"] = {"zenoh": True}
    plant, ctrl = effective_configs(type(scn).model_validate(d), tmp_path, "virtual:x")
    host, port = DAEMON_ENDPOINT.removeprefix("tcp/").rsplit(":", 1)
    with socket.socket() as daemon:
        daemon.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:  # a daemon on the default endpoint (or something else already is)
            daemon.bind((host, int(port)))
            daemon.listen()
        except OSError:
            pass
        plant, ctrl = _telemetry_endpoint(plant, ctrl)
    (endpoint,) = ctrl.telemetry.zenoh.listen
    assert endpoint != DAEMON_ENDPOINT and endpoint.startswith(f"tcp/{host}:")
    assert plant.telemetry.zenoh.connect == (endpoint,)


def test_explicit_endpoints_are_left_alone(tmp_path: Path) -> None:
    scn = load_scenario("ci-vcan-short.toml")
    d = scn.model_dump(mode="json") | {"telemetry": True, "security": False}
    d["controller"]["telemetry"] = {"zenoh": {"connect": ["tcp/192.0.2.10:7447"]}}
    plant, ctrl = effective_configs(type(scn).model_validate(d), tmp_path, "virtual:x")
    assert _telemetry_endpoint(plant, ctrl) == (plant, ctrl)
