"""The operator console, emulated by the plant for repeatable bench runs (restbus simulation).

It replays the scenario's scripted events and sends OPERATOR_CMD and ESTOP at their DBC period and at once
when they change. The same frames come from a real console (or `hil operator ...`) outside the bench.
"""

from __future__ import annotations

from hil.config.plant import OperatorScript

LAWS = {"JOINT_PD": 0, "JT": 1}
SENSING = {"IDEAL": 0, "LIMITED": 1, "LIMITED_TRUTH": 2, "FIXED_BASE": 3, "QUASI_STATIC": 4}


class ScriptedOperator:
    def __init__(self, script: OperatorScript, dt: float, period_steps: int) -> None:
        self.events = sorted(script.events, key=lambda e: e.t)
        self.heartbeat = script.heartbeat
        self.period = period_steps
        self.dt = dt
        self._next = 0
        self.state = {"ENABLE": 0.0, "FAULT_RESET": 0.0, "LAW": 1.0, "SENSING": 0.0, "MOVE_ID": 0.0}
        self.estop = False

    def frames(self, step: int, t: float) -> list[tuple[str, dict[str, float]]]:
        """OPERATOR_CMD and ESTOP frames due at this step (cyclic, and immediately on a change)."""
        changed = estop_changed = False
        while self._next < len(self.events) and self.events[self._next].t <= t + 1e-9:
            e = self.events[self._next]
            self._next += 1
            for key, value in (
                ("ENABLE", e.enable),
                ("FAULT_RESET", e.fault_reset),
                ("LAW", LAWS[e.law] if e.law is not None else None),
                ("SENSING", SENSING[e.sensing] if e.sensing is not None else None),
                ("MOVE_ID", e.move_id),
            ):
                if value is not None:
                    self.state[key] = float(value)
                    changed = True
            if e.estop is not None and e.estop != self.estop:
                self.estop = e.estop
                estop_changed = True
        cyclic = self.heartbeat and step % self.period == 0
        out: list[tuple[str, dict[str, float]]] = []
        if cyclic or estop_changed:
            out.append(("ESTOP", {"ESTOP_ACTIVE": float(self.estop)}))
        if cyclic or changed:
            out.append(("OPERATOR_CMD", dict(self.state)))
        return out
