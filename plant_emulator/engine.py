"""The plant engine: one API, raw frames in and out, for the two implementations of the plant's cycle.

    engine = make_engine(cfg)                # cfg.engine: "compiled" (default) or "python" (the reference)
    tx = engine.sample(lockstep=True)        # the frames due at t_k: hil.frames records, ready for the wire
    bits = engine.receive(rx)                # frames from the bus -> the plant's codec -> the valve unit
    engine.advance()                         # valve unit, hydraulics, RK4 from t_k to t_k+1, truth row
    tx = engine.cycle(rx, lockstep=True)     # receive + advance + sample: one whole step in one call

Frames cross as one `bytes` of 24-byte records (hil.frames; only the runner that owns a python-can bus turns
them into Messages), so the runners (plant_emulator.process), the in-process bench and the benchmarks call
the same methods whichever engine runs. `receive` returns the bits `1 << message index` (DBC order) of the
messages accepted, e.g. `bits & VALVE_CMD_BIT` ends a lockstep runner's wait.

The Python engine is `hil.codec.Codec` (cantools) + `plant_emulator.core.PlantCore`, the reference; the
compiled one (plant_emulator.compiled) runs the same cycle in C++ with the compiled codec, and
tests/native/test_plant_engines.py holds the two equal frame for frame.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from hil import frames
from hil.codec import Codec, Frame
from hil.codec_setup import check_sends, codec_from_security, security_parts
from hil.config.plant import BENCH_FRAMES, PlantConfig
from hil.contract import default_contract
from hil.secoc import TripStore
from plant_emulator.core import PlantCore

Array = NDArray[np.float64]
PLANT_NODES = ("ENC", "INCL", "USND", "VALVE", "OPER", "BENCH")
CONSUMES = ("VALVE_CMD", "ESTOP", "CTRL_STATUS")
# what the emulator sends (its sensors, the valve unit's status, the scripted operator, the bench's clock and
# truth): checked against the DBC's senders at start-up, a frame of another node's is never encoded
SENDS = ("JOINT_ENCODERS", "INCLINOMETER", "ULTRASONIC", "PLANT_STATUS", "ESTOP", "OPERATOR_CMD", "BENCH_SYNC",
         *BENCH_FRAMES)  # fmt: skip
STATE_FILE = "plant_freshness.json"
MESSAGE_INDEX = {m.name: k for k, m in enumerate(default_contract().db.messages)}  # native dbc_table's order
VALVE_CMD_BIT = 1 << MESSAGE_INDEX["VALVE_CMD"]
CTRL_STATUS_BIT = 1 << MESSAGE_INDEX["CTRL_STATUS"]


class Truth(Protocol):
    """The ground truth so far (plant_emulator.truth.TruthRecorder, or the compiled engine's view of it)."""

    @property
    def n(self) -> int: ...

    def columns(self) -> dict[str, Array]: ...

    def save(self, path: Any, meta: dict[str, Any]) -> Any: ...


class PlantEngine(Protocol):
    kind: str  # "compiled" | "python"
    dt: float
    q_m0: Array
    truth: Truth
    overruns: int  # the real-time runner counts its late steps here (PLANT_STATUS.OVERRUNS)

    @property
    def step_index(self) -> int: ...

    @property
    def t(self) -> float: ...

    @property
    def lockstep_timeouts(self) -> int: ...

    def sample(self, lockstep: bool) -> bytes: ...

    def receive(self, frames: bytes) -> int: ...

    def lockstep_timeout(self) -> None: ...

    def advance(self) -> None: ...

    def cycle(self, frames: bytes, lockstep: bool) -> bytes: ...

    def reserve(self, steps: int) -> None: ...  # room for `steps` more truth rows now (a run of known length)

    def meta(self) -> dict[str, object]: ...

    # the plant's codec: what it refused (by message and reason), its SecOC receivers
    def codec_stats(self) -> dict[tuple[str, str], int]: ...

    def rejected_by_reason(self) -> dict[str, int]: ...

    def auth_state(self) -> dict[str, dict[str, int | bool]]: ...


def by_reason(stats: dict[tuple[str, str], int]) -> dict[str, int]:
    out: dict[str, int] = {}
    for (_, reason), n in stats.items():
        out[reason] = out.get(reason, 0) + n
    return out


class PythonEngine:
    """The reference engine: the cantools codec around `PlantCore`, the frames packed as records."""

    kind = "python"

    def __init__(self, cfg: PlantConfig, codec: Codec) -> None:
        self.core = PlantCore(cfg)
        self.codec = codec
        self.dt = cfg.dt
        self.q_m0 = self.core.q_m0
        self.truth: Truth = self.core.truth
        self._rng_wire = self.core._rng_wire

    @property
    def step_index(self) -> int:
        return self.core.step_index

    @property
    def t(self) -> float:
        return self.core.t

    @property
    def overruns(self) -> int:
        return self.core.overruns

    @overruns.setter
    def overruns(self, n: int) -> None:
        self.core.overruns = n

    @property
    def lockstep_timeouts(self) -> int:
        return self.core.lockstep_timeouts

    def sample(self, lockstep: bool) -> bytes:
        rng, t = self._rng_wire, self.core.t
        out = bytearray()
        for o in self.core.sample(lockstep):
            msg = self.codec.encode(o.name, o.values)
            data = bytearray(msg.data)
            # a corrupt fault flips one bit of the frame on the wire; two uniforms per frame at risk (the
            # compiled engine consumes the same Generator's uniforms in blocks)
            if o.corrupt_probability > 0.0 and rng.random() < o.corrupt_probability:
                bit = int(rng.random() * (8 * len(data)))
                data[bit // 8] ^= 1 << (bit % 8)
            out += frames.RECORD.pack(msg.arbitration_id, len(data), 0, 0, bytes(data), t)
        return bytes(out)

    def receive(self, blob: bytes) -> int:
        bits = 0
        for m in frames.unpack(blob):
            item = self.codec.decode(m)
            self.core.receive(item)
            if isinstance(item, Frame):
                bits |= 1 << MESSAGE_INDEX[item.name]
        return bits

    def lockstep_timeout(self) -> None:
        self.core.lockstep_timeout()

    def advance(self) -> None:
        self.core.advance()

    def cycle(self, blob: bytes, lockstep: bool) -> bytes:
        self.receive(blob)
        self.core.advance()
        return self.sample(lockstep)

    def reserve(self, steps: int) -> None:
        self.core.truth.reserve(steps)

    def meta(self) -> dict[str, object]:
        return self.core.meta()

    def codec_stats(self) -> dict[tuple[str, str], int]:
        return dict(self.codec.stats)

    def rejected_by_reason(self) -> dict[str, int]:
        return by_reason(self.codec_stats())

    def auth_state(self) -> dict[str, dict[str, int | bool]]:
        return self.codec.auth_state()


def make_engine(cfg: PlantConfig, secure: bool = True) -> PlantEngine:
    """The engine `cfg.engine` names, its codec from `cfg.security` (keys, persisted trip counters, SecOC
    required when on). `secure=False`: no keys and no authentication required, as the in-process wire.
    A DBC that does not let the emulated nodes send what they send is a ConfigError (one line, exit 2)."""
    check_sends(default_contract(), PLANT_NODES, SENDS, "hil-plant")
    if cfg.engine == "python":
        if secure:
            return PythonEngine(cfg, codec_from_security(cfg.security, PLANT_NODES, STATE_FILE, CONSUMES))
        return PythonEngine(cfg, Codec(PLANT_NODES, consume=CONSUMES, require_auth=False))
    from plant_emulator.compiled import CompiledEngine

    if secure:
        return CompiledEngine(cfg, *security_parts(cfg.security, STATE_FILE))
    return CompiledEngine(cfg, {}, TripStore(None), False)
