"""The operator interface: a Zenoh queryable `<prefix>/<vehicle>/controller/goal` that takes goals and
enable/disable, and the client side the tools use.

Request (query payload, JSON, exactly one of target / move / enable):
    {"target": [x, y, z], "duration": 1.5, "profile": "one_minus_cos"}   m from the shoulder, s
    {"move": "paper"}  or  {"move": 1}                                    a configured move
    {"enable": true}   or  {"enable": false}
Reply: {"accepted": bool, "reason": str, "move_id": int, "t": s | null} (encoding mobman.verdict.v1); a
malformed request gets a `reply_err` with the same shape.

Why a channel and a thread of our own: the request waits for the control loop to apply it (the verdict
depends on the state the next cycle sees), and waiting in a Zenoh callback would hold one of Zenoh's
threads. Queries queue in a bounded FifoChannel; this thread takes them one by one, submits each (to the
sidecar's proxy of the daemon's GoalInbox, hil.telemetry.sidecar, or to a GoalInbox in the same process,
controller.goals) and replies once the loop has decided. Who may call it at all is
the access control's business (config/zenoh-acl.json5), not this code's.
"""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Callable
from typing import Annotated, Any, Literal, Protocol

import zenoh
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from controller.goals import Goal, Ticket, Verdict, rejected
from hil.telemetry.keys import Keys
from hil.telemetry.schema import JSON_ENCODINGS
from hil.telemetry.session import release

log = logging.getLogger("hil-controller.operator")
LOOP_TIMEOUT = 1.0  # s (wall) the loop has to take a request before it is rejected
CHANNEL = 16  # queries waiting for this thread


class Submits(Protocol):
    """Where requests go: controller.goals.GoalInbox, or the sidecar's proxy of the daemon's."""

    def submit(self, goal: Goal) -> Ticket: ...


class GoalRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")

    target: tuple[float, float, float] | None = None
    move: str | int | None = None
    enable: bool | None = None
    duration: Annotated[float, Field(gt=0.05, le=600.0)] = 2.0
    profile: Literal["one_minus_cos", "half_sine"] = "one_minus_cos"

    @model_validator(mode="after")
    def _one(self) -> GoalRequest:
        given = [k for k in ("target", "move", "enable") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(f"give exactly one of target, move, enable (got {given or 'none'})")
        return self

    def goal(self) -> Goal:
        if self.target is not None:
            return Goal("target", target=self.target, duration=self.duration, profile=self.profile)
        if self.move is not None:
            return Goal("move", move=self.move)
        return Goal("enable" if self.enable else "disable")


def parse_request(payload: bytes) -> Goal | str:
    """The goal a payload asks for, or why it is malformed."""
    try:
        return GoalRequest.model_validate_json(payload).goal()
    except ValidationError as exc:
        return "; ".join(f"{'.'.join(map(str, e['loc'])) or 'request'}: {e['msg']}" for e in exc.errors())


class OperatorServer:
    """Serves the goal queryable on its own thread (see the module docstring)."""

    def __init__(
        self, session: zenoh.Session, keys: Keys, goals: Submits, cycling: Callable[[], bool]
    ) -> None:
        self.keys, self.goals, self.cycling = keys, goals, cycling
        self._q = session.declare_queryable(keys.goal, zenoh.handlers.FifoChannel(CHANNEL), complete=True)
        self._thread = threading.Thread(target=self._serve, name="operator", daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        try:
            for query in self._q:
                with query:  # leaving it finalises the query: the querier need not wait for its timeout
                    try:
                        self._handle(query)
                    except zenoh.ZError as exc:  # the querier went away before the reply
                        log.warning("goal reply failed: %s", exc)
        except Exception as exc:  # the channel closes when the queryable is undeclared
            log.debug("operator thread ends: %s", exc)

    def _handle(self, query: zenoh.Query) -> None:
        body = query.payload.to_bytes() if query.payload is not None else b""
        goal = parse_request(body)
        if isinstance(goal, str):
            log.info("goal request malformed: %s", goal)
            query.reply_err(json.dumps(rejected(f"malformed request: {goal}").as_dict()),
                            encoding=JSON_ENCODINGS["verdict"])  # fmt: skip
            return
        verdict = self.decide(goal)
        log.info(
            "operator %s: %s (%s)", goal.kind, "accepted" if verdict.accepted else "rejected", verdict.reason
        )
        query.reply(self.keys.goal, json.dumps(verdict.as_dict()), encoding=JSON_ENCODINGS["verdict"])

    def decide(self, goal: Goal) -> Verdict:
        if not self.cycling():
            return rejected(
                "the controller is not cycling (lockstep: no BENCH_SYNC yet; real time: no encoders)"
            )
        v = self.goals.submit(goal).wait(LOOP_TIMEOUT)
        return (
            v if v is not None else rejected(f"no control cycle took the request within {LOOP_TIMEOUT:g} s")
        )

    def close(self) -> None:
        release(self._q)
        self._thread.join(timeout=2.0)


# -- the client side ---------------------------------------------------------------------------------
def send_request(
    session: zenoh.Session, keys: Keys, body: dict[str, Any], timeout: float = 5.0
) -> dict[str, Any]:
    """Send one request and return the verdict; no reply (no controller, or the access control refused the
    query) is a rejection too, with that reason."""
    replies = session.get(keys.goal, payload=json.dumps(body), timeout=timeout,
                          consolidation=zenoh.ConsolidationMode.NONE)  # fmt: skip
    for reply in replies:
        sample = reply.ok
        data = sample.payload.to_bytes() if sample is not None else reply.err.payload.to_bytes()  # type: ignore[union-attr]
        try:
            out: dict[str, Any] = json.loads(data)
        except ValueError:
            out = {"accepted": False, "reason": data.decode(errors="replace")}
        return out
    # which of the two: a controller that answers its status but not the goal is refusing this identity
    up = any(r.ok is not None for r in session.get(keys.status, timeout=min(timeout, 2.0)))
    why = ("the controller is up (its status answers): access control refused this identity the goal "
           "queryable" if up else "no controller answered")  # fmt: skip
    return {"accepted": False, "reason": f"no reply on {keys.goal}: {why}", "move_id": 0, "t": None}
