"""Frame fuzzing of the closed loop: the lockstep plant and controller cores joined through their (keyed)
codecs, with random and hostile frames injected into both directions of the frame stream.

Why in process: 10^6 frames in a couple of minutes, deterministic for a seed, and the injection sees every
frame a legitimate sender produced, so whether a frame acted on was genuine is judged here, independently
of the codec: a frame is *acted on* when the receiving codec returns it as a `Frame` (the core then uses
it). An injected frame acted on is
* `corrupt` when its (id, bytes) equal no frame a legitimate sender produced in this run: must be 0;
* a `replay` otherwise. On SecOC-secured ids this must be 0 too; on the other ids E2E profile 2 cannot tell
  a replay whose COUNTER happens to fit from the genuine frame (an old but authentic value): counted and
  reported, not a failure.

Classes of injected frames (`MIX`): random id/DLC/payload (also extended, remote and FD frames), a known id
with a bad CRC, a verbatim copy of one of the last 12 frames of its id (a stale or repeated COUNTER), a
known id with a valid CRC and the next COUNTER but an out-of-range value. `REPLAY_MIX` adds verbatim
replays of frames 16..64 frames old, which E2E accepts whenever their COUNTER happens to fit (1 in 4):
on E2E-only ids that is a known limit of the profile, reported on its own. The MAC-level attack on the
secured ids (random MACs, replays, a rogue key) is the rogue phase (`attack=True`, `ATTACK_MIX`), judged
separately: the receivers refuse it without a lock-out, but at these rates the controller's bad-frame
budget (BAD_FRAMES) ends the move, by policy.
"""

from __future__ import annotations

import secrets
import tempfile
import traceback
from collections import Counter, deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np
from cantools.autosar.end_to_end import apply_profile2_crc
from cantools.database.can import Message

from controller.core import ControllerCore
from hil.codec import PROTOCOL_SIGNALS, Codec, EncodeError, Frame, Rejection
from hil.config.controller import ControllerConfig
from hil.config.plant import PlantConfig
from hil.config.scenario import ScenarioConfig
from hil.contract import default_contract
from plant_emulator.core import PlantCore
from plant_emulator.process import CONSUMES, PLANT_NODES

MIX = {"random": 0.55, "bad_crc": 0.25, "stale_counter": 0.10, "out_of_range": 0.10}
REPLAY_MIX = {"random": 0.54, "bad_crc": 0.25, "stale_counter": 0.10, "out_of_range": 0.10, "replay": 0.01}
ATTACK_MIX = {"random_mac": 0.35, "replay": 0.30, "wrong_key": 0.25, "stale_counter": 0.10}
REPLAY_AGE = 64  # frames of the same id
STALE_AGE = 12  # a stale or repeated frame: one of the last 12 of its id (COUNTER 0 or 5..15 behind)


@dataclass
class FuzzReport:
    frames_injected: int = 0
    by_class: Counter[str] = field(default_factory=Counter)
    rejected_by_reason: Counter[str] = field(default_factory=Counter)  # injected frames, both receivers
    crashes: int = 0
    crash_traces: list[str] = field(default_factory=list)
    corrupt_acted_on: int = 0
    replay_acted_on_secured: int = 0
    replay_acted_on_unsecured: int = 0
    genuine_rejected: Counter[str] = field(default_factory=Counter)  # collateral: legitimate frames refused
    acted_on: list[str] = field(default_factory=list)  # the first injected frames acted on, described
    replays_by_message: Counter[str] = field(default_factory=Counter)  # replays acted on, E2E-only ids
    not_carried: int = 0  # frames the real bus could not carry (FD frames on a classic CAN socket)
    final_state: str = ""
    faults: int = 0
    valves_active_steps: int = 0
    steps: int = 0
    truth: dict[str, Any] = field(default_factory=dict, repr=False)

    def as_dict(self) -> dict[str, Any]:
        return {
            "frames_injected": self.frames_injected,
            "by_class": dict(self.by_class),
            "rejected_by_reason": dict(self.rejected_by_reason),
            "crashes": self.crashes,
            "corrupt_acted_on": self.corrupt_acted_on,
            "replay_acted_on_secured": self.replay_acted_on_secured,
            "replay_acted_on_unsecured": self.replay_acted_on_unsecured,
            "genuine_rejected": dict(self.genuine_rejected),
            "final_state": self.final_state,
            "faults": self.faults,
            "valves_active_steps": self.valves_active_steps,
            "steps": self.steps,
            "acted_on_examples": self.acted_on,
            "replays_by_message": dict(self.replays_by_message),
            "not_carried": self.not_carried,
        }


