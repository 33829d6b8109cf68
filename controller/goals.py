"""Operator requests from outside the bus (the Zenoh operator interface): end-effector goals, named moves,
enable and disable, and the thread-safe inbox that carries them into the control loop.

Why an inbox: the Zenoh thread that receives a request must never touch the controller core. It submits a
`Ticket`; the daemon drains the inbox between cycles, in the loop thread, and applies each request at the
start of the next cycle (`request_goal` / `request_enable` of the engine, controller.engine); the verdict goes
back through the ticket. A full inbox or a loop that does not cycle rejects at once instead of queueing without bound.

The rules, each in one place here:
* a goal (target or named move) needs state ENABLED and no move running; its target must lie within the
  arm's reach from the shoulder (`MobileManipulator.reach`), have an inverse-kinematics solution, and keep the
  joints `limits.joint_margin` inside their limits; and the line there from the setpoint must be feasible
  for the joints' rate and torque limits with the configured gains (controller.feasibility: the same check
  as `hil config check`, here from where the arm is). A move on the bus (OPERATOR_CMD.MOVE_ID) is held to
  the same rules (`check_move`);
* enable needs state READY (no latched faults, no e-stop) and the console's ENABLE held: the console stays
  the dead-man switch, a remote enable only replaces its rising edge. The usual enable blockers apply (stale
  inputs, estimator not converged); the verdict is known after the cycle, so it is settled then;
* disable is always accepted when ENABLED (the safe direction) and moves the controller to READY; the
  console's ENABLE must then be released and pressed again, or a remote enable sent, to re-enable.
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from controller.feasibility import Feasibility, InfeasibleError
from controller.safety import Fault, State
from hil.trajectory import Line, Profile

if TYPE_CHECKING:
    from controller.core import ControllerCore
    from controller.record import CycleRecord
    from hil.config.controller import ControllerConfig

Kind = Literal["target", "move", "enable", "disable"]
INBOX_SIZE = 8  # requests waiting for the next cycle; more than a person can send between two cycles


@dataclass(frozen=True)
class Goal:
    """One operator request. `target`: m, relative to the shoulder joint, vehicle frame at its reference
    pose (as the configured moves' targets); `move`: the name or id of a configured move."""

    kind: Kind
    target: tuple[float, float, float] | None = None
    move: str | int | None = None
    duration: float = 2.0  # s, target goals only
    profile: Profile = "one_minus_cos"


@dataclass(frozen=True)
class Verdict:
    accepted: bool
    reason: str = ""
    move_id: int = 0
    t: float | None = None  # controller time of the cycle that applied the request

    def as_dict(self) -> dict[str, object]:
        return {"accepted": self.accepted, "reason": self.reason, "move_id": self.move_id, "t": self.t}


def rejected(reason: str) -> Verdict:
    return Verdict(False, reason)


class GoalTarget(Protocol):
    """What the rules below need of a controller: both engines (controller.engine) and the reference core."""

    cfg: ControllerConfig

    @property
    def state(self) -> State: ...
    @property
    def latched(self) -> Fault: ...
    @property
    def console_enable(self) -> bool: ...
    @property
    def shoulder_V(self) -> NDArray[np.float64]: ...
    def goal_blocker(self, now: float) -> str | None: ...
    def move_blocker(self, target_V: NDArray[np.float64], duration: float, profile: Profile,
                     now: float) -> str | None: ...  # fmt: skip
    def start_line(self, target_V: NDArray[np.float64], now: float, duration: float, profile: Profile,
                   move_id: int) -> None: ...  # fmt: skip
    def remote_disable(self) -> None: ...
    def remote_enable_edge(self) -> None: ...


# -- validation (pure: the core's state in, a verdict out) ----------------------------------------------
def check_goal_state(core: ControllerCore, now: float) -> str | None:
    """None if the state machine allows a new goal now, else why not."""
    state = core.safety.state
    if state != State.ENABLED:
        return f"state {state.name}: goals need ENABLED"
    if core.line is not None and not core.line.done(now):
        return f"move {core.move_id} is still running (ends at t={core.line.t_end:.3f} s)"
    return None


def check_target(core: ControllerCore, target_V: np.ndarray) -> str | None:
    """None if `target_V` (vehicle frame) is in the workspace, else why not."""
    mm = core.mm
    dist = float(np.linalg.norm(target_V - core.shoulder_V))
    if not np.all(np.isfinite(target_V)):
        return "target is not finite"
    if dist > mm.reach():
        return f"target {dist:.3f} m from the shoulder, beyond the arm's reach of {mm.reach():.3f} m"
    try:
        q_goal = mm.ik(target_V, core.q)
    except ValueError:
        return "target has no inverse-kinematics solution from the current pose"
    margin = core.cfg.limits.joint_margin
    if np.any(q_goal < mm.lower + margin) or np.any(q_goal > mm.upper - margin):
        return f"target needs joints {np.round(q_goal, 3).tolist()} rad, outside the joint limits"
    return None


def start_line(core: ControllerCore, target_V: np.ndarray, now: float, duration: float, profile: Profile,
               move_id: int) -> None:  # fmt: skip
    """A new line from where the current one is now to `target_V`."""
    assert core.line is not None  # ENABLED always has a line (a hold at least)
    start, _, _ = core.line.at(now)
    core.line = Line(start, target_V, now, duration, profile)
    core.move_id = move_id


def check_move(
    core: ControllerCore, target_V: np.ndarray, duration: float, profile: Profile, now: float
) -> str | None:
    """None if the line from the setpoint now to `target_V` (vehicle frame) is in the workspace and
    feasible (controller.feasibility), else why not. About 7 ms (Python), once per request, in the cycle that
    receives it (docs/controller.md, "What the loop must not do")."""
    if (why := check_target(core, target_V)) is not None:
        return why
    if core.line is None:
        return None
    if core.feasibility is None:
        core.feasibility = Feasibility(core.cfg)
    start, _, _ = core.line.at(now)  # JT: inertial frame, within the vehicle's deflection of its own frame
    try:
        core.feasibility.move(start - core.shoulder_V, target_V - core.shoulder_V, duration, profile, core.q,
                              core.law.name, "the line")  # fmt: skip
    except InfeasibleError as exc:
        return str(exc)
    return None


def apply_goal(core: GoalTarget, goal: Goal, now: float) -> Verdict:
    """Start the move a target or named-move goal asks for, or say why not. Loop thread only."""
    if (why := core.goal_blocker(now)) is not None:
        return rejected(why)
    move_id, duration, profile = 0, goal.duration, goal.profile
    if goal.kind == "move":
        move = next((m for m in core.cfg.moves if goal.move in (m.id, m.name)), None)
        if move is None:
            names = ", ".join(f"{m.id}:{m.name}" for m in core.cfg.moves)
            return rejected(f"move {goal.move!r} is not configured (configured: {names})")
        rel, move_id, duration, profile = np.array(move.target), move.id, move.duration, move.profile
    else:
        assert goal.target is not None
        rel = np.array(goal.target, dtype=float)
    target_V = core.shoulder_V + rel
    if (why := core.move_blocker(target_V, duration, profile, now)) is not None:
        return rejected(why)
    core.start_line(target_V, now, duration, profile, move_id)
    return Verdict(True, f"moving to {np.round(rel, 4).tolist()} m from the shoulder in {duration:g} s",
                   move_id, now)  # fmt: skip


def apply_enable(core: GoalTarget, on: bool, now: float) -> Verdict | None:
    """Pre-check an enable or disable; None = passed on to the state machine, settled after the cycle."""
    state = core.state
    if not on:
        if state != State.ENABLED:
            return rejected(f"state {state.name}: nothing to disable")
        core.remote_disable()
        return None
    if state == State.ENABLED:
        return rejected("already ENABLED")
    if state == State.FAULT:
        return rejected(f"state FAULT, latched {core.latched!r}: reset on the console first")
    if state != State.READY:
        return rejected(f"state {state.name}: enable needs READY")
    if not core.console_enable:
        return rejected("the console's ENABLE is not held (it stays the dead-man switch)")
    core.remote_enable_edge()
    return None


def settle_enable(on: bool, rec: CycleRecord) -> Verdict:
    """The verdict of an enable/disable from the state the cycle ended in."""
    state = State(rec.state)
    if on:
        if state == State.ENABLED:
            return Verdict(True, "ENABLED", t=rec.t)
        return Verdict(False, rec.refused or f"enable refused: state {state.name}", t=rec.t)
    if state != State.ENABLED:
        return Verdict(True, state.name, t=rec.t)
    return Verdict(False, "still ENABLED", t=rec.t)


class Requestable(Protocol):
    """What the inbox needs of the loop's controller (both engines, controller.engine)."""

    @property
    def record(self) -> CycleRecord: ...
    def request_goal(self, goal: Goal, now: float) -> Verdict: ...
    def request_enable(self, on: bool, now: float) -> Verdict | None: ...


# -- the hand-off between the Zenoh thread and the loop -------------------------------------------------
@dataclass
class Ticket:
    """A submitted request; the loop resolves it, the submitter waits for it (or gives up)."""

    goal: Goal
    verdict: Verdict | None = None
    _done: threading.Event = field(default_factory=threading.Event)
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _cancelled: bool = False

    def resolve(self, verdict: Verdict) -> bool:
        with self._lock:
            if self._cancelled or self.verdict is not None:
                return False
            self.verdict = verdict
        self._done.set()
        return True

    def wait(self, timeout: float) -> Verdict | None:
        """The verdict, or None if the loop did not take the request in time (it then never will)."""
        if self._done.wait(timeout):
            return self.verdict
        with self._lock:
            if self.verdict is None:
                self._cancelled = True
            return self.verdict

    @property
    def cancelled(self) -> bool:
        with self._lock:
            return self._cancelled


class GoalInbox:
    """Bounded, thread-safe queue of tickets: `submit` from any thread, `apply`/`settle` from the loop."""

    def __init__(self, size: int = INBOX_SIZE) -> None:
        self._q: deque[Ticket] = deque()
        self._size = size
        self._lock = threading.Lock()
        self._pending: list[Ticket] = []  # enable/disable, settled after the cycle

    def submit(self, goal: Goal) -> Ticket:
        t = Ticket(goal)
        with self._lock:
            full = len(self._q) >= self._size
            if not full:
                self._q.append(t)
        if full:
            t.resolve(rejected("busy: too many requests waiting for the next cycle"))
        return t

    def apply(self, core: Requestable, now: float) -> None:
        """At the start of a cycle: apply every waiting request to the core (loop thread)."""
        if not self._q:  # unlocked peek: the common case costs one len()
            return
        with self._lock:
            tickets, self._q = list(self._q), deque()
        for t in tickets:
            if t.cancelled:
                continue
            if t.goal.kind in ("enable", "disable"):
                on = t.goal.kind == "enable"
                v = core.request_enable(on, now)
                if v is None:
                    self._pending.append(t)
                else:
                    t.resolve(v)
            else:
                t.resolve(core.request_goal(t.goal, now))

    def settle(self, core: Requestable) -> None:
        """After the cycle: the verdicts of enable/disable requests the state machine has now decided."""
        if self._pending:
            rec = core.record
            for t in self._pending:
                t.resolve(settle_enable(t.goal.kind == "enable", rec))
            self._pending = []
