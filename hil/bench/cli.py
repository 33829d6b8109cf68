"""`hil bench ...`: run scenarios, the paper's suite, and log replay."""

from __future__ import annotations

import argparse
import sys
import time
from importlib import resources
from pathlib import Path

from hil.config.base import ConfigError, load_toml
from hil.config.scenario import ScenarioConfig


def scenario_dir() -> Path:
    return Path(str(resources.files("hil") / "scenarios"))


def load_scenario(path: str | Path) -> ScenarioConfig:
    p = Path(path)
    if not p.exists():
        shipped = scenario_dir() / "paper" / p.name
        shipped = shipped if shipped.exists() else scenario_dir() / p.name
        if shipped.exists():
            p = shipped
    return load_toml(ScenarioConfig, p)


def _results_dir(base: str | None, name: str) -> Path:
    if base:
        return Path(base)
    return Path("results") / f"{time.strftime('%Y%m%d-%H%M%S')}-{name}"


def cmd_run(args: argparse.Namespace) -> int:
    """Exit 0 PASS, 1 FAIL / FAULT / REFUSED, 2 a bad or infeasible scenario (nothing started), 3 ERROR."""
    from hil.bench.verdict import EXIT_PASS, report_lines
    from hil.preflight import check_scenario

    scn = load_scenario(args.scenario)
    if not args.no_check:
        check_scenario(scn, str(args.scenario))
    out = _results_dir(args.out, scn.name)
    if args.inprocess:
        return _run_inprocess(scn, out, plots=not args.no_plots)
    from hil.bench.run import run_scenario

    r = run_scenario(scn, out, bus=args.bus, progress=not args.quiet, plots=not args.no_plots)
    for line in report_lines(r, f"results in {out}, bus {r.info.get('bus', args.bus)}"):
        print(line)
    return r.rc if r.rc != EXIT_PASS or r.passed else 1


def _run_inprocess(scn: ScenarioConfig, out: Path, plots: bool) -> int:
    """Both cores in this process, joined through their codecs without a bus: for tuning gains and filters
    in seconds. Same metrics and verdict as the two-process lockstep run (tests/bench/test_bench_process.py),
    the same files in `out` but the CAN log (there is no bus)."""
    from hil.bench.inprocess import run_scenario_inprocess
    from hil.bench.verdict import EXIT_INFRA, RunResult, report_lines, write_metrics

    try:
        run = run_scenario_inprocess(scn, out, write=True, plots=plots)
    except ValueError as exc:  # a pose the cores cannot build (`--no-check`): an ERROR with its reason
        from hil.bench.verdict import Outcome

        r = RunResult(
            scn.name,
            out,
            EXIT_INFRA,
            False,
            [f"{type(exc).__name__}: {exc}"],
            outcome=Outcome("ERROR", str(exc)),
        )
        write_metrics(r, scn)
        print("\n".join(report_lines(r, f"in process, results in {out}")))
        return EXIT_INFRA
    assert run.result is not None
    print("\n".join(report_lines(run.result, f"in process, results in {out}")))
    return 0 if run.passed else 1


def cmd_paper(args: argparse.Namespace) -> int:
    from hil.bench.paper import run_paper

    return run_paper(Path(args.out), jobs=args.jobs, bus=args.bus, plots=not args.no_plots)


def cmd_replay(args: argparse.Namespace) -> int:
    from hil.bench.replay import replay_run

    rep = replay_run(Path(args.run), args.engine)
    print(rep.summary())
    return 0 if rep.exact else 1


def cmd_list(_: argparse.Namespace) -> int:
    for p in sorted(scenario_dir().rglob("*.toml")):
        scn = load_toml(ScenarioConfig, p)
        print(f"{p.relative_to(scenario_dir())}: {scn.name} — {scn.description}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    b = sub.add_parser("bench", help="the HIL bench: scenarios, the paper's suite, log replay")
    bs = b.add_subparsers(dest="bench_command", required=True)
    r = bs.add_parser(
        "run",
        help="run one scenario (exit 0: PASS, 1: FAIL, FAULT or REFUSED, 2: bad or infeasible scenario, 3: ERROR)",
    )
    r.add_argument("scenario", help="scenario TOML (or the name of a shipped one, e.g. 3-jt-ideal.toml)")
    r.add_argument("--bus", help="bus spec (default: the scenario's; e.g. socketcan:vcan0)")
    r.add_argument("--out", help="results folder (default: results/<time>-<name>)")
    r.add_argument("--no-plots", action="store_true")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.add_argument(
        "--inprocess", action="store_true", help="both cores in this process, no bus (fast tuning)"
    )
    r.add_argument(
        "--no-check",
        action="store_true",
        help="skip the static checks of the start pose and the moves: run it anyway, to see the controller "
        "refuse or fault at run time",
    )
    r.set_defaults(fn=cmd_run)
    p = bs.add_parser("paper", help="the paper's suite: table and figures side by side with the paper")
    p.add_argument("--out", default="results/paper")
    p.add_argument("--jobs", type=int, default=2, help="scenarios run at once (each on its own bus)")
    p.add_argument("--bus", default=None, help="base bus spec; udp_multicast ports are offset per scenario")
    p.add_argument("--no-plots", action="store_true")
    p.set_defaults(fn=cmd_paper)
    rp = bs.add_parser("replay", help="replay a run's CAN log through a controller engine, compare commands")
    rp.add_argument("run", help="a results folder of `hil bench run` (with can.blf and controller.toml)")
    rp.add_argument("--engine", choices=("compiled", "python"), help="default: the run's (controller.toml)")
    rp.set_defaults(fn=cmd_replay)
    ls = bs.add_parser("list", help="the shipped scenarios")
    ls.set_defaults(fn=cmd_list)


__all__ = ["ConfigError", "register", "sys"]