class Injector:
    """Builds the injected frames; remembers every legitimate frame (for replays and for the judgement)."""

    def __init__(self, rng: np.random.Generator, attack: bool, mix: dict[str, float] | None = None) -> None:
        self.rng = rng
        self.attack = attack
        self.contract = default_contract()
        rogue_keys = _keys()  # a node with keys of its own, not the system's
        self.rogue = {
            "VALVE_CMD": Codec("CTRL", keys=rogue_keys),
            "OPERATOR_CMD": Codec("OPER", keys=rogue_keys),
        }
        self.secured = {i.frame_id for i in self.contract.info.values() if i.secured}
        self.genuine: set[tuple[int, bytes]] = set()
        self.history: dict[int, deque[can.Message]] = {}
        mix = mix or (ATTACK_MIX if attack else MIX)
        self.classes = list(mix)
        self.p = np.array([mix[c] for c in self.classes])
        self.p /= self.p.sum()

    def saw(self, m: can.Message) -> None:
        self.genuine.add((m.arbitration_id, bytes(m.data)))
        self.history.setdefault(m.arbitration_id, deque(maxlen=REPLAY_AGE)).append(m)

    def is_genuine(self, m: can.Message) -> bool:
        return (m.arbitration_id, bytes(m.data)) in self.genuine

    def _target(self, ids: list[int]) -> Message:
        """A known message to forge: the secured ones in attack mode, the others otherwise (see above)."""
        pool = [i for i in ids if (i in self.secured) == self.attack] or ids
        return self.contract.by_id[int(self.rng.choice(pool))]

    def _last_values(self, msg: Message) -> tuple[dict[str, float], int]:
        h = self.history.get(msg.frame_id)
        if not h:
            vals = {s.name: float(s.minimum or 0) for s in msg.signals}
            return vals, 0
        raw = msg.decode(bytes(h[-1].data), decode_choices=False, scaling=False)
        assert isinstance(raw, dict)
        vals = {str(k): float(v) for k, v in raw.items()}  # type: ignore[arg-type]
        return vals, int(vals["COUNTER"])

    def _craft(self, msg: Message, raw: dict[str, float]) -> bytes:
        """The frame of raw signal values `raw`, with a valid E2E CRC (cantools encodes, not by hand)."""
        data = msg.encode({k: int(v) for k, v in raw.items()}, scaling=False, strict=False)
        out = apply_profile2_crc(data, msg)
        assert out is not None
        return bytes(out)

    def make(self, ids: list[int]) -> tuple[str, can.Message]:
        kind = str(self.rng.choice(self.classes, p=self.p))
        rng = self.rng
        if kind == "random":
            ext, fd = rng.random() < 0.05, rng.random() < 0.05
            n = int(rng.integers(0, 65 if fd else 9))
            fid = int(rng.integers(0, 1 << 29)) if ext else int(rng.integers(0, 0x800))
            m = can.Message(arbitration_id=fid, is_extended_id=ext, is_fd=fd, is_remote_frame=rng.random() < 0.02,
                            data=rng.bytes(n), check=False)  # fmt: skip
            return kind, m
        msg = self._target(ids)
        raw, counter = self._last_values(msg)
        if kind == "wrong_key":
            vals = {
                k: v * float(msg.get_signal_by_name(k).scale)
                for k, v in raw.items()
                if k not in PROTOCOL_SIGNALS
            }
            try:
                return kind, self.rogue[msg.name].encode(msg.name, _forced_active(vals))
            except EncodeError:
                kind = "random_mac"
        if kind == "random_mac":  # the next COUNTER, a valid CRC, any MAC: a guess of the authenticator
            raw["COUNTER"] = (counter + 1) % 16
            raw["MAC"] = float(rng.integers(0, 1 << msg.get_signal_by_name("MAC").length))
            raw.update({k: 1.0 for k in ("ACTIVE", "ENABLE") if k in raw})
            return kind, can.Message(
                arbitration_id=msg.frame_id, data=self._craft(msg, raw), is_extended_id=False
            )
        h = self.history.get(msg.frame_id)
        if kind in ("replay", "stale_counter") and h:
            # verbatim genuine frames: a stuck or delayed sender (stale, repeated) or a recording (replay)
            lo, hi = (0, STALE_AGE) if kind == "stale_counter" else (STALE_AGE + 4, len(h))
            if hi > lo and len(h) > lo:
                old = h[-1 - int(rng.integers(lo, min(hi, len(h))))]
                return kind, can.Message(
                    arbitration_id=old.arbitration_id, data=bytes(old.data), is_extended_id=False
                )
        if kind == "bad_crc":
            data = bytearray(self._craft(msg, raw) if rng.random() < 0.5 else rng.bytes(msg.length))
            good = apply_profile2_crc(bytes(data), msg)
            assert good is not None
            data[0] = (good[0] + int(rng.integers(1, 256))) % 256  # any CRC but the right one
            return kind, can.Message(arbitration_id=msg.frame_id, data=bytes(data), is_extended_id=False)
        if kind == "out_of_range":
            sig = [s for s in msg.signals if s.name not in PROTOCOL_SIGNALS and _headroom(s)]
            if sig:
                s = sig[int(rng.integers(0, len(sig)))]
                room = _headroom(s)
                assert room is not None
                raw[s.name] = float(room[int(rng.integers(0, 2))])
                raw["COUNTER"] = (counter + 1) % 16
                return kind, can.Message(
                    arbitration_id=msg.frame_id, data=self._craft(msg, raw), is_extended_id=False
                )
        # nothing recorded yet (or no room out of range): a bad CRC instead
        data = bytearray(rng.bytes(msg.length))
        good = apply_profile2_crc(bytes(data), msg)
        assert good is not None
        data[0] = (good[0] + 1) % 256
        return "bad_crc", can.Message(arbitration_id=msg.frame_id, data=bytes(data), is_extended_id=False)


