"""The telemetry schema, version 1: one binary layout at the loop rate, three JSON forms for people.

Why two forms: the binary record is packed in the loop thread in about 2 us (the core mutates its record
in place every cycle, so it must be copied there) and carries every cycle exactly as the daemon's own
record (controller.record) holds it; the JSON forms are made from it on the publisher thread, decimated,
for people and tools. Every field and unit is listed in docs/telemetry.md; a change of layout or meaning
bumps SCHEMA_VERSION, which each sample also declares in its zenoh Encoding's schema.
"""

from __future__ import annotations

import math
import struct
from typing import Any

import numpy as np
import zenoh

from controller.safety import Fault, State
from controller.sensing import Health, Law, Sensing

SCHEMA_VERSION = 1
_HEADER = struct.Struct("<HHIdBBBBBBBxII2d")  # version, size, seq, t, 7 x u8 + pad, faults, rejected, 2 NIS
VECTORS: tuple[tuple[str, int], ...] = (
    ("q", 3), ("qd", 3), ("x_des", 3), ("x_e", 3), ("torque", 3), ("cmd", 3), ("est_delta", 6), ("est_sigma", 6),
)  # fmt: skip
RAW_SIZE = _HEADER.size + 8 * sum(n for _, n in VECTORS)  # 288 bytes
_SMALL = ("state", "law", "sensing", "move_id", "move_active", "active", "estimator")

RAW_ENCODING = zenoh.Encoding("application/octet-stream").with_schema(f"mobman.cycle.v{SCHEMA_VERSION}")
JSON_ENCODINGS = {
    name: zenoh.Encoding.APPLICATION_JSON.with_schema(f"mobman.{name}.v{SCHEMA_VERSION}")
    for name in ("state", "estimate", "health", "status", "config", "verdict", "truth")
}


def pack_raw(seq: int, r: Any) -> bytes:
    """The binary form of a CycleRecord (controller.record): little-endian, fixed layout, RAW_SIZE bytes."""
    head = _HEADER.pack(SCHEMA_VERSION, RAW_SIZE, seq & 0xFFFFFFFF, r.t, r.state, r.law, r.sensing, r.move_id,
                        r.move_active, r.active, r.estimator, int(r.faults) & 0xFFFFFFFF,
                        min(int(r.rejected), 0xFFFFFFFF), r.nis_incl, r.nis_usnd)  # fmt: skip
    return head + b"".join(np.asarray(getattr(r, k), dtype="<f8").tobytes() for k, _ in VECTORS)


def unpack_raw(data: bytes) -> dict[str, Any]:
    """A binary sample back into a dict named as CycleRecord (plus `seq`); vectors as lists of floats."""
    if len(data) < _HEADER.size:
        raise ValueError(f"cycle sample of {len(data)} bytes is shorter than its header")
    h = _HEADER.unpack_from(data)
    if h[0] != SCHEMA_VERSION or h[1] != len(data):
        raise ValueError(
            f"cycle sample of schema v{h[0]}, {len(data)} bytes; this reader knows v{SCHEMA_VERSION}"
        )
    out: dict[str, Any] = {"seq": h[2], "t": h[3]}
    out.update(zip(_SMALL, h[4:11], strict=True))
    out["move_active"], out["active"] = bool(out["move_active"]), bool(out["active"])
    out["faults"], out["rejected"], out["nis_incl"], out["nis_usnd"] = h[11:15]
    vals = np.frombuffer(data, dtype="<f8", offset=_HEADER.size)
    i = 0
    for k, n in VECTORS:
        out[k] = vals[i : i + n].tolist()
        i += n
    return out


def _name(enum: Any, value: int) -> str:
    try:
        return str(enum(value).name)
    except ValueError:
        return f"UNKNOWN({value})"


def fault_names(bits: int) -> list[str]:
    return [str(f.name) for f in Fault if f.value & bits]


def state_json(c: dict[str, Any]) -> dict[str, Any]:
    """The human form of the arm and the law (controller/state)."""
    err = math.dist(c["x_des"], c["x_e"]) if c["state"] == State.ENABLED else 0.0  # else stale
    return {
        "v": SCHEMA_VERSION, "seq": c["seq"], "t": c["t"], "state": _name(State, c["state"]),
        "law": _name(Law, c["law"]), "sensing": _name(Sensing, c["sensing"]), "move_id": c["move_id"],
        "move_active": c["move_active"], "active": c["active"], "q": c["q"], "qd": c["qd"],
        "x_des": c["x_des"], "x_e": c["x_e"], "ee_error": err, "torque": c["torque"], "cmd": c["cmd"],
    }  # fmt: skip


