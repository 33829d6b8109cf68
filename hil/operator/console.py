"""The operator console: the panel it sends, the bus loop, and the commands, each checked against the
controller's CTRL_STATUS before it is sent and confirmed by it after, with a deadline (never a fixed wait).

The panel is what a physical console's switches hold: ENABLE (the dead-man switch, low unless enabled),
LAW and SENSING (taken by the controller at its enable transition), MOVE_ID (a change to a configured
move's id starts it; the console puts it back to 0 once the controller has taken it, so the same move can
be asked for again), FAULT_RESET (a short pulse: its rising edge is what counts) and the latched e-stop.
When the controller leaves ENABLED on its own (a fault, an e-stop), the console drops ENABLE as well:
re-enabling is always an explicit `enable` (a fresh rising edge, as the controller requires).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import asdict
from typing import Any, TextIO, cast

import can
import numpy as np

from hil.codec import Codec, Frame
from hil.config.controller import ControllerConfig, MoveConfig
from hil.contract import default_contract
from hil.e2e import Profile2
from hil.operator.panel import FRESH_S, LAWS, SENSINGS, Panel, Status, resolve_move

Reply = tuple[bool, str]
# The controller acts on our frame within a cycle; a change it has not shown DECIDED_STATUSES statuses
# (250 ms of its time) and DECIDED_S after the frame went out was refused. Counted in statuses, not only in
# wall time: on a loaded host statuses queue up, and the first ones after our frame are older than it.
DECIDED_STATUSES = 25
DECIDED_S = 0.25
PULSE_FRAMES = 3  # frames FAULT_RESET stays high (one rising edge, robust to a lost frame)


class Console:
    """The OPER node. `run()` is the bus loop (its own thread); `handle()` serves one command (any thread)."""

    def __init__(self, cfg: ControllerConfig, bus: can.BusABC, codec: Codec, bus_name: str,
                 out: TextIO | None = None) -> None:  # fmt: skip
        from controller.feasibility import Feasibility

        self.cfg, self.bus, self.codec, self.bus_name, self.out = cfg, bus, codec, bus_name, out
        self.panel = Panel()
        self.period = default_contract().info["OPERATOR_CMD"].cycle_time_s
        self.feas = Feasibility(cfg)  # the controller's own model and limits: names, targets, the move check
        self.running = True
        self.status: Status | None = None
        self._enc: can.Message | None = None  # the last JOINT_ENCODERS frame, decoded only when asked for
        self._cond = threading.Condition()
        self._changed = threading.Event()
        self._pulse = 0
        self._estimator_ok_since: float | None = None
        self._sent_at = 0.0  # wall time of the last frame that carried a change
        self._commands = threading.Lock()  # one command at a time changes the panel
        self._n_status = 0
        # lockstep (a bench-clocked plant): also send every OPERATOR_CMD period of plant time, counted in
        # BENCH_SYNC steps, so a plant running faster than real time never sees the heartbeat go stale
        self._period_steps = max(1, round(self.period / cfg.cycle.dt))
        self._steps = 0
        self._sync_id = default_contract().info["BENCH_SYNC"].frame_id
        self._enc_id = default_contract().info["JOINT_ENCODERS"].frame_id
        self._enc_msg = default_contract().by_name["JOINT_ENCODERS"]
        self._enc_e2e = Profile2(self._enc_msg)

    # -- the bus loop -------------------------------------------------------------------------------------
    def run(self) -> None:
        next_tx = time.monotonic()
        while self.running:
            msg = self.bus.recv(timeout=max(0.0, min(next_tx - time.monotonic(), 0.002)))
            if msg is not None:
                if msg.arbitration_id == self._sync_id:
                    self._steps += 1
                else:
                    self._rx(msg)
            now = time.monotonic()
            if now >= next_tx or self._changed.is_set() or self._steps >= self._period_steps:
                changed = self._changed.is_set()
                self._changed.clear()
                self._tx(changed)
                self._steps = 0
                next_tx = next_tx + self.period if now - next_tx < self.period else now + self.period
        self.panel.enable, self.panel.move_id = False, 0
        self._tx(True)  # the last word: ENABLE low, so a stopped console leaves the controller READY

    def _tx(self, changed: bool) -> None:
        with self._cond:
            values = self.panel.frame()
            estop = self.panel.estop
            if self._pulse:
                self._pulse -= 1
                self.panel.fault_reset = self._pulse > 0
        try:
            self.bus.send(self.codec.encode("ESTOP", {"ESTOP_ACTIVE": float(estop)}))
            self.bus.send(self.codec.encode("OPERATOR_CMD", values))
        except can.CanError as exc:
            self._say(f"console: send failed: {exc}")
        if changed:
            with self._cond:
                self._sent_at = time.monotonic()

    def _rx(self, msg: can.Message) -> None:
        if msg.arbitration_id == self._enc_id:
            self._enc = msg  # 1 kHz: kept raw (the console only shows the pose and checks moves from it)
            return
        item = self.codec.decode(msg)
        if not isinstance(item, Frame):
            return
        now = time.monotonic()
        if item.name != "CTRL_STATUS":
            return
        with self._cond:
            s = Status.of(item.values, now, self._n_status)
            self._n_status += 1
            prev, self.status = self.status, s
            if s.estimator == "OK":
                self._estimator_ok_since = self._estimator_ok_since or now
            else:
                self._estimator_ok_since = None
            if prev is not None and prev.state == "ENABLED" and s.state != "ENABLED" and self.panel.enable:
                self.panel.enable = False  # left ENABLED on its own: the switch drops too
                self._changed.set()
            self._cond.notify_all()
        if prev is None or (prev.state, prev.faults) != (s.state, s.faults):
            faults = f", faults {', '.join(s.faults)}" if s.faults else ""
            self._say(f"controller: {s.state} ({s.law}/{s.sensing}, estimator {s.estimator}{faults})")

    def _say(self, line: str) -> None:
        if self.out is not None:
            print(line, file=self.out, flush=True)

    # -- helpers for the commands ---------------------------------------------------------------------------
    def _set(self, **panel: Any) -> tuple[float, int]:
        """Change the panel; the frame goes out at once. Returns (wall time, statuses seen) at the change."""
        with self._cond:
            for k, v in panel.items():
                setattr(self.panel, k, v)
            mark = (time.monotonic(), self._n_status)
        self._changed.set()
        return mark

    def wait(self, pred: Callable[[Status], bool], timeout: float, after: float = 0.0) -> Status | None:
        """The first status received after `after` (wall) for which `pred` holds, or None at the deadline."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                s = self.status
                if s is not None and s.wall > after and pred(s):
                    return s
                left = deadline - time.monotonic()
                if left <= 0 or not self.running:
                    return None
                self._cond.wait(left)

    def _decided(
        self, mark: tuple[float, int], want: Callable[[Status], bool], timeout: float
    ) -> Status | None:
        """Wait for `want` in a status after our changed frame (`mark` from `_set`); None once the controller
        has had time to act (DECIDED_STATUSES and DECIDED_S) without showing it (refused), or at the deadline."""
        t, n = mark

        def decided(s: Status) -> bool:
            return want(s) or (s.seq - n >= DECIDED_STATUSES and s.wall > max(t, self._sent_at) + DECIDED_S)

        s = self.wait(decided, timeout, t)
        return s if s is not None and want(s) else None

    def present(self, wait: float = 0.0) -> Status | str:
        """The controller's latest status if it is fresh (waiting up to `wait` s for one: a loaded host can
        pause a lockstep run for a second), else why there is none."""
        s = self.wait(lambda s: True, wait, time.monotonic() - FRESH_S) if wait > 0 else self.status
        s = s or self.status
        if s is None:
            return (
                f"no CTRL_STATUS from a controller on {self.bus_name} yet (is hil-controller running there?)"
            )
        age = time.monotonic() - s.wall
        if age > FRESH_S + wait:
            return f"no CTRL_STATUS from the controller on {self.bus_name} for {age:.1f} s (stopped?)"
        return s

    def _why_not_enabled(self, s: Status) -> str:
        if s.state == "FAULT":
            return f"the controller faulted: {', '.join(s.faults) or 'no flag'}"
        if self.panel.sensing == "LIMITED" and s.estimator != "OK":
            return f"estimator {s.estimator} (LIMITED sensing needs it OK)"
        return (f"the controller stayed {s.state}: it refused the enable (its journal says why: stale inputs, "
                "estimator not converged, ...)")  # fmt: skip

    # -- commands -------------------------------------------------------------------------------------------
    def handle(self, req: dict[str, Any]) -> dict[str, Any]:
        cmd = str(req.get("cmd", ""))
        if cmd == "status":
            self.present(float(req.get("timeout", 5.0)))
            return self.status_reply()
        fn = getattr(self, f"cmd_{cmd}", None)
        if fn is None:
            return {"accepted": False, "reason": f"unknown command {cmd!r}"}
        with self._commands:
            ok, why = fn(req)
        self._say(f"operator: {cmd} -> {'accepted' if ok else 'refused'}: {why}")
        return {"accepted": ok, "reason": why} | self.status_reply(brief=True)

    def cmd_enable(self, req: dict[str, Any]) -> Reply:
        law, sensing = str(req.get("law") or self.panel.law), str(req.get("sensing") or self.panel.sensing)
        timeout = float(req.get("timeout", 5.0))
        if law not in LAWS or sensing not in SENSINGS:
            return False, f"law {law!r} / sensing {sensing!r}: one of {LAWS} / {SENSINGS}"
        s = self.present(float(req.get("timeout", 5.0)))
        if isinstance(s, str):
            return False, s
        if self.panel.estop or s.state == "ESTOP":
            return False, "e-stop active: `hil operator release` first"
        if s.state == "FAULT":
            return False, f"latched faults {', '.join(s.faults)}: `hil operator reset` first"
        if s.state == "ENABLED":
            return False, f"already ENABLED ({s.law}/{s.sensing})"
        self._set(law=law, sensing=sensing)
        if sensing == "LIMITED" and not self._estimator_settled(timeout):
            return (
                False,
                f"estimator {self.present_estimator()} for {timeout:g} s: LIMITED sensing needs it OK",
            )
        mark = self._set(enable=True)
        done = self._decided(mark, lambda s: s.state == "ENABLED", timeout)
        if done is None:
            self._set(enable=False)  # released, so the next enable is a fresh edge
            last = self.status
            return False, self._why_not_enabled(last) if last is not None else "no status"
        return True, f"ENABLED ({done.law}/{done.sensing})"

    def _estimator_settled(self, timeout: float) -> bool:
        """Wait until the estimator has been OK for the controller's `enable_after` (with its statuses)."""
        need = self.cfg.estimator.enable_after + 0.05

        def settled(s: Status) -> bool:
            t0 = self._estimator_ok_since
            return t0 is not None and s.wall - t0 >= need

        return self.wait(settled, timeout) is not None

    def present_estimator(self) -> str:
        return self.status.estimator if self.status is not None else "unknown"

    def cmd_disable(self, req: dict[str, Any]) -> Reply:
        s = self.present(float(req.get("timeout", 5.0)))
        if isinstance(s, str):
            return False, s
        if s.state != "ENABLED":
            return False, f"state {s.state}: nothing to disable"
        mark = self._set(enable=False, move_id=0)
        done = self._decided(mark, lambda s: s.state != "ENABLED", float(req.get("timeout", 2.0)))
        return (True, f"{done.state} (valves neutral)") if done else (False, "the controller stayed ENABLED")

    def cmd_reset(self, req: dict[str, Any]) -> Reply:
        s = self.present(float(req.get("timeout", 5.0)))
        if isinstance(s, str):
            return False, s
        if s.state != "FAULT":
            return False, f"state {s.state}: no latched faults to reset"
        with self._cond:
            self.panel.enable, self.panel.fault_reset, self._pulse = False, True, PULSE_FRAMES
            mark = (time.monotonic(), self._n_status)
        self._changed.set()
        done = self._decided(mark, lambda s: s.state != "FAULT", float(req.get("timeout", 2.0)))
        if done is None:
            still = self.status.faults if self.status is not None else ()
            return False, f"still FAULT ({', '.join(still)}): a cause is not gone (stale input, e-stop, ...)"
        return True, f"{done.state} (faults cleared)"

    def cmd_estop(self, req: dict[str, Any]) -> Reply:
        mark = self._set(estop=True, enable=False, move_id=0)
        done = self.wait(lambda s: s.state == "ESTOP", float(req.get("timeout", 1.0)), mark[0])
        if done is None:
            return True, "e-stop held at the console; no controller confirmed ESTOP (is one on the bus?)"
        return True, "ESTOP (valves neutral; the valve unit closed its load-holding valves on its own)"

    def cmd_release(self, req: dict[str, Any]) -> Reply:
        if not self.panel.estop:
            return False, "the e-stop is not pressed at this console"
        mark = self._set(estop=False, enable=False)
        done = self._decided(mark, lambda s: s.state != "ESTOP", float(req.get("timeout", 2.0)))
        return (
            (True, f"{done.state} (e-stop released)") if done else (False, "the controller stayed in ESTOP")
        )

    def cmd_move(self, req: dict[str, Any]) -> Reply:
        move = resolve_move(self.cfg, [str(x) for x in req.get("target", [])], req.get("duration"))
        if isinstance(move, str):
            return False, move
        s = self.present(float(req.get("timeout", 5.0)))
        if isinstance(s, str):
            return False, s
        if s.state != "ENABLED":
            return False, f"state {s.state}: moves need ENABLED (`hil operator enable` first)"
        if s.move_active:
            return False, f"move {s.move_id} is still running"
        if (why := self._infeasible(move, s.law)) is not None:
            return False, why
        mark = self._set(move_id=move.id)
        started = self._decided(mark, lambda s: s.move_id == move.id and s.move_active, 2.0)
        self._set(move_id=0)
        what = f"move {move.id} ({move.name}) to {list(move.target)} m in {move.duration:g} s"
        if started is None:
            last = self.status
            why = (
                f"it is {last.state}"
                if last is not None and last.state != "ENABLED"
                else "its journal says why"
            )
            return False, f"the controller did not start {what}: {why}"
        if not req.get("wait"):
            return True, f"started {what}"
        # lockstep on a loaded host runs well below real time: a generous deadline, in wall time
        deadline = 60.0 + 50.0 * move.duration
        done = self.wait(lambda s: not s.move_active or s.state != "ENABLED", deadline, started.wall)
        if done is None or done.state != "ENABLED":
            return False, f"{what} did not finish: controller {done.state if done else 'silent'}"
        return True, f"finished {what}; {self._ee_text()}"

    @property
    def q(self) -> np.ndarray | None:
        """The joints of the last JOINT_ENCODERS frame (its CRC checked; for display and the move check)."""
        msg = self._enc
        if msg is None:
            return None
        data = bytes(msg.data)
        if len(data) != self._enc_msg.length or not self._enc_e2e.check(data):
            return None
        v = self._enc_msg.decode(data, decode_choices=False)
        assert isinstance(v, dict)
        return np.array([float(cast(float, v[k])) for k in ("Q1", "Q2", "Q3")])

    def _infeasible(self, move: MoveConfig, law: str) -> str | None:
        """The controller's own check from where the arm is (the encoders), so the refusal has its reason."""
        from controller.feasibility import InfeasibleError

        q = self.q
        if q is None:
            return None  # no encoders seen: the controller decides alone
        try:
            self.feas.move(self.feas.ee_rel(q), move.target, move.duration, move.profile, q, law,
                           f"move {move.id} ({move.name})")  # fmt: skip
        except InfeasibleError as exc:
            return str(exc)
        return None

    def _ee_text(self) -> str:
        q = self.q
        if q is None:
            return "pose unknown (no JOINT_ENCODERS seen)"
        ee = np.round(self.feas.ee_rel(q), 4).tolist()
        return f"end-effector at {ee} m from the shoulder in the vehicle frame (encoders; the vehicle tilts under it)"

    def status_reply(self, brief: bool = False) -> dict[str, Any]:
        s = self.status
        out: dict[str, Any] = {
            "status": None if s is None else asdict(s) | {"age_s": time.monotonic() - s.wall}
        }
        out["panel"] = asdict(self.panel)
        if not brief:
            q = self.q
            out["q"] = None if q is None else q.tolist()
            out["ee_from_shoulder"] = None if q is None else self.feas.ee_rel(q).tolist()
            out["bus"] = self.bus_name
            why = self.present()
            out["accepted"] = not isinstance(why, str)
            out["reason"] = why if isinstance(why, str) else ""
        return out