def _forced_active(vals: dict[str, float]) -> dict[str, float]:
    """What a rogue would send: valves active and driven, the controller enabled."""
    out = dict(vals)
    for k in ("ACTIVE", "ENABLE"):
        if k in out:
            out[k] = 1.0
    for k in ("VALVE_J1", "VALVE_J2", "VALVE_J3"):
        if k in out:
            out[k] = 50.0
    return out


def _headroom(s: Any) -> tuple[int, int] | None:
    """Raw values just outside [min, max] that the signal's bits can still carry (None: no such value)."""
    if s.minimum is None or s.maximum is None or s.is_float:
        return None
    lo_raw = round((float(s.minimum) - float(s.offset)) / float(s.scale))
    hi_raw = round((float(s.maximum) - float(s.offset)) / float(s.scale))
    bits_lo, bits_hi = (
        (-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1) if s.is_signed else (0, (1 << s.length) - 1)
    )
    below, above = lo_raw - 1, hi_raw + 1
    if below < bits_lo or above > bits_hi:
        return None
    return below, above


def _keys() -> dict[str, bytes]:
    return {n: secrets.token_bytes(32) for n, i in default_contract().info.items() if i.secured}


class BusTransport:
    """Carries each stream over a real bus (e.g. vcan0) between two sockets, in order: the receiving codec
    decodes what the kernel delivered. Frames the bus cannot carry (FD on a classic socket) come back
    None. Waits for each frame with a timeout (a condition, never a sleep)."""

    def __init__(self, spec: str, timeout: float = 20.0) -> None:
        from hil.bus import open_bus

        self.a, self.b = open_bus(spec), open_bus(spec)
        self.timeout = timeout
        self.mismatched = 0

    def __call__(self, msgs: list[can.Message], forward: bool = True) -> list[can.Message | None]:
        tx, rx = (self.a, self.b) if forward else (self.b, self.a)
        sent: list[bool] = []
        for m in msgs:
            try:
                tx.send(m, timeout=self.timeout)
                sent.append(True)
            except (can.CanError, ValueError, OSError):
                sent.append(False)
        out: list[can.Message | None] = []
        for m, ok in zip(msgs, sent, strict=True):
            if not ok:
                out.append(None)
                continue
            got = rx.recv(timeout=self.timeout)
            if got is None:
                raise TimeoutError(
                    f"frame 0x{m.arbitration_id:X} sent but not received within {self.timeout} s"
                )
            if got.arbitration_id != m.arbitration_id or bytes(got.data) != bytes(m.data):
                self.mismatched += 1
            out.append(got)
        return out

    def close(self) -> None:
        self.a.shutdown()
        self.b.shutdown()


def run_fuzz(scn: ScenarioConfig, frames: int, seed: int = 1, attack: bool = False,
             ctrl_overrides: dict[str, Any] | None = None, mix: dict[str, float] | None = None,
             transport: BusTransport | None = None) -> FuzzReport:  # fmt: skip
    """Run `scn` in process with `frames` injected frames spread evenly over its steps (0: a clean run);
    with `transport`, every frame of both directions travels over that bus."""
    from hil.bench.run import effective_configs

    with tempfile.TemporaryDirectory() as tmp:
        plant_cfg, ctrl_cfg = effective_configs(
            scn.model_copy(update={"security": False}), Path(tmp), scn.bus
        )
    if ctrl_overrides:
        d = ctrl_cfg.model_dump()
        for path, v in ctrl_overrides.items():
            a, b = path.split(".")
            d[a][b] = v
        ctrl_cfg = ControllerConfig.model_validate(d)
    inj = Injector(np.random.default_rng(seed), attack, mix)
    return _loop(plant_cfg, ctrl_cfg, scn.duration, frames, inj, transport)


