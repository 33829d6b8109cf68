"""The static checks run before anything starts (`hil config check`, `hil bench run`, `hil bench paper`,
`hil-controller --check`): the start pose, every target and every move the run will make, against the
controller's limits, by the bound of controller.feasibility. A problem is a ConfigError: one line, exit 2.

What each kind of file can say:
* a scenario: long enough to measure the move's steady state; the plant's start pose (its own model's inverse kinematics from `ik_seed`, as hil-plant
  places the arm) inside the controller's joint limits less `joint_margin`; every configured target within
  reach from it; the moves the run makes ([move] and the scripted operator's move_ids), in their order and
  at their times, each from where the line is when it starts;
* a controller configuration: every target within reach, and every move from the reference start pose
  (hil-plant's default) and from every other move's target (a move may follow any other);
* a plant configuration: its start pose reachable and inside its model's limits less the controller's
  default `joint_margin`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hil.config.base import ConfigError
from hil.config.controller import ControllerConfig, LimitsConfig
from hil.config.plant import PlantConfig
from hil.config.scenario import ScenarioConfig
from hil.model.model import MobileManipulator
from hil.trajectory import Line, Profile

SETTLE_WINDOW_S = 0.3  # the steady state is the mean over the run's last 0.3 s (hil.bench.metrics.compute)


@dataclass(frozen=True)
class PlannedMove:
    t: float  # s, when the operator starts it
    id: int
    name: str
    target: tuple[float, float, float]
    duration: float
    profile: Profile


def start_pose(
    plant: PlantConfig, source: str, mm: MobileManipulator | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(q_m0, end-effector from the shoulder) where hil-plant puts the arm, or a ConfigError (`mm`: the
    plant's model when the caller has built it already)."""
    from controller.feasibility import InfeasibleError, fmt_vec

    mm = mm if mm is not None else MobileManipulator(plant.model)
    ini = plant.initial
    if ini.q_m is not None:
        q = np.array(ini.q_m, dtype=float)
        return q, mm.r_e_V(q) - mm.shoulder_V()
    assert ini.ee_from_shoulder is not None
    rel = np.array(ini.ee_from_shoulder, dtype=float)
    dist, reach = float(np.linalg.norm(rel)), mm.reach()
    what = f"{source}: [plant.initial] ee_from_shoulder {fmt_vec(rel)}"
    if dist > reach:
        raise ConfigError(f"{what} is {dist:.3f} m from the shoulder, beyond the arm's reach of {reach:.3f} m: "
                          "an unreachable start pose")  # fmt: skip
    try:
        return mm.ik(mm.shoulder_V() + rel, np.array(ini.ik_seed)), rel
    except (ValueError, InfeasibleError):
        raise ConfigError(f"{what} has no inverse-kinematics solution from ik_seed {fmt_vec(ini.ik_seed)}: "
                          "an unreachable start pose") from None  # fmt: skip


def planned_moves(scn: ScenarioConfig, source: str) -> list[PlannedMove]:
    """The moves the run starts, in time order: [move] and the scripted operator's move_id events."""
    by_id = {m.id: m for m in scn.controller.moves}
    starts: list[tuple[float, int, str]] = []
    if scn.move is not None:
        starts.append((scn.move.at, scn.move.id, "[move]"))
    events = scn.plant.operator.events if scn.plant.operator is not None else ()
    for i, e in enumerate(events):
        if e.move_id:
            starts.append((e.t, e.move_id, f"[plant.operator] events[{i}]"))
    out = []
    for t, mid, where in sorted(starts):
        m = by_id.get(mid)
        if m is None:
            raise ConfigError(f"{source}: {where} move_id {mid} is not in the controller's moves "
                              f"({', '.join(f'{x.id}:{x.name}' for x in scn.controller.moves)})")  # fmt: skip
        out.append(PlannedMove(t, m.id, m.name, m.target, m.duration, m.profile))
    return out


