"""Branch coverage and mutation testing of the safety code, each module against its own targeted tests.

    python tools/safety_quality.py coverage                 # 100 % branch per module, else exit 1
    python tools/safety_quality.py mutate                   # every module -> docs/mutation.md
    python tools/safety_quality.py mutate --changed [BASE]  # only the modules a change touched (CI lane)

Why a script and not one-off commands: the lead re-runs both after each change to a safety rule, and CI
runs them. The table `TARGETS` is the one place that says what the safety code is and which tests pin it.

Mutation testing uses mutmut 2.x (pinned in pyproject.toml). mutmut 3 runs the tests against a copy of the
tree in mutants/, but this project's editable install (scikit-build-core, `editable.mode = "redirect"`)
puts a finder first on sys.meta_path that maps `hil.codec` & co. to the checkout's own files, so a copy
would never be imported and every mutant would survive. mutmut 2 mutates the file in place (with a .bak
beside it) and runs the test command; the command here disables bytecode writing so a mutant's .pyc can
never be taken for the original's.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys

from safety_mutation import mutate_cmd
from safety_targets import BIN, PRAGMA, REPO, TARGETS, WORK, pytest_args


# -- coverage ------------------------------------------------------------------------------------------
def unexplained_pragmas() -> list[str]:
    """Every `# pragma: no cover` in the safety code must say why next to it."""
    bad = []
    for t in TARGETS:
        for n, line in enumerate((REPO / t.path).read_text().splitlines(), 1):
            m = PRAGMA.search(line)
            if m and len(m.group("reason").strip(" -:()")) < 10:
                bad.append(f"{t.path}:{n}: '# pragma: no cover' without its reason")
    return bad


def coverage() -> int:
    WORK.mkdir(parents=True, exist_ok=True)
    report = WORK / "coverage.json"
    tests = tuple(dict.fromkeys(f for t in TARGETS for f in t.tests))
    mods = [f"--cov={t.path[:-3].replace('/', '.')}" for t in dict((t.path, t) for t in TARGETS).values()]
    cmd = [
        str(BIN / "python"),
        "-m",
        "pytest",
        "-q",
        *mods,
        "--cov-branch",
        "--cov-report=",
        f"--cov-report=json:{report}",
        *pytest_args(tests, " and ".join(t.deselect for t in TARGETS if t.deselect)),
    ]
    print("$", shlex.join(cmd), flush=True)
    if subprocess.run(cmd, cwd=REPO).returncode != 0:
        print("coverage: the targeted tests failed", file=sys.stderr)
        return 1
    files = json.loads(report.read_text())["files"]
    failures = unexplained_pragmas()
    for t in TARGETS:
        data = files[t.path]
        parts = (
            [(t.path, data)]
            if not t.functions
            else [(f"{t.path}:{f}", data["functions"][f]) for f in t.functions]
        )
        for label, d in parts:
            s = d["summary"]
            total = s["num_statements"] + s["num_branches"]
            covered = s["covered_lines"] + s["covered_branches"]
            print(f"  {label:60s} {covered:4d}/{total:4d} lines+branches  {s['percent_covered']:6.2f} %")
            if covered < total:
                failures.append(
                    f"{label}: missing lines {d['missing_lines']}, branches {d['missing_branches']}"
                )
    for f in failures:
        print(f"coverage: {f}", file=sys.stderr)
    print(
        "coverage: "
        + ("FAILED (100 % branch coverage of the safety code)" if failures else "100 % branch, every module")
    )
    return 1 if failures else 0


# -- mutation ------------------------------------------------------------------------------------------


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    sub.add_parser("coverage", help="100 %% branch coverage of every safety module, else exit 1")
    m = sub.add_parser("mutate", help="mutation testing; writes docs/mutation.md (full run)")
    m.add_argument(
        "--changed",
        nargs="?",
        const="",
        default=None,
        metavar="BASE",
        help="only the modules changed against the merge base with BASE (default: main, or HEAD~1 on main)",
    )
    m.add_argument(
        "--only",
        nargs="*",
        default=[],
        metavar="MODULE",
        help="only these modules (the report keeps the others' last runs)",
    )
    m.add_argument(
        "--again",
        action="store_true",
        help="re-test only the mutants the module's last run did not kill (its source unchanged, tests only added)",
    )
    m.add_argument(
        "--report-only",
        action="store_true",
        help="rewrite docs/mutation.md from the last runs (after editing the equivalent list)",
    )
    args = p.parse_args()
    os.chdir(REPO)
    return coverage() if args.cmd == "coverage" else mutate_cmd(args)


if __name__ == "__main__":
    sys.exit(main())
