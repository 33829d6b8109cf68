"""The README's examples are real: its scenario validates, its bench commands name shipped scenarios."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

from hil.bench.cli import load_scenario, scenario_dir
from hil.config.scenario import ScenarioConfig

README = Path(__file__).resolve().parents[2] / "README.md"


def test_the_readme_scenario_example_is_a_valid_scenario() -> None:
    blocks = re.findall(r"```toml\n(.*?)```", README.read_text(), flags=re.S)
    scenario = [b for b in blocks if b.lstrip().startswith("name =")]
    assert scenario
    cfg = ScenarioConfig.model_validate(tomllib.loads(scenario[0]))
    assert cfg.enable.sensing == "LIMITED"
    assert cfg.controller.model.payload_mass == 0.0


def test_the_readme_bench_commands_name_shipped_scenarios() -> None:
    named = set(re.findall(r"hil bench run (\S+\.toml)", README.read_text()))
    assert named
    shipped = {p.name for p in scenario_dir().rglob("*.toml")}
    assert named <= shipped
    for n in named:
        load_scenario(n)


def _recipe() -> list[str]:
    text = README.read_text()
    section = text.split("## Run the daemon and the emulator yourself", 1)[1].split("\n## ", 1)[0]
    block = re.findall(r"```sh\n(.*?)```", section, flags=re.S)[0]
    return [ln.split("#", 1)[0].strip() for ln in block.splitlines() if ln.split("#", 1)[0].strip()]


def test_the_readme_standalone_recipe_is_made_of_real_commands_and_files() -> None:
    """Each command of "Run the daemon and the emulator yourself" parses with its program's own parser and
    every file it names is shipped (tests/console/test_operator_e2e.py runs the recipe's processes)."""
    import shlex

    from hil.cli import build_parser
    from hil.config.base import load_toml
    from hil.config.controller import ControllerConfig
    from hil.config.plant import PlantConfig
    from plant_emulator import process

    lines = _recipe()
    assert lines[0] == ". .venv/bin/activate"
    programs = {"hil": build_parser(), "hil-plant": process.build_parser()}
    seen = set()
    for ln in lines[1:]:
        argv = shlex.split(ln)
        seen.add(" ".join(argv[:2]))
        if argv[0] == "hil-controller":
            assert argv[1:3] == ["--config", "config/standalone/controller.toml"]
        else:
            programs[argv[0]].parse_args(argv[1:])
        for i, a in enumerate(argv):
            if a == "--config":
                model = PlantConfig if argv[0] == "hil-plant" else ControllerConfig
                load_toml(model, README.parent / argv[i + 1])
    assert {"hil keys", "hil-plant run", "hil operator"} <= seen