def _loop(plant_cfg: PlantConfig, ctrl_cfg: ControllerConfig, duration: float, frames: int,
          inj: Injector, transport: BusTransport | None) -> FuzzReport:  # fmt: skip
    keys = _keys()
    plant, ctrl = PlantCore(plant_cfg), ControllerCore(ctrl_cfg)
    pcod = Codec(PLANT_NODES, consume=CONSUMES, keys=keys)
    ccod = Codec("CTRL", keys=keys)
    rep = FuzzReport()
    c = default_contract()
    ctrl_ids = sorted(c.info[n].frame_id for n in ccod.consumed)
    plant_ids = sorted(c.info[n].frame_id for n in CONSUMES)
    steps = round(duration / plant_cfg.dt)
    per_step = frames / steps if steps else 0.0
    owed = 0.0

    def deliver(cod: Codec, legit: list[can.Message], ids: list[int], n: int) -> list[Frame | Rejection]:
        """Decode the step's genuine frames with `n` injected ones at random places among them."""
        mine = {(m.arbitration_id, bytes(m.data)) for m in legit}
        for m in legit:
            inj.saw(m)
        stream: list[tuple[can.Message, str | None]] = [(m, None) for m in legit]
        for _ in range(n):
            kind, m = inj.make(ids)
            rep.by_class[kind] += 1
            rep.frames_injected += 1
            stream.insert(int(inj.rng.integers(0, len(stream) + 1)), (m, kind))
        if transport is not None:
            wire = transport([m for m, _ in stream], cod is ccod)
            rep.not_carried += sum(1 for w in wire if w is None)
            stream = [(w, tag) for w, (_, tag) in zip(wire, stream, strict=True) if w is not None]
        items: list[Frame | Rejection] = []
        for m, tag in stream:
            try:
                r = cod.decode(m)
            except Exception:  # a crash is a finding: recorded, the run goes on
                rep.crashes += 1
                rep.crash_traces.append(traceback.format_exc(limit=5))
                continue
            items.append(r)
            if isinstance(r, Rejection):
                if tag is not None:
                    rep.rejected_by_reason[r.reason.value] += 1
                elif r.reason.value != "not_consumed":
                    rep.genuine_rejected[f"{r.name}:{r.reason.value}"] += 1
                continue
            if tag is None or (m.arbitration_id, bytes(m.data)) in mine:
                continue  # the genuine frame of this step (an injected copy of it is that frame itself)
            if len(rep.acted_on) < 20:
                rep.acted_on.append(
                    f"step {rep.steps} {tag} {r.name} {bytes(m.data).hex()} genuine={inj.is_genuine(m)}"
                )
            if not inj.is_genuine(m):
                rep.corrupt_acted_on += 1
            elif m.arbitration_id in inj.secured:
                rep.replay_acted_on_secured += 1
            else:
                rep.replay_acted_on_unsecured += 1
                rep.replays_by_message[f"{r.name} -> {cod.node}"] += 1
        return items

    for k in range(steps):
        owed += per_step
        n_ctrl = int(owed * 0.8)
        n_plant = int(owed) - n_ctrl
        owed -= n_ctrl + n_plant
        legit = [pcod.encode(o.name, o.values) for o in plant.sample(lockstep=True)]
        items = deliver(ccod, legit, ctrl_ids, n_ctrl)
        frs = [x for x in items if isinstance(x, Frame)]
        rejs = [x for x in items if isinstance(x, Rejection)]
        try:
            cyc = ctrl.step(frs, k * plant_cfg.dt, rejs)
        except Exception:
            rep.crashes += 1
            rep.crash_traces.append(traceback.format_exc(limit=8))
            break
        out = [ccod.encode("VALVE_CMD", cyc.valve)]
        if cyc.status is not None:
            out.append(ccod.encode("CTRL_STATUS", cyc.status))
        for item in deliver(pcod, out, plant_ids, n_plant):
            plant.receive(item)
        plant.advance()
        rep.steps += 1
    from controller.safety import State

    rep.final_state = State(int(ctrl.safety.state)).name
    rep.faults = int(ctrl.safety.latched)
    rep.truth = plant.truth.columns()
    rep.valves_active_steps = int(np.sum(rep.truth["valves_active"]))
    rep.truth["_shoulder_V"] = np.array(plant.mm.shoulder_V())
    return rep
