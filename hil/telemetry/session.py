"""Zenoh sessions from the [telemetry.zenoh] configuration, for the daemon and for the tools.

Default deployment: peer to peer on loopback, no router, no multicast scouting. The daemon then listens on
DAEMON_ENDPOINT and the tools connect to it, so `hil telemetry echo` finds a local controller with no
configuration at all. A fleet sets `connect` to its zenohd routers (docs/telemetry.md).

`config_file` (a full zenoh JSON5 file: authentication, access control) is the base; `mode`, `listen` and
`connect` given explicitly in the TOML are written over it, so one ACL file serves every vehicle and every
test port. A relative usrpwd `dictionary_file` is taken relative to the config file, not the working dir.

Tools start in any order with the daemon (`wait_session`): they retry their `connect` endpoints with the
configuration's back-off until one takes them, and tell an endpoint that is not up yet (nothing accepts a
TCP connection) from one that is up and refuses the session (its handshake fails: authentication).
"""

from __future__ import annotations

import json
import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from hil.config.base import ConfigError
from hil.config.common import ZenohConfig

DAEMON_ENDPOINT = "tcp/127.0.0.1:7448"  # next to zenohd's 7447, so a local router and the daemon coexist
# A tool's connect back-off (zenoh's default is 1 s doubling to 4 s): a tool started before the daemon joins
# at most about 1 s after it, which the publishers' history (TelemetryConfig.history_s) covers.
TOOL_RETRY = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}
_DICT = "transport/auth/usrpwd/dictionary_file"


def zenoh_config(zc: ZenohConfig, role: str = "daemon") -> zenoh.Config:
    """The session configuration; `role` "daemon" listens on DAEMON_ENDPOINT when nothing else is given,
    "tool" connects to it."""
    if zc.config_file is not None:
        path = Path(zc.config_file)
        try:
            cfg = zenoh.Config.from_file(str(path))
        except (OSError, zenoh.ZError) as exc:
            raise ConfigError(f"[telemetry.zenoh] config_file {path}: {exc}") from None
        dictionary = _get(cfg, _DICT)
        if isinstance(dictionary, str) and not Path(dictionary).is_absolute():
            cfg.insert_json5(_DICT, json.dumps(str((path.parent / dictionary).resolve())))
    else:
        cfg = zenoh.Config()
        cfg.insert_json5("mode", json.dumps(zc.mode))
        cfg.insert_json5("scouting/multicast/enabled", json.dumps(zc.multicast_scouting))
        if not zc.listen and not zc.connect and not zc.multicast_scouting:
            key = "listen/endpoints" if role == "daemon" else "connect/endpoints"
            cfg.insert_json5(key, json.dumps([DAEMON_ENDPOINT]))
        if role == "tool":
            cfg.insert_json5("connect/retry", json.dumps(TOOL_RETRY))
    if zc.config_file is not None and "mode" in zc.model_fields_set:
        cfg.insert_json5("mode", json.dumps(zc.mode))
    if zc.listen:
        cfg.insert_json5("listen/endpoints", json.dumps(list(zc.listen)))
    if zc.connect:
        cfg.insert_json5("connect/endpoints", json.dumps(list(zc.connect)))
    return cfg


def _get(cfg: zenoh.Config, key: str) -> object:
    try:
        return json.loads(cfg.get_json(key))
    except (zenoh.ZError, ValueError):
        return None


def open_session(zc: ZenohConfig, role: str = "daemon") -> zenoh.Session:
    try:
        return zenoh.open(zenoh_config(zc, role))
    except zenoh.ZError as exc:
        raise ConfigError(f"zenoh session ({role}): {exc}") from None


class Interrupted(Exception):  # noqa: N818 (not an error: the user asked to stop)
    """The tool was asked to stop while it waited for the daemon."""


def _endpoints(cfg: zenoh.Config, mode: str) -> list[str]:
    eps = _get(cfg, "connect/endpoints")
    if isinstance(eps, dict):
        eps = eps.get(mode, [])
    return [e for e in eps if isinstance(e, str)] if isinstance(eps, list) else []


def accepts_tcp(endpoint: str, timeout: float = 1.0) -> bool:
    """Whether something accepts a TCP connection at a tcp/ or tls/ endpoint (other protocols: False)."""
    proto, _, rest = endpoint.partition("/")
    if proto not in ("tcp", "tls"):
        return False
    host, _, port = rest.split("#", 1)[0].split("?", 1)[0].rpartition(":")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            return True
    except (OSError, ValueError):
        return False


def wait_session(zc: ZenohConfig, deadline_s: float | None = None, stop: threading.Event | None = None,
                 say: Callable[[str], None] | None = None) -> zenoh.Session:  # fmt: skip
    """A tool's session, retried until one of its `connect` endpoints takes it (at most `deadline_s`).

    Each attempt fails fast (connect timeout 0) and the wait between attempts follows the configuration's
    `connect/retry` back-off, so Ctrl-C (`stop`) is honoured and a refusal is seen: an endpoint that
    accepts TCP yet fails the session twice running is up and refusing us, which with zenoh's usrpwd is
    wrong or missing credentials (ConfigError, exit 2), not a daemon that is not up yet. `say` gets one
    line when the waiting starts."""
    cfg = zenoh_config(zc, "tool")
    mode = str(_get(cfg, "mode") or "peer")
    endpoints = _endpoints(cfg, mode)
    if not endpoints:
        return open_session(zc, "tool")
    retry = _get(cfg, "connect/retry")
    r = retry if isinstance(retry, dict) else {}
    period = float(r.get("period_init_ms", 1000)) / 1e3
    period_max, factor = float(r.get("period_max_ms", 4000)) / 1e3, float(r.get("period_increase_factor", 2))
    t_end = None if deadline_s is None else time.monotonic() + deadline_s
    refusals = 0
    while True:
        cfg = zenoh_config(zc, "tool")  # a Config is consumed by zenoh.open
        cfg.insert_json5("connect/timeout_ms", "0")
        cfg.insert_json5("connect/exit_on_failure", "true")
        try:
            return zenoh.open(cfg)
        except zenoh.ZError as exc:
            error = exc
        up = [e for e in endpoints if accepts_tcp(e)]
        refusals = refusals + 1 if up else 0
        if refusals >= 2:
            raise ConfigError(
                f"zenoh: {up[0]} is up but refused this {mode} session: authentication failed (the user and "
                f"password of the --zenoh-config file, or none given where the daemon requires them)"
            )
        if say is not None and refusals == 0:
            say(f"waiting for {', '.join(endpoints)} (no daemon or router there yet; retrying)")
            say = None
        left = None if t_end is None else t_end - time.monotonic()
        if left is not None and left <= 0:
            raise ConfigError(f"zenoh: nothing took a session at {', '.join(endpoints)} ({error})")
        if (stop or threading.Event()).wait(period if left is None else min(period, left)):
            raise Interrupted
        period = min(period * factor, period_max)


def release(*objs: Any) -> None:
    """Undeclare publishers/subscribers/queryables/tokens and close sessions, in the order given.

    Typed as Any on purpose: zenoh's stubs leave undeclare() and close() unannotated."""
    for obj in objs:
        if obj is None:
            continue
        if isinstance(obj, zenoh.Session):
            obj.close()  # type: ignore[no-untyped-call]
        else:
            obj.undeclare()