def estimate_json(c: dict[str, Any]) -> dict[str, Any]:
    """The vehicle estimate (controller/estimate): Kalman deflection and its standard deviation."""
    return {
        "v": SCHEMA_VERSION, "seq": c["seq"], "t": c["t"], "health": _name(Health, c["estimator"]),
        "delta": c["est_delta"], "sigma": c["est_sigma"], "nis_incl": c["nis_incl"], "nis_usnd": c["nis_usnd"],
    }  # fmt: skip


def health_json(c: dict[str, Any], refused: str, counters: dict[str, int], final: bool) -> dict[str, Any]:
    """Safety and transport health (controller/health); `final` marks the daemon's last sample."""
    return {
        "v": SCHEMA_VERSION, "seq": c["seq"], "t": c["t"], "state": _name(State, c["state"]),
        "faults": c["faults"], "fault_names": fault_names(c["faults"]), "rejected": c["rejected"],
        "refused": refused, "telemetry": counters, "final": final,
    }  # fmt: skip


# -- JSON Schemas (MCAP channels, docs) ------------------------------------------------------------------
def _num(unit: str) -> dict[str, Any]:
    return {"type": "number", "description": unit}


def _vec(n: int, unit: str) -> dict[str, Any]:
    return {"type": "array", "items": {"type": "number"}, "minItems": n, "maxItems": n, "description": unit}


_COMMON = {"v": {"type": "integer", "description": "schema version"},
           "seq": {"type": "integer", "description": "cycle number since the daemon started"},
           "t": _num("s, controller time of the cycle (plant time in lockstep)")}  # fmt: skip
_ENUM = {"type": "string"}
STATE_PROPS = {
    **_COMMON, "state": _ENUM, "law": _ENUM, "sensing": _ENUM, "move_id": {"type": "integer"},
    "move_active": {"type": "boolean"}, "active": {"type": "boolean"}, "q": _vec(3, "rad"), "qd": _vec(3, "rad/s"),
    "x_des": _vec(3, "m, inertial (JT) or vehicle (PD) frame"), "x_e": _vec(3, "m, same frame as x_des"),
    "ee_error": _num("m, |x_des - x_e|"), "torque": _vec(3, "N m"), "cmd": _vec(3, "percent of full valve opening"),
}  # fmt: skip
ESTIMATE_PROPS = {
    **_COMMON, "health": _ENUM, "delta": _vec(6, "m (x, y, z), rad (roll, pitch, yaw): suspension deflection"),
    "sigma": _vec(6, "same units as delta, 1 sigma"), "nis_incl": _num("1, normalised innovation squared"),
    "nis_usnd": _num("1, normalised innovation squared"),
}  # fmt: skip
HEALTH_PROPS = {
    **_COMMON, "state": _ENUM, "faults": {"type": "integer", "description": "latched Fault bits"},
    "fault_names": {"type": "array", "items": _ENUM}, "rejected": {"type": "integer"}, "refused": _ENUM,
    "telemetry": {"type": "object"}, "final": {"type": "boolean"},
}  # fmt: skip
RAW_PROPS = {
    **{k: v for k, v in _COMMON.items() if k != "v"}, **{k: {"type": "integer"} for k in _SMALL},
    "move_active": {"type": "boolean"}, "active": {"type": "boolean"}, "faults": {"type": "integer"},
    "rejected": {"type": "integer"}, "nis_incl": _num("1"), "nis_usnd": _num("1"),
    **{k: _vec(n, "see controller/state and controller/estimate") for k, n in VECTORS},
}  # fmt: skip


TRUTH_PROPS = {
    "v": _COMMON["v"], "step": {"type": "integer", "description": "row of the plant's truth.npz"},
    "t": _num("s, plant time of the row"), "ee": _vec(3, "m, inertial"), "ee_vel": _vec(3, "m/s, inertial"),
    "rpy": _vec(3, "rad, vehicle roll, pitch, yaw"), "veh_vel": _vec(3, "m/s, inertial"),
    "veh_rate": _vec(3, "rad/s, inertial"), "q_m": _vec(3, "rad"), "cmd": _vec(3, "percent, last valid command"),
    "valves_active": _num("1 when the valve unit follows commands"), "ctrl_state": _num("last CTRL_STATUS.STATE, -1 before any"),
}  # fmt: skip


def json_schema(title: str, props: dict[str, Any]) -> dict[str, Any]:
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title, "type": "object",
            "properties": props}  # fmt: skip


SCHEMAS = {
    "state": json_schema(f"mobman.state.v{SCHEMA_VERSION}", STATE_PROPS),
    "estimate": json_schema(f"mobman.estimate.v{SCHEMA_VERSION}", ESTIMATE_PROPS),
    "health": json_schema(f"mobman.health.v{SCHEMA_VERSION}", HEALTH_PROPS),
    "raw": json_schema(f"mobman.cycle.v{SCHEMA_VERSION}", RAW_PROPS),
    "truth": json_schema(f"mobman.truth.v{SCHEMA_VERSION}", TRUTH_PROPS),
}
