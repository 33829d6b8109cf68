"""A sweep file (TOML): one base scenario, what to vary over it, how many samples, and the seed.

    [sweep]
    name = "model-errors"
    scenario = "6-jt-limited-kalman.toml"   # a path (relative to this file) or a shipped scenario's name
    samples = 200                           # `hil bench sweep --samples N` overrides it
    seed = 14
    map = ["mass_scale", "payload_kg"]      # the pass/fail map's two axes (parameter names)

    [base]                                  # a scenario fragment set on every sample
    controller.model.payload_mass = 0.0

    [[param]]                               # one value per sample, set at every field listed
    name = "payload_kg"
    fields = ["plant.model.payload_mass"]   # dotted scenario paths; list items as moves[0].target[2]
    dist = "uniform"                        # uniform (low, high), normal (mean, std[, low, high]),
    low = 0.0                               # integers (low..high inclusive), choice (values),
    high = 25.0                             # grid (values, or low, high, n: every sample walks the grid)

Why it is checked before anything runs: a typo in the 150th sample's path would otherwise waste a sweep. The
file is validated as every configuration is (hil.config.base: one line, exit 2), then every parameter's
extreme values (and one drawn sample) are applied to the base scenario and validated by the scenario's own
schema, so an unknown field or a value the scenario refuses is named with the parameter that set it.

Samples are a function of (seed, index) alone: sample i draws its values from its own generator, and takes
grid point i mod (grid size), so `--samples`, `--only`, `--resume` and the engine never change a sample.
"""

from __future__ import annotations

import copy
import hashlib
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field, model_validator

from hil.config.base import ConfigError, ConfigModel, parse_config, read_toml
from hil.config.scenario import ScenarioConfig

Scalar = float | int | str | bool
Dist = Literal["uniform", "normal", "integers", "choice", "grid"]
_SEGMENT = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)$")


class ParamConfig(ConfigModel):
    """One varied quantity: its name in the table, the scenario fields it sets, its distribution."""

    name: Annotated[str, Field(pattern=r"^[A-Za-z_][A-Za-z0-9_]*$")]
    fields: Annotated[tuple[str, ...], Field(min_length=1)]
    dist: Dist
    low: float | None = None
    high: float | None = None
    mean: float | None = None
    std: float | None = None
    n: Annotated[int, Field(ge=1, le=100000)] | None = None
    values: tuple[Scalar, ...] | None = None

    @model_validator(mode="after")
    def _complete(self) -> ParamConfig:
        d, lo, hi = self.dist, self.low, self.high
        if d in ("uniform", "integers") or (d == "grid" and self.values is None):
            need = ("low", "high", "n") if d == "grid" else ("low", "high")
            missing = [k for k in need if getattr(self, k) is None]
            if missing:
                raise ValueError(f"{d} needs {', '.join(need)} (missing {', '.join(missing)})")
            assert lo is not None and hi is not None
            if (d == "uniform" and not lo < hi) or (d != "uniform" and lo > hi):
                raise ValueError(f"empty range: low = {lo:g}, high = {hi:g}")
            if d == "integers" and (lo != int(lo) or hi != int(hi)):
                raise ValueError("integers needs whole low and high")
        if d == "normal":
            if self.mean is None or self.std is None:
                raise ValueError("normal needs mean and std")
            if not self.std > 0.0:
                raise ValueError(f"normal needs std > 0, got {self.std:g}")
            if lo is not None and hi is not None and not lo < hi:
                raise ValueError(f"empty range: low = {lo:g}, high = {hi:g}")
        if d in ("choice", "grid") and self.values is not None and not self.values:
            raise ValueError(f"empty range: {d} with no values")
        if d == "choice" and self.values is None:
            raise ValueError("choice needs values")
        for f in self.fields:
            if not all(_SEGMENT.match(s) for s in f.split(".")):
                raise ValueError(f"field {f!r} is not a dotted scenario path (e.g. plant.sensors.seed)")
        return self

    @property
    def is_grid(self) -> bool:
        return self.dist == "grid"

    def grid(self) -> list[Scalar]:
        if self.values is not None:
            return list(self.values)
        assert self.low is not None and self.high is not None and self.n is not None
        return [float(x) for x in np.linspace(self.low, self.high, self.n)]

    def draw(self, rng: np.random.Generator) -> Scalar:
        if self.dist == "uniform":
            assert self.low is not None and self.high is not None
            return float(rng.uniform(self.low, self.high))
        if self.dist == "integers":
            assert self.low is not None and self.high is not None
            return int(rng.integers(int(self.low), int(self.high), endpoint=True))
        if self.dist == "normal":
            assert self.mean is not None and self.std is not None
            x = float(rng.normal(self.mean, self.std))
            return float(np.clip(x, self.low if self.low is not None else -np.inf,
                                 self.high if self.high is not None else np.inf))  # fmt: skip
        assert self.values is not None
        return self.values[int(rng.integers(len(self.values)))]

    def extremes(self) -> list[Scalar]:
        """The values that must all be valid scenario values (checked before any sample runs)."""
        if self.values is not None:
            return list(self.values)
        if self.dist == "integers":
            assert self.low is not None and self.high is not None
            return [int(self.low), int(self.high)]
        if self.dist == "normal":
            assert self.mean is not None and self.std is not None
            return [x for x in (self.low, self.high, self.mean) if x is not None]
        assert self.low is not None and self.high is not None
        return [self.low, self.high]


