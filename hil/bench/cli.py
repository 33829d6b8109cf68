"""`hil bench ...`: run scenarios, the paper's suite, sweeps over many variations, and log replay."""

from __future__ import annotations

import argparse
import json
import os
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


def _launch(args: argparse.Namespace) -> None:
    """--launch reaches every run of this command (and its threads) through the launcher's variable; the
    fork server starts importing while this process imports the bench."""
    from hil.bench import launch

    if args.launch:
        os.environ[launch.ENV] = args.launch
    if not getattr(args, "inprocess", False):
        launch.warm()


def _launch_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--launch", choices=("fork", "exec"), default=None,
                   help="how the controller and plant processes start: forked from a preloaded server (default, "
                   "saves their ~1 s of imports each), or as the `python -m` commands a deployment runs")  # fmt: skip


def cmd_run(args: argparse.Namespace) -> int:
    """Exit 0 PASS, 1 FAIL / FAULT / REFUSED, 2 a bad or infeasible scenario (nothing started), 3 ERROR."""
    from hil.bench.verdict import EXIT_PASS, report_lines
    from hil.preflight import check_scenario

    scn = load_scenario(args.scenario)
    if not args.no_check:
        check_scenario(scn, str(args.scenario))
    if args.bus_edge:
        from hil.bench.run import with_bus_edge

        scn = with_bus_edge(scn, args.bus_edge)
    _launch(args)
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
    _launch(args)
    from hil.bench.paper import run_paper

    return run_paper(Path(args.out), jobs=args.jobs, bus=args.bus, plots=not args.no_plots)


def cmd_replay(args: argparse.Namespace) -> int:
    from hil.bench.replay import replay_run

    rep = replay_run(Path(args.run), args.engine)
    print(rep.summary())
    return 0 if rep.exact else 1


def cmd_sweep(args: argparse.Namespace) -> int:
    """Exit 0: the sweep ran (its pass rate is in summary.md), 2: a bad sweep file or arguments (nothing ran)."""
    from hil.bench import sweep_report as rep
    from hil.bench import sweep_run as sr
    from hil.bench.sweep import load_sweep

    if args.engine == "dask" and not args.scheduler:
        raise ConfigError("--engine dask needs --scheduler ADDRESS (e.g. tcp://10.0.0.5:8786)")
    if args.scheduler and args.engine != "dask":
        raise ConfigError("--scheduler is for --engine dask")
    if args.resume and not args.out:
        raise ConfigError("--resume needs the --out of the sweep to continue")
    sweep = load_sweep(args.sweep, args.samples)
    command = f"hil bench sweep {args.sweep}"
    if args.only is not None:
        return _sweep_only(sweep, args.only, args.out)
    out = _results_dir(args.out, f"sweep-{sweep.cfg.sweep.name}")
    done = sr.read_journal(out)
    if done and not args.resume:
        raise ConfigError(f"{out} already holds {len(done)} samples of a sweep: --resume to continue it, "
                          "or another --out")  # fmt: skip
    stamp = sweep.fingerprint()
    fp = out / "sweep.json"
    if args.resume and fp.exists() and json.loads(fp.read_text()).get("fingerprint") != stamp:
        raise ConfigError(f"{out} holds the samples of another sweep (its file or base scenario changed): "
                          "--resume continues only the same sweep")  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    fp.write_text(json.dumps({"fingerprint": stamp, "sweep": str(sweep.path)}))
    indices = [i for i in range(sweep.samples) if i not in done]
    todo, values = [], {}
    for task, v in sr.tasks(sweep, indices):
        todo.append(task)
        values[task[0]] = v
    workers = args.workers or os.cpu_count() or 1
    from tqdm import tqdm

    bar = tqdm(total=len(todo), unit="sample", desc=sweep.cfg.sweep.name, disable=args.quiet, smoothing=0.1)
    rows = {i: r for i, r in done.items() if i < sweep.samples}
    t0 = time.monotonic()
    with (out / sr.JOURNAL).open("a") as journal:

        def on_row(r: dict[str, object]) -> None:
            i = int(r["index"])  # type: ignore[call-overload]
            row = {"index": i, **values[i], **{k: v for k, v in r.items() if k != "index"}}
            rows[i] = row
            journal.write(sr.row_json(row) + "\n")
            journal.flush()
            bar.update(1)
            bar.set_postfix_str(f"{sum(x['verdict'] == 'PASS' for x in rows.values())}/{len(rows)} pass")

        if args.engine == "dask":
            sr.run_dask(todo, args.scheduler, on_row)
        else:
            sr.run_local(todo, workers, on_row)
    bar.close()
    wall = time.monotonic() - t0
    table = [rep.normalise(rows[i]) for i in sorted(rows)]
    info = {"engine": args.engine if args.engine == "local" else f"dask at {args.scheduler}",
            "workers": workers if args.engine == "local" else "the cluster's", "ran": len(todo),
            "wall_s": wall, "rate": len(todo) / wall if wall > 0 else 0.0, "resumed": len(done)}  # fmt: skip
    rep.write_table(table, sweep, out)
    if not args.no_plots:
        rep.figures(table, sweep, out)
    lim = rep.limits(sweep)
    rep.emit_scenarios(sweep, [r["index"] for r in rep.worst(table, lim)], out)
    (out / "summary.md").write_text(rep.summary(table, sweep, out, command, info))
    k = sum(r["verdict"] == "PASS" for r in table)
    lo, hi = rep.wilson(k, len(table))
    print(f"{sweep.cfg.sweep.name}: {k}/{len(table)} pass ({100 * k / max(len(table), 1):.1f} %, 95 % "
          f"{100 * lo:.1f}-{100 * hi:.1f} %), {len(todo)} samples in {wall:.1f} s = {info['rate']:.2f} "
          f"samples/s; results in {out}")  # fmt: skip
    return 0


