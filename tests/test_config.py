"""Bad configuration files: one line naming the file, the key and the problem; exit code 2; no traceback."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from hil.config.base import EXIT_CONFIG, ConfigError, ConfigModel, load_toml, parse_config
from hil.config.plant import PlantConfig
from hil.config.scenario import ScenarioConfig

# (file body, the key as printed, words of the problem)
MISTAKES: dict[str, tuple[str | bytes, str, str]] = {
    "missing key": (
        '[[faults]]\nkind = "dropout"\ntarget = "encoders"\nstart = 1.0\n',
        "[faults[0]] key 'duration'",
        "missing (required)",
    ),
    "missing key in a nested table": (
        "[model.robot.arm.upper_arm]\nlength = 1.0\n",
        "[model.robot.arm.upper_arm] key 'mass'",
        "missing (required)",
    ),
    "wrong type": ('dt = "fast"\n', "key 'dt'", "wrong type: 'fast'"),
    "wrong type in a table": ('[clock]\nduration = "long"\n', "[clock] key 'duration'", "wrong type: 'long'"),
    "out of range": ("dt = 0.5\n", "key 'dt'", "out of range: 0.5"),
    "out of range in a list": (
        "[hydraulics]\nlag = [0.007, -1.0, 0.007]\n",
        "[hydraulics] key 'lag[1]'",
        "out of range: -1.0",
    ),
    "unknown key": ('[clock]\nmdoe = "realtime"\n', "[clock] key 'mdoe'", "unknown key"),
    "unknown top-level key": ("dtt = 0.001\n", "key 'dtt'", "unknown key"),
    "not one of the choices": ('[clock]\nmode = "fast"\n', "[clock] key 'mode'", "'lockstep' or 'realtime'"),
    "inconsistent table": (
        '[[faults]]\nkind = "silence"\ntarget = "encoders"\nstart = 1.0\nduration = 1.0\n',
        "[faults[0]]",
        "silence applies to target 'bus'",
    ),
    "boolean for a number": ("dt = true\n", "key 'dt'", "expected a number, not a boolean"),
    "boolean in a table": ("[clock]\nduration = false\n", "[clock] key 'duration'", "not a boolean"),
    "invalid TOML": ("dt = \n", "not valid TOML", "line 1"),
    "not UTF-8": (b"dt = 0.001\n# \xff\xfe\n", "not valid TOML", "not UTF-8"),
}


def _write(tmp_path: Path, body: str | bytes) -> Path:
    p = tmp_path / "plant.toml"
    if isinstance(body, bytes):
        p.write_bytes(body)
    else:
        p.write_text(body)
    return p


def _check(path: Path, kind: str = "plant") -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "hil.cli", "config", "check", kind, str(path)],
        capture_output=True,
        text=True,
        timeout=120,
    )


def _assert_one_line(r: subprocess.CompletedProcess[str], *parts: str) -> str:
    assert r.returncode == EXIT_CONFIG == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr
    assert r.stdout == ""
    lines = r.stderr.splitlines()
    assert len(lines) == 1, r.stderr
    for part in parts:
        assert part in lines[0], (part, lines[0])
    return lines[0]


@pytest.mark.parametrize("kind", MISTAKES, ids=list(MISTAKES))
def test_config_check_reports_one_line(tmp_path: Path, kind: str) -> None:
    body, key, problem = MISTAKES[kind]
    path = _write(tmp_path, body)
    line = _assert_one_line(_check(path), str(path), key, problem)
    assert line.startswith(f"config error: {path}: ")


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nope.toml"
    _assert_one_line(_check(path), str(path), "file not found")


def test_directory_instead_of_file(tmp_path: Path) -> None:
    _assert_one_line(_check(tmp_path), str(tmp_path), "is a directory")


def test_unreadable_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Permission denied (simulated: the suite may run as root, who reads anything)."""
    path = _write(tmp_path, "dt = 0.001\n")

    def denied(self: Path, *args: object, **kwargs: object) -> object:
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(Path, "open", denied)
    with pytest.raises(ConfigError) as exc:
        load_toml(PlantConfig, path)
    assert str(exc.value) == f"{path}: cannot read: Permission denied"


def test_several_mistakes_name_the_first_and_count_the_rest(tmp_path: Path) -> None:
    path = _write(tmp_path, 'dt = 0.5\nlock_vehicle = "maybe"\n[clock]\nmdoe = 1\n')
    _assert_one_line(_check(path), str(path), "key 'dt'", "out of range", "(and 2 more)")


