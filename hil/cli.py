"""The `hil` command: bus contract tools, key provisioning, config checks, the bench, telemetry tools, the
operator console."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from hil.config.base import ConfigError, ConfigModel, exit_on_config_error, load_toml

CONFIG_KINDS = ("plant", "controller", "scenario")


def _config_model(kind: str) -> type:
    if kind == "plant":
        from hil.config.plant import PlantConfig

        return PlantConfig
    if kind == "controller":
        from hil.config.controller import ControllerConfig

        return ControllerConfig
    from hil.config.scenario import ScenarioConfig

    return ScenarioConfig


def cmd_busload(args: argparse.Namespace) -> int:
    from hil.busload import DEPLOYABLE_LIMIT, format_table, schedule, totals
    from hil.contract import Contract

    rows = schedule(Contract(args.dbc), bitrate=args.bitrate, loop_hz=args.loop_hz)
    print(format_table(rows, bitrate=args.bitrate))
    return 0 if totals(rows)[0] <= DEPLOYABLE_LIMIT else 1


def cmd_keys_generate(args: argparse.Namespace) -> int:
    from hil.contract import default_contract
    from hil.secoc import generate_keys

    names = [n for n, i in default_contract().info.items() if i.secured]
    path = generate_keys(args.file, names)
    print(f"wrote {len(names)} keys ({', '.join(names)}) to {path} (mode 600)")
    return 0


def cmd_config_check(args: argparse.Namespace) -> int:
    from hil import preflight
    from hil.config.controller import ControllerConfig
    from hil.config.plant import PlantConfig
    from hil.config.scenario import ScenarioConfig

    cfg: ConfigModel = load_toml(_config_model(args.kind), args.file)
    src = str(args.file)
    if isinstance(cfg, ScenarioConfig):
        preflight.check_scenario(cfg, src)
        what = "start pose, targets and moves feasible"
    elif isinstance(cfg, ControllerConfig):
        preflight.check_controller(cfg, src)
        what = "targets and moves feasible"
        for w in preflight.controller_warnings(cfg):
            print(f"warning: {w}", file=sys.stderr)
    else:
        assert isinstance(cfg, PlantConfig)
        preflight.check_plant(cfg, src)
        what = "start pose feasible"
    print(f"{args.file}: valid {args.kind} configuration; {what}")
    if args.show:
        print(cfg.model_dump_json(indent=2))
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hil", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    b = sub.add_parser("busload", help="worst-case bus load of the DBC schedule, per message and in total")
    b.add_argument("--dbc", default=None, help="DBC file (default: the shipped contract)")
    b.add_argument("--bitrate", type=float, default=1e6)
    b.add_argument("--loop-hz", type=float, default=1000.0, help="control loop rate of the 1 ms messages")
    b.set_defaults(fn=cmd_busload)

    k = sub.add_parser("keys", help="SecOC key provisioning")
    ksub = k.add_subparsers(dest="keys_command", required=True)
    kg = ksub.add_parser("generate", help="write fresh random keys for every secured message (mode 600)")
    kg.add_argument("file")
    kg.set_defaults(fn=cmd_keys_generate)

    c = sub.add_parser("config", help="configuration files")
    csub = c.add_subparsers(dest="config_command", required=True)
    cc = csub.add_parser(
        "check",
        help="validate a configuration file and what it asks of the arm: start pose, targets, moves "
        "(exit 2 with one line if invalid)",
    )
    cc.add_argument("kind", choices=CONFIG_KINDS)
    cc.add_argument("file")
    cc.add_argument("--show", action="store_true", help="print the full configuration with defaults")
    cc.set_defaults(fn=cmd_config_check)

    for register in _extensions():
        register(sub)
    return p


def _extensions() -> list[Callable[[argparse._SubParsersAction], None]]:  # type: ignore[type-arg]
    """Subcommands that live with their subsystem (bench, telemetry), registered if importable."""
    out: list[Callable[[argparse._SubParsersAction], None]] = []  # type: ignore[type-arg]
    try:
        from hil.bench.cli import register as bench

        out.append(bench)
    except ImportError:
        pass
    try:
        from hil.telemetry.cli import register as telemetry

        out.append(telemetry)
    except ImportError:
        pass
    from hil.operator.cli import register as operator

    out.append(operator)
    return out


@exit_on_config_error
def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        rc: int = args.fn(args)
    except ConfigError:
        raise
    except KeyboardInterrupt:
        return 130
    return rc


if __name__ == "__main__":
    sys.exit(main())
