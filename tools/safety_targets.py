"""What the safety code is and which tests pin it (tools/safety_quality.py's coverage and mutation lanes):
the table `TARGETS`, one place, and how a target's tests and functions are found."""

from __future__ import annotations

import ast
import re
import sys
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
WORK = REPO / "build" / "safety_quality"
# the compiled engines' parametrisations: they test native/, which the equality tests hold to these modules
DESELECT = "not compiled"


@dataclass(frozen=True)
class Target:
    path: str  # the module, relative to the repo
    tests: tuple[str, ...]  # its targeted tests, fastest (and most specific) first: pytest -x stops early
    functions: tuple[str, ...] = ()  # only these (function or Class.method) of the module are safety code
    deselect: str = (
        ""  # a -k expression of slow tests left out (they run in `make test`): fast CI and survivors
    )


TARGETS = (
    Target("controller/safety.py", ("tests/safety/test_cov_safety.py", "tests/controller/test_safety.py")),
    Target(
        "controller/conditions.py",  # the input timeouts, fault collection and joint limits of the cycle
        ("tests/safety/test_cov_conditions.py", "tests/controller/test_safety.py"),
        ("required", "input_faults", "plant_faults", "outside_limits"),
    ),
    Target("hil/contract.py", ("tests/safety/test_cov_contract.py", "tests/test_contract.py")),
    Target(
        "hil/codec.py",
        ("tests/safety/test_cov_codec.py", "tests/test_codec.py"),
        # the fuzzers (hypothesis, seconds each), which reach nothing the rest does not
        deselect="not never_raises and not bit_flip and not roundtrip",
    ),
    Target(  # the TX allowlist's start-up check and the [security] keys (were in hil/codec.py)
        "hil/codec_setup.py",
        ("tests/safety/test_cov_codec.py", "tests/test_codec.py"),
        deselect="not never_raises and not bit_flip and not roundtrip",
    ),
    Target(
        "plant_emulator/valve_unit.py",
        ("tests/safety/test_cov_valve_unit.py", "tests/plant/test_plant_watchdog.py"),
    ),
    Target("hil/secoc.py", ("tests/safety/test_cov_secoc.py", "tests/test_secoc.py")),
)
PRAGMA = re.compile(r"#\s*pragma:\s*no\s*cover\b(?P<reason>.*)$")


def pytest_args(tests: tuple[str, ...], deselect: str = "") -> list[str]:
    k = f"{DESELECT} and {deselect}" if deselect else DESELECT
    return ["-p", "no:cacheprovider", "--hypothesis-seed=0", "-k", k, *tests]


def function_lines(path: str, functions: tuple[str, ...]) -> list[tuple[int, int]]:
    """(first, last) line of each named function (function or Class.method), from the module's AST."""
    tree = ast.parse((REPO / path).read_text())
    found: dict[str, tuple[int, int]] = {}
    for top in tree.body:
        members = [(f"{top.name}.", top.body)] if isinstance(top, ast.ClassDef) else [("", [top])]
        for prefix, body in members:
            for node in body:
                if isinstance(node, ast.FunctionDef):
                    assert node.end_lineno is not None
                    found[f"{prefix}{node.name}"] = (node.lineno, node.end_lineno)
    missing = [f for f in functions if f not in found]
    if missing:
        sys.exit(f"{path}: no function {', '.join(missing)} (update TARGETS in {Path(__file__).name})")
    return [found[f] for f in functions]