def check_scenario(scn: ScenarioConfig, source: str) -> None:
    """Everything a scenario's run will ask of the arm, before it starts (module docstring)."""
    from controller.feasibility import Feasibility, InfeasibleError

    q, rel = start_pose(scn.plant, source)
    if scn.move is not None and not any(e.kind == "kill_plant" for e in scn.events):
        end = scn.move.at + scn.move_duration() + SETTLE_WINDOW_S
        if end + scn.plant.dt > scn.duration + 1e-9:  # the last step is at duration - dt
            raise ConfigError(f"{source}: key 'duration': {scn.duration:g} s ends before [move] at {scn.move.at:g} s "
                              f"+ its {scn.move_duration():g} s + {SETTLE_WINDOW_S:g} s to measure the steady state "
                              f"= {end:g} s")  # fmt: skip
    feas = Feasibility(scn.controller)
    try:
        feas.pose(q, f"the start pose ([plant.initial], joints {np.round(q, 3).tolist()})",
                  "the controller faults JOINT_LIMIT on its first enabled cycle")  # fmt: skip
        for m in scn.controller.moves:
            feas.joints_at(m.target, q, f"move {m.id} ({m.name}): its target")
        line: Line | None = None
        q_now, law = q, scn.enable.law
        for pm in planned_moves(scn, source):
            start = rel if line is None else line.at(pm.t)[0]
            if line is not None and not line.done(pm.t):
                q_now = feas.joints_at(start, q_now, f"move {pm.id} ({pm.name}): its start")
            feas.move(start, pm.target, pm.duration, pm.profile, q_now, law, f"move {pm.id} ({pm.name})")
            q_now = feas.joints_at(pm.target, q_now, f"move {pm.id} ({pm.name}): its target")
            line = Line(np.asarray(start), np.asarray(pm.target, dtype=float), pm.t, pm.duration, pm.profile)
    except InfeasibleError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def check_controller(cfg: ControllerConfig, source: str, law: str = "JT") -> None:
    """Every target within reach; every move from the reference start pose and from each other target."""
    from controller.feasibility import Feasibility, InfeasibleError

    q0, rel0 = start_pose(PlantConfig(model=cfg.model), source)
    feas = Feasibility(cfg)
    starts = [("the reference start pose", np.asarray(rel0), q0)]
    try:
        for m in cfg.moves:
            q = feas.joints_at(m.target, q0, f"move {m.id} ({m.name}): its target")
            starts.append((f"move {m.id}'s target", np.asarray(m.target, dtype=float), q))
        for m in cfg.moves:
            for what, rel, q in starts:
                if not np.allclose(rel, m.target):
                    feas.move(
                        rel, m.target, m.duration, m.profile, q, law, f"move {m.id} ({m.name}) from {what}"
                    )
    except InfeasibleError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def controller_warnings(cfg: ControllerConfig) -> list[str]:
    """What is allowed but unwise in a controller configuration, one line each (the daemon logs them at start,
    `--check` and `hil config check` print them): the joint observer's bandwidth above what each law's gains
    tolerate from one encoder count (controller.joint_observer.bandwidth_limit_hz; the PD's gains as designed
    at the reference start pose)."""
    from controller.joint_observer import bandwidth_limit_hz
    from controller.laws import pd_gains

    bw, dt = cfg.actuators.observer_bandwidth_hz, cfg.cycle.dt
    mm = MobileManipulator(cfg.model)
    q0, _ = start_pose(PlantConfig(model=cfg.model), "the controller configuration", mm)
    limits = [("JT", bandwidth_limit_hz(cfg.jt.kp, cfg.jt.kd, dt))]
    try:
        pd = pd_gains(mm, cfg.pd, cfg.actuators, q0)
        limits.append(("joint PD", bandwidth_limit_hz(pd.kp, pd.kd, dt)))
    except ValueError:  # a PD bandwidth the valve lags do not allow: the engine refuses it with its reason
        pass
    out = []
    for law, limit in limits:
        if bw > limit:
            out.append(f"[actuators] observer_bandwidth_hz = {bw:g} Hz is above the {limit:.1f} Hz the {law} "
                       "gains tolerate (one encoder count's velocity kick through K_d beyond K_p's own step): "
                       "expect the valves to chatter while the arm holds (docs/controller.md, 'Joint observer "
                       "bandwidth')")  # fmt: skip
    return out


def check_plant(cfg: PlantConfig, source: str) -> None:
    """The start pose reachable and inside the plant model's limits less the default joint_margin."""
    from controller.feasibility import Feasibility, InfeasibleError

    q, _ = start_pose(cfg, source)
    margin = LimitsConfig().joint_margin
    try:
        Feasibility(ControllerConfig(model=cfg.model)).pose(
            q, f"the start pose ([initial], joints {np.round(q, 3).tolist()})",
            f"a controller with the default joint_margin ({margin:g} rad) faults JOINT_LIMIT when enabled")  # fmt: skip
    except InfeasibleError as exc:
        raise ConfigError(f"{source}: {exc}") from None