def test_valid_file_passes(tmp_path: Path) -> None:
    path = _write(tmp_path, 'dt = 0.002\nlock_vehicle = true\n[clock]\nmode = "realtime"\nduration = 3.0\n')
    r = _check(path)
    assert r.returncode == 0, r.stderr
    assert f"{path}: valid plant configuration" in r.stdout
    cfg = load_toml(PlantConfig, path)
    assert (cfg.dt, cfg.lock_vehicle, cfg.clock.mode, cfg.clock.duration) == (0.002, True, "realtime", 3.0)


def test_empty_file_is_the_defaults(tmp_path: Path) -> None:
    assert load_toml(PlantConfig, _write(tmp_path, "")) == PlantConfig()


# -- in process ------------------------------------------------------------------------------------------------
def test_parse_config_error_text() -> None:
    with pytest.raises(ConfigError) as exc:
        parse_config(PlantConfig, {"dt": 0.5}, "scenario.toml [plant]")
    assert str(exc.value) == (
        "scenario.toml [plant]: key 'dt': out of range: 0.5 (input should be less than or equal to 0.01)"
    )


def test_parse_config_nested_and_indexed() -> None:
    faults = [{"kind": "dropout", "target": "encoders", "start": 1.0, "duration": 1.0}, {"kind": "dropout"}]
    with pytest.raises(ConfigError) as exc:
        parse_config(PlantConfig, {"faults": faults}, "f.toml")
    assert str(exc.value) == "f.toml: [faults[1]] key 'target': missing (required) (and 2 more)"


def test_parse_config_unknown_key_text() -> None:
    with pytest.raises(ConfigError) as exc:
        parse_config(PlantConfig, {"sensors": {"encoders": {"rate": 10}}}, "f.toml")
    assert str(exc.value) == (
        "f.toml: [sensors.encoders] key 'rate': unknown key (not part of this configuration; check the spelling)"
    )


def test_parse_config_wrong_type_text() -> None:
    with pytest.raises(ConfigError) as exc:
        parse_config(PlantConfig, {"sensors": {"seed": "one"}}, "f.toml")
    msg = str(exc.value)
    assert msg.startswith("f.toml: [sensors] key 'seed': wrong type: 'one' (")
    assert "\n" not in msg


def test_parse_config_cross_field_check_names_the_table() -> None:
    with pytest.raises(ConfigError) as exc:
        parse_config(PlantConfig, {"security": {"mode": "secoc"}}, "f.toml")
    assert str(exc.value).startswith("f.toml: [security]: mode 'secoc' needs key_file")


def test_a_lockstep_telemetry_wait_as_long_as_the_plants_patience_is_refused() -> None:
    """A controller waiting for its telemetry ring must not look lost to the plant (its lockstep_timeout)."""
    body = {"name": "t", "telemetry": True, "controller": {"telemetry": {"lockstep_wait_s": 0.5}},
            "plant": {"clock": {"lockstep_timeout": 0.5}}}  # fmt: skip
    with pytest.raises(ConfigError) as exc:
        parse_config(ScenarioConfig, body, "s.toml")
    assert "lockstep_wait_s = 0.5 s must stay below" in str(exc.value)
    body["plant"] = {"clock": {"lockstep_timeout": 0.6}}
    assert parse_config(ScenarioConfig, body, "s.toml").controller.telemetry.lockstep_wait_s == 0.5


def test_config_is_immutable() -> None:
    cfg = parse_config(PlantConfig, {}, "f.toml")
    with pytest.raises(Exception, match="frozen"):
        cfg.dt = 0.002  # type: ignore[misc]


def test_config_model_forbids_extra_keys_everywhere() -> None:
    class Small(ConfigModel):
        a: int = 1

    with pytest.raises(ConfigError, match="key 'b': unknown key"):
        parse_config(Small, {"b": 2}, "s.toml")


def test_false_leaves_a_limit_unjudged_and_true_is_refused() -> None:
    """`false` is the documented "not judged" of the scenario limits, max_rejected included (lax pydantic
    read it as 0: no rejection allowed, the opposite); `true` is a mistake in any of them."""
    from hil.config.scenario import ExpectConfig

    e = parse_config(ExpectConfig, {"max_rejected": False, "settling_s": False}, "s.toml")
    assert e.max_rejected is False and e.settling_s is False
    assert parse_config(ExpectConfig, {"max_rejected": 0}, "s.toml").max_rejected == 0
    for key in ("max_rejected", "settling_s"):
        with pytest.raises(ConfigError, match=f"key '{key}': expected a number, not a boolean"):
            parse_config(ExpectConfig, {key: True}, "s.toml")
