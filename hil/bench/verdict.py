"""How a bench run is judged and reported: one class per run, with its reason, the same for the two-process
bench and the in-process harness.

    PASS                 every expectation of the scenario holds
    FAIL <first miss>    the run did what it was asked and missed an expectation (e.g. the 20 mm spec)
    FAULT <flags> at t   the controller latched faults the scenario did not expect (TRACKING_ERROR, ...)
    REFUSED <reason>     the controller never started the scenario's move: its enable or the move itself
                         was refused, with the controller's own reason
    ERROR <reason>       the bench could not run or finish it (a process died, no ground truth, ...)

Why classes: "controller ended FAULT" said nothing of why, and a move that never ran was judged as if it
had (a "1217 mm error" against a line the arm was never sent along). A FAULT or REFUSED run's metrics are
kept in metrics.json, labelled (`metrics_judged: false` and `metrics_note`), and no spec line is made of
them. The reasons come from the controller's record (controller.npz: states, latched faults, moves, and the
refusals it journals), so they are the controller's own, not the bench's guess.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hil.bench.metrics import Metrics, Reference
from hil.config.plant import PlantConfig
from hil.config.scenario import ScenarioConfig

Array = NDArray[np.float64]
STATES = ("INIT", "READY", "ENABLED", "FAULT", "ESTOP")
EXIT_PASS, EXIT_FAIL, EXIT_CONFIG, EXIT_INFRA = 0, 1, 2, 3
CLASSES = ("PASS", "FAIL", "FAULT", "REFUSED", "ERROR")


@dataclass(frozen=True)
class Outcome:
    kind: str  # one of CLASSES
    reason: str = ""

    def __str__(self) -> str:
        return f"{self.kind} {self.reason}".rstrip()


@dataclass
class RunResult:
    name: str
    out: Path
    rc: int
    passed: bool
    failures: list[str] = field(default_factory=list)
    metrics: Metrics | None = None
    info: dict[str, Any] = field(default_factory=dict)
    outcome: Outcome | None = None  # None: derived from passed / rc (outcome_of)
    metrics_note: str = ""  # why the metrics are not judged ("" when they are)


def outcome_of(r: RunResult) -> Outcome:
    if r.outcome is not None:
        return r.outcome
    if r.passed:
        return Outcome("PASS")
    lines = [ln.strip() for ln in r.failures[0].splitlines() if ln.strip()] if r.failures else []
    # an infrastructure failure is a headline and a log tail: the tail's last line is usually the cause
    first = f"{lines[0]} {lines[-1]}" if len(lines) > 1 else (lines[0] if lines else "")
    return Outcome("ERROR" if r.rc == EXIT_INFRA else "FAIL", first)


@dataclass
class ControllerRecord:
    """The controller's record of a run (controller.npz, or the in-process harness's CycleLog columns)."""

    cols: dict[str, Array]
    refusals: list[tuple[float, str]]  # (t, text) each time the controller's refusal text changed

    @classmethod
    def load(cls, path: Path) -> ControllerRecord | None:
        if not path.exists():
            return None
        with np.load(path) as z:
            cols = {k: z[k] for k in z.files if k not in ("refused_t", "refused")}
            texts = [str(x) for x in z["refused"]] if "refused" in z.files else []
            ts = [float(x) for x in z["refused_t"]] if "refused_t" in z.files else []
        return cls(cols, list(zip(ts, texts, strict=True)))

    def __len__(self) -> int:
        return len(self.cols.get("t", ()))

    @property
    def final_state(self) -> str | None:
        return STATES[int(self.cols["state"][-1])] if len(self) else None

    @property
    def rejected(self) -> int:
        return int(self.cols["rejected"][-1]) if len(self) and "rejected" in self.cols else 0

    def first_fault(self) -> tuple[float, str] | None:
        """(t, latched flag names) of the first cycle in FAULT."""
        from controller.safety import Fault

        if not len(self):
            return None
        idx = np.flatnonzero(self.cols["state"] == STATES.index("FAULT"))
        if not len(idx):
            return None
        i = int(idx[0])
        names = [f.name for f in Fault if int(self.cols["faults"][i]) & f and f.name]
        return float(self.cols["t"][i]), ", ".join(names) or "no flag"

    def move_ran(self, move_id: int) -> bool:
        c = self.cols
        return bool(len(self) and np.any((c["move_id"] == move_id) & (c["move_active"] > 0.5)))

    def state_at(self, t: float) -> str | None:
        if not len(self):
            return None
        i = min(int(np.searchsorted(self.cols["t"], t - 1e-9)), len(self) - 1)
        return STATES[int(self.cols["state"][i])]

    def refusal_until(self, t: float) -> tuple[float, str] | None:
        """The refusal the controller stood by at time t (None: none, or cleared by a later enable)."""
        said = [(ts, x) for ts, x in self.refusals if ts <= t + 1e-9]
        return said[-1] if said and said[-1][1] else None


def expects_fault(scn: ScenarioConfig) -> bool:
    e = scn.expect
    return e.final_state == "FAULT" or bool(e.faults_latched)


def classify(scn: ScenarioConfig, rec: ControllerRecord | None) -> tuple[Outcome, str] | None:
    """(FAULT or REFUSED outcome, note on the metrics) when the run is not a move to be judged, else None."""
    if rec is None or not len(rec):
        return None
    fault = rec.first_fault()
    unexpected = fault is not None and not expects_fault(scn)
    if scn.move is not None and not rec.move_ran(scn.move.id) and scn.expect.final_state == "ENABLED":
        at = scn.move.at
        if fault is not None and fault[0] <= at + 1e-9:
            return (Outcome("FAULT", f"{fault[1]} at t={fault[0]:.3f} s, before the move at {at:g} s"),
                    "the controller faulted before the move: the arm never moved along the line")  # fmt: skip
        said = rec.refusal_until(at + 0.1)
        why = (said[1] if said else
               f"the controller was {rec.state_at(at)} at the move (t={at:g} s) and did not start move {scn.move.id}")  # fmt: skip
        return Outcome("REFUSED", why), "a refused run: the move never started, so no error is a move's"
    if unexpected:
        assert fault is not None
        return (Outcome("FAULT", f"{fault[1]} at t={fault[0]:.3f} s"),
                f"a faulted run: valves neutral from t={fault[0]:.3f} s, the errors after it are not tracking")  # fmt: skip
    return None


def judge(scn: ScenarioConfig, m: Metrics | None, final_state: str | None, rejected: int) -> list[str]:
    """The scenario's [expect] against the run's metrics, final state and rejected frames."""
    e = scn.expect
    fails: list[str] = []
    if m is not None:
        if e.max_error_mm and m.max_error_mm >= e.max_error_mm:
            fails.append(f"max error {m.max_error_mm:.2f} mm >= {e.max_error_mm:g} mm")
        if e.steady_state_mm and m.steady_state_mm >= e.steady_state_mm:
            fails.append(f"steady-state error {m.steady_state_mm:.2f} mm >= {e.steady_state_mm:g} mm")
        if e.settling_s and (m.settling_s >= e.settling_s or not m.settled):
            fails.append(f"settling {m.settling_s:.3f} s >= {e.settling_s:g} s" + ("" if m.settled else " (never settled)"))  # fmt: skip
        if e.max_error_mm_min and m.max_error_mm < e.max_error_mm_min:
            fails.append(f"max error {m.max_error_mm:.2f} mm < {e.max_error_mm_min:g} mm (expected to fail the spec)")  # fmt: skip
    if e.final_state is not None and final_state != e.final_state:
        fails.append(f"controller ended {final_state}, expected {e.final_state}")
    if e.max_rejected is not False and rejected > e.max_rejected:
        fails.append(f"controller rejected {rejected} frames (allowed {e.max_rejected})")
    return fails


def reference(scn: ScenarioConfig, plant: PlantConfig, shoulder_V: Array) -> Reference | None:
    """The nominal line the run is measured against (vehicle at its reference pose = inertial frame)."""
    if scn.move is None:
        return None
    move = next(m for m in scn.controller.moves if m.id == scn.move.id)
    start = plant.initial.ee_from_shoulder
    if start is None:
        raise ValueError("the bench measures moves from [plant.initial] ee_from_shoulder; q_m starts are not supported")  # fmt: skip
    return Reference(shoulder_V + np.array(start), shoulder_V + np.array(move.target), scn.move.at, move.duration,
                     move.profile)  # fmt: skip


def write_metrics(res: RunResult, scn: ScenarioConfig) -> None:
    """metrics.json: the verdict, its reason, the metrics (labelled when not judged) and the run's counts."""
    o = outcome_of(res)
    doc = {
        "scenario": scn.name,
        "description": scn.description,
        "verdict": o.kind,
        "reason": o.reason,
        "passed": res.passed,
        "failures": res.failures,
        "metrics": res.metrics.as_dict() if res.metrics else None,
        "metrics_judged": res.metrics is not None and not res.metrics_note,
        "metrics_note": res.metrics_note,
        "expect": scn.expect.model_dump(),
        "paper": scn.paper,
        "info": res.info,
    }
    (res.out / "metrics.json").write_text(json.dumps(doc, indent=2))


def report_lines(res: RunResult, where: str = "") -> list[str]:
    """The console report: `name: CLASS reason  (where)`, the metrics line (peak roll included), failures."""
    o = outcome_of(res)
    lines = [f"{res.name}: {o}" + (f"  ({where})" if where else "")]
    m = res.metrics
    if m is not None:
        peaks = (f"peak heave {m.peak_heave_mm:.2f} mm, pitch {m.peak_pitch_mrad:.2f} mrad, "
                 f"roll {m.peak_roll_mrad:.2f} mrad")  # fmt: skip
        errors = (f"max error {m.max_error_mm:.2f} mm | steady state {m.steady_state_mm:.2f} mm | "
                  f"settling {m.settling_s:.3f} s | ")  # fmt: skip
        if not res.metrics_note:
            lines.append(f"  {errors}{peaks}")
        else:  # a refused run moved nothing: its "errors" are to a line the arm was never sent along
            lines.append(f"  not judged ({res.metrics_note}): {'' if o.kind == 'REFUSED' else errors}{peaks}")
    lines += [f"  - {f}" for f in res.failures if f not in (str(o), o.reason)]
    return lines