class SweepHeader(ConfigModel):
    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]+$")]
    description: str = ""
    scenario: str
    samples: Annotated[int, Field(ge=1, le=1_000_000)] | None = None  # None: the grid's size
    seed: int = 0
    map: tuple[str, str] | None = None  # the pass/fail map's axes (default: the first two parameters)


class SweepConfig(ConfigModel):
    sweep: SweepHeader
    base: dict[str, Any] = Field(default_factory=dict)
    param: tuple[ParamConfig, ...] = ()

    @model_validator(mode="after")
    def _consistent(self) -> SweepConfig:
        if not self.param:
            raise ValueError("no [[param]]: a sweep varies at least one scenario field")
        names = [p.name for p in self.param]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"parameter {dup[0]!r} is defined twice")
        for axis in self.sweep.map or ():
            if axis not in names:
                raise ValueError(f"map axis {axis!r} is not a parameter ({', '.join(names)})")
        if self.sweep.samples is None and any(not p.is_grid for p in self.param):
            raise ValueError("samples is required when a parameter is drawn at random")
        return self


@dataclass(frozen=True)
class Sample:
    index: int
    values: dict[str, Scalar]


@dataclass
class Sweep:
    """A validated sweep: its file, its spec and the base scenario every sample starts from."""

    path: Path
    cfg: SweepConfig
    base: dict[str, Any]  # the base scenario with [base] applied, every default filled in (JSON form)
    samples: int

    @property
    def params(self) -> tuple[ParamConfig, ...]:
        return self.cfg.param

    @property
    def axes(self) -> tuple[str, str] | None:
        if self.cfg.sweep.map is not None:
            return self.cfg.sweep.map
        names = [p.name for p in self.params if p.values is None or all(_is_number(v) for v in p.values)]
        return (names[0], names[1]) if len(names) >= 2 else None

    def fingerprint(self) -> str:
        """What makes the samples what they are (not their count): `--resume` continues only the same."""
        doc = {"cfg": self.cfg.model_dump(mode="json", exclude={"sweep": {"samples", "description"}}),
               "base": self.base}  # fmt: skip
        return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]

    def sample(self, index: int) -> Sample:
        """Sample `index`: its grid point (index mod grid size), then its own draws in parameter order."""
        values: dict[str, Scalar] = {}
        grids = [p for p in self.params if p.is_grid]
        if grids:
            # grid point index mod size, row-major (the last grid parameter fastest), as itertools.product
            rest = index
            for p in reversed(grids):
                g = p.grid()
                rest, k = divmod(rest, len(g))
                values[p.name] = g[k]
        rng = np.random.default_rng([self.cfg.sweep.seed, index])
        for p in self.params:
            if not p.is_grid:
                values[p.name] = p.draw(rng)
        return Sample(index, {p.name: values[p.name] for p in self.params})

    def scenario(self, s: Sample) -> ScenarioConfig:
        """The sample's scenario, named `<sweep>-<index>` (what `--only INDEX` and the emitted TOML run)."""
        data = copy.deepcopy(self.base)
        data["name"] = f"{self.cfg.sweep.name}-{s.index:04d}"
        for p in self.params:
            for f in p.fields:
                _set(data, f, s.values[p.name], f"{self.path}: [[param]] {p.name!r}")
        return parse_config(ScenarioConfig, data, f"{self.path}: sample {s.index}")

    def check(self) -> None:
        """Every parameter's extreme values on the base scenario, one at a time, and sample 0 whole: a
        ConfigError naming the parameter and the field (before any sample runs)."""
        for p in self.params:
            for v in p.extremes():
                data = copy.deepcopy(self.base)
                src = f"{self.path}: [[param]] {p.name!r} = {v!r}"
                for f in p.fields:
                    _set(data, f, v, src)
                parse_config(ScenarioConfig, data, src)
        self.scenario(self.sample(0))


