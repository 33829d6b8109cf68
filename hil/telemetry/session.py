"""Zenoh sessions from the [telemetry.zenoh] configuration, for the daemon and for the tools.

Default deployment: peer to peer on loopback, no router, no multicast scouting. The daemon then listens on
DAEMON_ENDPOINT and the tools connect to it, so `hil telemetry echo` finds a local controller with no
configuration at all. A fleet sets `connect` to its zenohd routers (docs/telemetry.md).

`config_file` (a full zenoh JSON5 file: authentication, access control) is the base; `mode`, `listen` and
`connect` given explicitly in the TOML are written over it, so one ACL file serves every vehicle and every
test port. A relative usrpwd `dictionary_file` is taken relative to the config file, not the working dir.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import zenoh

from hil.config.base import ConfigError
from hil.config.common import ZenohConfig

DAEMON_ENDPOINT = "tcp/127.0.0.1:7448"  # next to zenohd's 7447, so a local router and the daemon coexist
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
