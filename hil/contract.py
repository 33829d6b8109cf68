"""The bus contract: the DBC loaded once through cantools, with its AUTOSAR attributes attached.

The DBC carries E2E and SecOC parameters as message attributes (`E2EDataIDList`, `E2EPayloadLength`,
`SecOCDataID`, `SecOCPayloadLength`, `SecOCAuthTxBitLength`); cantools' own AUTOSAR structures are filled
from them so that `cantools.autosar` computes the CRCs and authenticators, exactly as for an ARXML database.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import cast

import cantools
from cantools.database.can import Database, Message
from cantools.database.can.formats.arxml.end_to_end_properties import AutosarEnd2EndProperties
from cantools.database.can.formats.arxml.message_specifics import AutosarMessageSpecifics
from cantools.database.can.formats.arxml.secoc_properties import AutosarSecOCProperties

DBC_NAME = "mobile_manipulator.dbc"
FRESHNESS_BITS = 64
# An ESTOP_ACTIVE=0 frame releases an e-stop only when no ESTOP_ACTIVE=1 frame has arrived for this long (two
# periods of the console's 20 ms frame): a lone stale or replayed release frame among the console's active
# frames, which E2E profile 2 cannot always tell from a fresh one, releases nothing. The same rule in the
# controller (controller.safety.Requests) and in the valve unit (plant_emulator.valve_unit).
ESTOP_RELEASE_S = 0.040


class EstopLatch:
    """A receiver's e-stop by the rule above: set at once by an active frame, cleared by a release frame
    only ESTOP_RELEASE_S after the last active one."""

    def __init__(self) -> None:
        self.active = False
        self._t_active = -float("inf")

    def frame(self, active: bool, t: float) -> None:
        if active:
            self.active, self._t_active = True, t
        elif t - self._t_active >= ESTOP_RELEASE_S - 1e-9:
            self.active = False


def default_dbc_path() -> Path:
    """The shipped DBC: `dbc/` of a source checkout, or the copy inside an installed wheel."""
    repo = Path(__file__).resolve().parents[1] / "dbc" / DBC_NAME
    if repo.exists():
        return repo
    return Path(str(resources.files("hil") / "_dbc" / DBC_NAME))


def _attr(db: Database, msg: Message, name: str) -> str | int | float:
    attrs = msg.dbc.attributes if msg.dbc is not None else {}
    if name in attrs:
        return attrs[name].value
    assert db.dbc is not None
    definition = db.dbc.attribute_definitions[name]
    default = definition.default_value
    if definition.type_name == "ENUM" and isinstance(default, str):
        return default
    return cast("str | int | float", default)


@dataclass(frozen=True)
class MessageInfo:
    """What the rest of the code needs to know about one message, read once from the DBC."""

    name: str
    frame_id: int
    length: int
    cycle_time_s: float
    bench_only: bool
    secured: bool
    senders: tuple[str, ...]
    receivers: frozenset[str]


class Contract:
    """The loaded DBC with E2E/SecOC properties attached, indexed by name and id."""

    def __init__(self, path: str | Path | None = None) -> None:
        self.path = Path(path) if path is not None else default_dbc_path()
        self.db: Database = cantools.database.load_file(str(self.path), strict=True)  # type: ignore[assignment]
        self.info: dict[str, MessageInfo] = {}
        for msg in self.db.messages:
            self._attach_autosar(msg)
            receivers = frozenset(r for s in msg.signals for r in s.receivers)
            bench = _attr(self.db, msg, "BenchOnly")
            self.info[msg.name] = MessageInfo(
                name=msg.name,
                frame_id=msg.frame_id,
                length=msg.length,
                cycle_time_s=(msg.cycle_time or 0) / 1000.0,
                bench_only=bench in ("Yes", 1),
                secured=msg.autosar is not None and msg.autosar.secoc is not None,
                senders=tuple(msg.senders),
                receivers=receivers,
            )
        self.nodes: tuple[str, ...] = tuple(n.name for n in self.db.nodes)
        self.by_id: dict[int, Message] = {m.frame_id: m for m in self.db.messages}
        self.by_name: dict[str, Message] = {m.name: m for m in self.db.messages}

    def _attach_autosar(self, msg: Message) -> None:
        ids = str(_attr(self.db, msg, "E2EDataIDList"))
        if not ids:
            raise ValueError(
                f"{self.path}: message {msg.name} has no E2EDataIDList (every frame is protected)"
            )
        data_ids = [int(x, 0) for x in ids.split(",")]
        if len(data_ids) != 16:
            raise ValueError(f"{self.path}: {msg.name}: profile 2 needs 16 data ids, got {len(data_ids)}")
        e2e = AutosarEnd2EndProperties()
        e2e.category = "Profile2"
        e2e.data_ids = data_ids
        e2e.payload_length = int(_attr(self.db, msg, "E2EPayloadLength")) or msg.length
        spec = AutosarMessageSpecifics()
        spec._e2e = e2e  # cantools exposes no setter for these two; the ARXML loader sets them the same way
        secoc_len = int(_attr(self.db, msg, "SecOCPayloadLength"))
        if secoc_len:
            spec._secoc = AutosarSecOCProperties(
                auth_algorithm_name="HMAC-SHA256",
                freshness_algorithm_name="trip+count",
                payload_length=secoc_len,
                data_id=int(_attr(self.db, msg, "SecOCDataID")),
                auth_tx_bit_length=int(_attr(self.db, msg, "SecOCAuthTxBitLength")),
                freshness_bit_length=FRESHNESS_BITS,
                freshness_tx_bit_length=4,
            )
        msg.autosar = spec

    def receives(self, node: str) -> list[str]:
        """Names of the messages `node` consumes (it is a receiver of at least one signal)."""
        return [n for n, i in self.info.items() if node in i.receivers]

    def sends(self, node: str) -> list[str]:
        """Names of the messages `node` is the DBC sender of (its TX allowlist)."""
        return [n for n, i in self.info.items() if node in i.senders]


@functools.cache
def default_contract() -> Contract:
    return Contract()