def _is_number(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _set(data: dict[str, Any], path: str, value: Scalar, source: str) -> None:
    """Set `value` at the dotted `path` of the scenario's JSON form. A table the path names that does not
    exist is created, so the scenario's own schema reports an unknown key with its full path; a list index
    past the end is an error here."""
    node: Any = data
    segs = path.split(".")
    for i, seg in enumerate(segs):
        m = _SEGMENT.match(seg)
        assert m is not None
        key, idx = m.group(1), [int(x) for x in re.findall(r"\[(\d+)\]", m.group(2))]
        last = i == len(segs) - 1
        if not isinstance(node, dict):
            raise ConfigError(f"{source}: field {path!r}: {'.'.join(segs[:i])} is not a table")
        if not idx:
            if last:
                node[key] = value
            else:
                node = node.setdefault(key, {})
            continue
        node = node.get(key)
        for j, k in enumerate(idx):
            if not isinstance(node, list) or k >= len(node):
                have = len(node) if isinstance(node, list) else 0
                raise ConfigError(f"{source}: field {path!r}: index {k} out of range ({have} items)")
            if last and j == len(idx) - 1:
                node[k] = value
            else:
                node = node[k]


def _merge(into: dict[str, Any], frag: dict[str, Any]) -> None:
    for k, v in frag.items():
        if isinstance(v, dict) and isinstance(into.get(k), dict):
            _merge(into[k], v)
        else:
            into[k] = v


def resolve_scenario(name: str, sweep_path: Path) -> Path:
    """The base scenario: a path relative to the sweep file, as given, or a shipped scenario's name."""
    from hil.bench.cli import scenario_dir

    for p in (sweep_path.parent / name, Path(name)):
        if p.exists():
            return p
    for p in sorted(scenario_dir().rglob(Path(name).name)):
        return p
    raise ConfigError(
        f"{sweep_path}: [sweep] key 'scenario': no scenario {name!r} (neither a file nor shipped)"
    )


def load_sweep(path: str | Path, samples: int | None = None) -> Sweep:
    """Read, validate and check a sweep file; `samples` overrides its count. A ConfigError on any problem."""
    if samples is not None and samples < 1:
        raise ConfigError(f"--samples {samples}: at least one sample")
    p = Path(path)
    if not p.exists():
        shipped = sweep_dir() / p.name
        p = shipped if shipped.exists() else p
    cfg = parse_config(SweepConfig, read_toml(p), str(p))
    base_path = resolve_scenario(cfg.sweep.scenario, p)
    raw = read_toml(base_path)
    scn = parse_config(ScenarioConfig, raw, str(base_path))
    if scn.events:
        raise ConfigError(f"{p}: [sweep] scenario {cfg.sweep.scenario!r} has [[events]] (process kills): a "
                          "sweep runs every sample in one process, lockstep")  # fmt: skip
    data = scn.model_dump(mode="json")
    if (
        "bus" not in scn.model_fields_set
    ):  # so a sample's scenario on the two-process bench gets a bus of its own
        del data["bus"]
    data["security"] = False  # in process, no bus: nothing to authenticate
    data["clock"] = "lockstep"
    _merge(data, cfg.base)
    parse_config(ScenarioConfig, data, f"{p}: [base]")
    grid = int(np.prod([len(q.grid()) for q in cfg.param if q.is_grid]))
    sweep = Sweep(p, cfg, data, samples or cfg.sweep.samples or grid)
    sweep.check()
    return sweep


def sweep_dir() -> Path:
    from importlib import resources

    return Path(str(resources.files("hil") / "sweeps"))
