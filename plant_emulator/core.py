"""The plant's pure step: received frames in, frames out, ground truth recorded. No sockets, no clock.

One step k of the plant:
  sample()   the frames due at t_k, in bus order (operator, inclinometer, ultrasonic, status, bench truth,
             encoders last, then BENCH_SYNC in lockstep);
  receive()  each frame (or rejection) the valve unit got meanwhile;
  advance()  valve-unit decision (watchdog, e-stop, authentication), hydraulics, RK4 from t_k to t_k+1.
The lockstep and real-time runners in plant_emulator.process call these in that order, through the engine API
of plant_emulator.engine (this module is the reference engine's core; native/plant_emulator/core.cpp mirrors it).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from hil.codec import Frame, Rejection
from hil.config.plant import BENCH_FRAMES, PlantConfig
from hil.contract import default_contract
from plant_emulator.dynamics import PlantDynamics
from plant_emulator.faults import FaultSchedule
from plant_emulator.operator import ScriptedOperator
from plant_emulator.sensors import Encoders, Inclinometer, Ultrasonic
from plant_emulator.truth import TruthRecorder
from plant_emulator.valve_unit import ValveUnit

Array = NDArray[np.float64]
# the signals of the truth frames (hil.config.plant.BENCH_FRAMES), in their order
BENCH_KEYS = (("X", "Y", "Z"), ("VX", "VY", "VZ"), ("X", "Y", "Z"), ("ROLL", "PITCH", "YAW"), ("VX", "VY", "VZ"),
              ("WX", "WY", "WZ"))  # fmt: skip


class Outgoing(NamedTuple):
    """A frame due now (a named tuple: ~8 per step, and a frozen dataclass costs 1.5 us to build)."""

    name: str
    values: dict[str, float]
    corrupt_probability: float = 0.0  # chance that the runner flips one bit of this frame on the wire


def initial_joints(cfg: PlantConfig, dyn: PlantDynamics) -> Array:
    ini = cfg.initial
    if ini.q_m is not None:
        return np.array(ini.q_m, dtype=float)
    assert ini.ee_from_shoulder is not None
    return dyn.mm.ik(dyn.mm.shoulder_V() + np.array(ini.ee_from_shoulder), np.array(ini.ik_seed))


class PlantCore:
    def __init__(self, cfg: PlantConfig) -> None:
        self.cfg = cfg
        self.dyn = PlantDynamics(cfg)
        self.mm = self.dyn.mm
        self.dt = cfg.dt
        self.q_m0 = initial_joints(cfg, self.dyn)
        self.state = self.dyn.equilibrium(self.q_m0)
        self.faults = FaultSchedule(cfg.faults)
        ss = np.random.SeedSequence(cfg.sensors.seed)
        r_enc, r_incl, r_us, self._rng_wire = (np.random.default_rng(s) for s in ss.spawn(4))
        self.encoders = Encoders(cfg.sensors.encoders, self.dt, r_enc, self.faults)
        self.incl = Inclinometer(cfg.sensors.inclinometer, self.dt, cfg.model.gravity, r_incl, self.faults)
        self.usnd = Ultrasonic(cfg.sensors.ultrasonic, self.dt, r_us, self.faults)
        self.valves = ValveUnit(cfg.watchdog)
        contract = default_contract()
        info = contract.info
        # the bench frames saturate at their DBC range like any instrument (a fast swing of the arm can exceed
        # the 3.3 m/s of BENCH_EE_VEL): an out-of-range value must not stop the plant with an encode error
        self._bench_keys = tuple(zip(BENCH_FRAMES, BENCH_KEYS, strict=True))
        sent = cfg.sensors.bench_selection()
        self._bench_sent = tuple((i, n, keys) for i, (n, keys) in enumerate(self._bench_keys) if n in sent)
        sigs = [contract.by_name[n].get_signal_by_name(k) for n, keys in self._bench_keys for k in keys]
        self._bench_lo = np.array([x.minimum for x in sigs], dtype=float)
        self._bench_hi = np.array([x.maximum for x in sigs], dtype=float)
        self._period = {n: max(1, round(i.cycle_time_s / self.dt)) for n, i in info.items()}
        self.operator = (
            ScriptedOperator(cfg.operator, self.dt, self._period["OPERATOR_CMD"]) if cfg.operator else None
        )
        self.step_index = 0
        self.truth = TruthRecorder()
        self.ctrl_state = -1.0
        self.lockstep_timeouts = 0
        self._timeout_this_step = False
        self._timeout_unreported = False  # a step went on without the command since the last PLANT_STATUS
        self.overruns = 0
        self._observe()
        R = self._R
        self.incl.reset(R)
        self.encoders.push(self.state.q[7:10].copy())
        self.incl.update(R, self.state.v[0:3], self.state.v[3:6])
        self.usnd.update(self.state.q[0:3], R)

    @property
    def t(self) -> float:
        return self.step_index * self.dt

    def _observe(self) -> None:
        """Quantities of the current state that frames and the truth record share."""
        st, model, data = self.state, self.dyn.model, self.dyn.data
        pin.forwardKinematics(model, data, st.q, st.v)
        pin.updateFramePlacement(model, data, self.mm.ee_id)
        self._ee = np.array(data.oMf[self.mm.ee_id].translation)
        self._ee_vel = np.array(
            pin.getFrameVelocity(model, data, self.mm.ee_id, pin.LOCAL_WORLD_ALIGNED).linear
        )
        self._R = pin.Quaternion(st.q[3:7]).matrix()
        self._rpy = np.array(pin.rpy.matrixToRpy(self._R))
        self._veh_vel = self._R @ st.v[0:3]
        self._veh_rate = self._R @ st.v[3:6]

    # -- phase 1: frames due now -----------------------------------------------------------------------
    def sample(self, lockstep: bool) -> list[Outgoing]:
        k, t = self.step_index, self.t
        out: list[Outgoing] = []
        if self.faults.active("bus", "silence", t) is not None:
            return out

        def add(name: str, values: dict[str, float] | None, target: str) -> None:
            if values is not None:
                out.append(Outgoing(name, values, self.faults.corrupt_probability(target, t)))  # type: ignore[arg-type]

        if self.operator is not None:
            for name, values in self.operator.frames(k, t):
                if name == "ESTOP":
                    self.valves.on_estop(
                        bool(values["ESTOP_ACTIVE"]), t
                    )  # the console's frame reaches the valves
                add(name, values, "bus")
        if self.incl.due(k):
            add("INCLINOMETER", self.incl.sample(t), "inclinometer")
        if self.usnd.due(k):
            add("ULTRASONIC", self.usnd.sample(t), "ultrasonic")
        if k % self._period["PLANT_STATUS"] == 0 and not self.faults.dropped("plant_status", t):
            active = self.valves.cmd_active and not self.state.locked
            # the flag of a step's timeout can only reach the wire in a later step (sample() runs before the
            # wait), so it is held until a PLANT_STATUS has carried it
            add(
                "PLANT_STATUS",
                self.valves.status(active, self._timeout_unreported, self.overruns),
                "plant_status",
            )
            self._timeout_unreported = False
        if self._bench_sent and not self.faults.dropped("bench", t):
            st = self.state
            vals = np.concatenate(
                (self._ee, self._ee_vel, st.q[0:3], self._rpy, self._veh_vel, self._veh_rate)
            )
            vals = np.minimum(np.maximum(vals, self._bench_lo), self._bench_hi).tolist()
            for i, name, keys in self._bench_sent:
                add(name, dict(zip(keys, vals[3 * i : 3 * i + 3], strict=True)), "bench")
        if self.encoders.due(k):
            add("JOINT_ENCODERS", self.encoders.sample(t), "encoders")
        if lockstep:
            out.append(Outgoing("BENCH_SYNC", {"STEP": float(k)}))  # the clock itself is never faulted
        return out

    # -- phase 2: what the valve unit received ---------------------------------------------------------
    def receive(self, item: Frame | Rejection) -> None:
        if isinstance(item, Rejection):
            if item.name in ("VALVE_CMD", "ESTOP", None):
                self.valves.on_rejection(item.reason, self.t)
            return
        if item.name == "VALVE_CMD":
            self.valves.on_command(item.values, self.t)
        elif item.name == "ESTOP":
            self.valves.on_estop(bool(item.values["ESTOP_ACTIVE"]), self.t)
        elif item.name == "CTRL_STATUS":
            self.ctrl_state = float(item.values["STATE"])

    def lockstep_timeout(self) -> None:
        """This step goes on without the controller's command (the controller is late or dead)."""
        self.lockstep_timeouts += 1
        self._timeout_this_step = True
        self._timeout_unreported = True

    # -- phase 3: integrate ----------------------------------------------------------------------------
    def advance(self) -> None:
        t = self.t
        active = self.valves.update(t)
        self.dyn.set_locked(self.state, not active)
        demand = self.dyn.hyd.demand(self.valves.cmd) if active else self.state.tau
        st = self.state
        q, v, tau = st.q, st.v, st.tau  # the step replaces these arrays, so they stay the start-of-step state
        self.dyn.step(st, demand)
        # the torque at the joints at the start of the step is the RK4's first stage (computed there once)
        self.truth.append(
            {
                "t": t, "q": q, "v": v, "tau": tau,
                "joint_torque": [x + 0.0 for x in self.dyn.last_joint_torque],
                "cmd": self.valves.cmd, "valves_active": float(active), "watchdog": float(self.valves.tripped),
                "estop": float(self.valves.estop), "auth_fault": float(self.valves.auth_fault),
                "ee": self._ee, "ee_vel": self._ee_vel, "rpy": self._rpy, "veh_vel": self._veh_vel,
                "veh_rate": self._veh_rate, "ctrl_state": self.ctrl_state,
                "lockstep_timeout": float(self._timeout_this_step),
            }
        )  # fmt: skip
        self.step_index += 1
        self._timeout_this_step = False
        self._observe()
        R = self._R
        self.encoders.push(st.q[7:10].copy())
        self.incl.update(R, st.v[0:3], st.v[3:6])
        self.usnd.update(st.q[0:3], R)

    def meta(self) -> dict[str, object]:
        return {
            "dt": self.dt,
            "q_m0": self.q_m0.tolist(),
            "shoulder_V": self.mm.shoulder_V().tolist(),
            "steps": self.step_index,
            "lockstep_timeouts": self.lockstep_timeouts,
            "valve_rejected": self.valves.rejected,
            "overruns": self.overruns,
            "config": self.cfg.model_dump(mode="json"),
        }
