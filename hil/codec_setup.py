"""A program's codec from its configuration, at start: the check that every message it will send has its
node as the DBC sender (`check_sends`, exit 2 before the bus opens), and the `[security]` section's keys,
trip counters and authentication (`security_parts`, `codec_from_security`), one place for the controller,
the emulator and the operator console so that they cannot drift apart. The codec itself is hil.codec.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

from hil.codec import Codec
from hil.config.common import SecurityConfig
from hil.contract import Contract
from hil.secoc import TripStore


def check_sends(contract: Contract, nodes: Sequence[str], names: Iterable[str], what: str) -> None:
    """Start-up check of a program: every message it will send has one of `nodes` as its DBC sender; raises
    `hil.config.base.ConfigError` with one line otherwise (the program exits 2 before opening the bus)."""
    from hil.config.base import ConfigError

    unknown = [n for n in nodes if n not in contract.nodes]
    if unknown:
        raise ConfigError(
            f"{what}: node {unknown[0]!r} is not in the DBC (one of {', '.join(contract.nodes)})"
        )
    for name in names:
        info = contract.info.get(name)
        if info is None:
            raise ConfigError(f"{what}: message {name!r} is not in the DBC")
        if not set(info.senders) & set(nodes):
            raise ConfigError(
                f"{what}: {'+'.join(nodes)} may not send {name} (DBC sender: {', '.join(info.senders)})"
            )


def codec_from_security(
    sec: SecurityConfig, node: str | Sequence[str], state_file: str, consume: Iterable[str] | None = None
) -> Codec:
    """The codec a program builds from its `[security]` section: keys loaded (a key file others may read is
    a ConfigError, exit 2), trip counters persisted as `state_dir/state_file`, authentication required
    exactly when SecOC is on. One place, so the controller and the emulator cannot drift apart."""
    keys, store, require_auth = security_parts(sec, state_file)
    return Codec(node, keys=keys, trip_store=store, require_auth=require_auth, consume=consume)


def security_parts(sec: SecurityConfig, state_file: str) -> tuple[dict[str, bytes], TripStore, bool]:
    """What `codec_from_security` builds a codec from (keys, trip store, require_auth), for the compiled
    engines that build their codec inside C++ (a second codec on the same store would start new trips)."""
    from pathlib import Path

    from hil.config.base import ConfigError
    from hil.secoc import KeyFileError, load_keys

    keys: dict[str, bytes] = {}
    if sec.mode == "secoc":
        assert sec.key_file is not None
        try:
            keys = load_keys(sec.key_file)
        except KeyFileError as exc:
            raise ConfigError(str(exc)) from None
    store = TripStore(Path(sec.state_dir) / state_file if sec.state_dir else None)
    return keys, store, sec.mode == "secoc"