def _sweep_only(sweep: object, index: int, base: str | None) -> int:
    """One sample alone, in this process as the sweep ran it: its verdict, and its scenario as a TOML."""
    from hil.bench import sweep_report as rep
    from hil.bench.sweep import Sweep
    from hil.bench.sweep_run import METRICS, run_sample

    assert isinstance(sweep, Sweep)
    s = sweep.sample(index)
    out = Path(base) if base else Path("results") / f"sweep-{sweep.cfg.sweep.name}-only"
    (path,) = rep.emit_scenarios(sweep, [index], out)
    r = run_sample(index, sweep.scenario(s).model_dump(mode="json"))
    print(f"{sweep.cfg.sweep.name} sample {index}: {r['verdict']} {r.get('reason') or ''}".rstrip())
    print("  " + ", ".join(f"{k} = {v!r}" for k, v in s.values.items()))
    print("  " + " | ".join(f"{m} {r[m]:.4g}" for m in METRICS))
    print(f"  scenario: {path} (hil bench run {path})")
    return 0 if r["verdict"] == "PASS" else 1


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
    r.add_argument(
        "--bus-edge",
        choices=("compiled", "python"),
        help="how both nodes and the tap open a udp_multicast bus: the compiled edge (hil.udp_edge, the "
        "default) or python-can's own bus (the reference); the same datagrams either way",
    )
    _launch_option(r)
    r.set_defaults(fn=cmd_run)
    p = bs.add_parser("paper", help="the paper's suite: table and figures side by side with the paper")
    p.add_argument("--out", default="results/paper")
    p.add_argument("--jobs", type=int, default=2, help="scenarios run at once (each on its own bus)")
    p.add_argument("--bus", default=None, help="base bus spec; udp_multicast ports are offset per scenario")
    p.add_argument("--no-plots", action="store_true")
    _launch_option(p)
    p.set_defaults(fn=cmd_paper)
    rp = bs.add_parser("replay", help="replay a run's CAN log through a controller engine, compare commands")
    rp.add_argument("run", help="a results folder of `hil bench run` (with can.blf and controller.toml)")
    rp.add_argument("--engine", choices=("compiled", "python"), help="default: the run's (controller.toml)")
    rp.set_defaults(fn=cmd_replay)
    sw = bs.add_parser("sweep", help="one scenario over a spread of model errors, noise, poses: a pass rate",
                       description="Run a sweep file's samples (each a deterministic lockstep run in one "
                       "process) and write samples.parquet/.csv, summary.md and the figures to --out.")  # fmt: skip
    sw.add_argument("sweep", help="sweep TOML (or the name of a shipped one, e.g. model-errors.toml)")
    sw.add_argument("--out", help="results folder (default: results/<time>-sweep-<name>)")
    sw.add_argument("--workers", type=int, default=0, help="local processes (default: one per CPU)")
    sw.add_argument("--samples", type=int, help="override the file's sample count (a quick look)")
    sw.add_argument("--engine", choices=("local", "dask"), default="local",
                    help="local: a process pool; dask: a distributed cluster (--scheduler)")  # fmt: skip
    sw.add_argument("--scheduler", help="the Dask scheduler's address, e.g. tcp://10.0.0.5:8786")
    sw.add_argument("--resume", action="store_true", help="run only the samples not yet in --out")
    sw.add_argument("--only", type=int, metavar="INDEX", help="run sample INDEX alone and report it")
    sw.add_argument("--no-plots", action="store_true")
    sw.add_argument("--quiet", action="store_true", help="no progress bar")
    sw.set_defaults(fn=cmd_sweep)
    ls = bs.add_parser("list", help="the shipped scenarios")
    ls.set_defaults(fn=cmd_list)


__all__ = ["ConfigError", "register", "sys"]
