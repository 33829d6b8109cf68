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
