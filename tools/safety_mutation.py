"""Mutation testing of the safety code (tools/safety_quality.py mutate): mutmut 2 on each module of
`TARGETS` (or on the lines a change touched), its targeted tests through the fork server
(tools/mutation_runner.py), the equivalent mutants' list, and the report docs/mutation.md."""

from __future__ import annotations

import argparse
import datetime
import hashlib
import json
import os
import re
import shlex
import shutil
import sqlite3
import subprocess
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path

from safety_targets import BIN, DESELECT, REPO, TARGETS, WORK, Target, function_lines, pytest_args

EQUIVALENT = REPO / "tools" / "mutation_equivalent.toml"
REPORT = REPO / "docs" / "mutation.md"
TARGET_SCORE = 95.0  # percent of the non-equivalent mutants killed


def changed_targets(base: str | None) -> list[tuple[Target, set[int]]]:
    """The targets whose module differs from the merge base with `base` (default: the previous commit when
    on main, a merge's whole branch; else main), working tree included, with the changed lines (those the
    diff adds, and the line after a deletion), within the target's functions if it names some."""

    def git(*a: str) -> str:
        return subprocess.run(["git", *a], cwd=REPO, capture_output=True, text=True, check=True).stdout

    if base is None:
        branch = git("rev-parse", "--abbrev-ref", "HEAD").strip()
        base = "HEAD~1" if branch in ("main", "HEAD") else "main"
    try:
        ref = git("merge-base", "HEAD", base).strip()
    except subprocess.CalledProcessError:
        ref = base
    try:
        changed = set(git("diff", "--name-only", ref).splitlines())
    except subprocess.CalledProcessError:  # a shallow clone without the base: nothing to compare with
        print(f"mutate: cannot diff against {base} (a shallow clone?): the changed lines are unknown")
        return []
    print(f"mutate: changes against {base} ({ref[:12]}): {len(changed)} file(s)")
    out = []
    for t in TARGETS:
        if t.path not in changed:
            if changed & set(t.tests):
                print(f"mutate: only the tests of {t.path} changed: `make mutate` (or --only) runs it whole")
            continue
        lines: set[int] = set()
        for c, d in re.findall(
            r"^@@ -\S+ \+(\d+)(?:,(\d+))? @@", git("diff", "-U0", ref, "--", t.path), re.M
        ):
            n = 1 if d == "" else int(d)
            lines |= set(range(int(c), int(c) + max(n, 1)))
        if t.functions:
            lines &= {n for a, b in function_lines(t.path, t.functions) for n in range(a, b + 1)}
        if lines:
            out.append((t, lines))
        else:
            print(f"mutate: {t.path}: nothing changed in {', '.join(t.functions)}")
    return out


def patch_for(t: Target, only: set[int] | None = None) -> Path:
    """A patch that 'adds' exactly these lines (default: the target's functions): mutmut's --use-patch-file
    mutates only lines a patch adds."""
    text = (REPO / t.path).read_text().splitlines()
    if only is None:
        only = {n for a, b in function_lines(t.path, t.functions) for n in range(a, b + 1)}
    hunks: list[str] = []
    run: list[int] = []
    for n in [*sorted(only), -1]:
        if run and n != run[-1] + 1:
            a, b = run[0], run[-1]
            hunks.append(f"@@ -{a - 1},0 +{a},{b - a + 1} @@\n" + "".join(f"+{x}\n" for x in text[a - 1 : b]))
            run = []
        if 1 <= n <= len(text):
            run.append(n)
    p = WORK / (t.path.replace("/", "_") + ".patch")
    p.write_text(f"--- a/{t.path}\n+++ b/{t.path}\n" + "".join(hunks))
    return p


def cache_of(t: Target) -> Path:
    """Where a module's last run is kept (the CI lane's partial runs apart from the full ones)."""
    return WORK / (t.path.replace("/", "_") + ("-changed" if CHANGED_ONLY else "") + ".mutmut-cache")


CHANGED_ONLY = False  # set by `mutate --changed`


def source_hash(t: Target) -> str:
    return hashlib.sha256((REPO / t.path).read_bytes()).hexdigest()[:12]


def run_mutmut(t: Target, sock: Path, only: set[int] | None = None, again: bool = False) -> int:
    """One module: a fresh mutmut cache, kept as build/safety_quality/<module>.mutmut-cache with the run's
    date and the source's hash beside it (the report is assembled from these)."""
    runner = shlex.join(
        [
            str(BIN / "python"),
            str(REPO / "tools" / "mutation_runner.py"),
            "run",
            str(sock),
            "--",
            "-x",
            "-q",
            *pytest_args(t.tests, t.deselect),
        ]
    )
    cmd = [
        str(BIN / "mutmut"),
        "run",
        "--paths-to-mutate",
        t.path,
        "--tests-dir",
        "tests",
        "--runner",
        runner,
        "--no-progress",
        "--simple-output",
        "--test-time-base",
        "10",
    ]
    if t.functions or only is not None:
        cmd += ["--use-patch-file", str(patch_for(t, only))]
    (REPO / ".mutmut-cache").unlink(missing_ok=True)  # a fresh score, never a cached one ...
    previous = (
        json.loads(cache_of(t).with_suffix(".json").read_text()) if again and cache_of(t).exists() else None
    )
    if previous is not None and previous["source"] == source_hash(t):
        # ... unless --again: the module unchanged, the mutants killed last time stay killed (mutmut keeps a
        # killed status across test changes) and only the others run against the tests as they are now
        shutil.copy(cache_of(t), REPO / ".mutmut-cache")
    else:
        previous = None
    started = datetime.datetime.now(datetime.UTC)
    print("$", shlex.join(cmd), flush=True)
    rc = subprocess.run(cmd, cwd=REPO, stdout=subprocess.DEVNULL).returncode
    minutes = (datetime.datetime.now(datetime.UTC) - started).total_seconds() / 60
    os.replace(REPO / ".mutmut-cache", cache_of(t))
    if previous is not None:
        minutes += previous["minutes"]
    meta = {
        "date": f"{started:%Y-%m-%d %H:%M} UTC"
        + (" (the survivors of " + previous["date"] + ")" if previous else ""),
        "minutes": round(minutes, 1),
        "source": source_hash(t),
        "fatal": bool(rc & 1),
    }
    cache_of(t).with_suffix(".json").write_text(json.dumps(meta))
    print(f"  {t.path}: {minutes:.1f} min", flush=True)
    return rc & 1  # 2/4/8: survivors, timeouts, slow kills (read from the cache); 1: fatal


@dataclass
class Mutant:
    path: str
    line_number: int  # 0-based, as mutmut counts
    index: int
    status: str
    original: str = ""
    mutated: str = ""

    def key(self) -> tuple[str, str, str]:
        return (self.path, self.original.strip(), self.mutated.strip())


def read_cache(t: Target) -> list[Mutant]:
    from mutmut import Context, RelativeMutationID, mutate

    db = sqlite3.connect(cache_of(t))
    rows = db.execute(
        "SELECT f.filename, l.line, l.line_number, m.`index`, m.status FROM Mutant m"
        " JOIN Line l ON m.line = l.id JOIN SourceFile f ON l.sourcefile = f.id"
    ).fetchall()
    db.close()
    source = (REPO / t.path).read_text()
    out = []
    for filename, line, number, index, status in rows:
        if filename != t.path:
            continue
        m = Mutant(filename, number, index, status, original=line)
        if status not in KILLED:
            ctx = Context(
                source=source, filename=filename, mutation_id=RelativeMutationID(line, index, number)
            )
            mutated, _ = mutate(ctx)
            m.mutated = mutated.split("\n")[number]
        out.append(m)
    return sorted(out, key=lambda m: (m.line_number, m.index))


KILLED = ("ok_killed", "ok_suspicious", "bad_timeout")


def load_equivalent() -> dict[tuple[str, str, str], str]:
    data = tomllib.loads(EQUIVALENT.read_text()) if EQUIVALENT.exists() else {}
    return {
        (e["file"], e["line"].strip(), e["mutant"].strip()): e["reason"] for e in data.get("equivalent", [])
    }


def mutate_cmd(args: argparse.Namespace) -> int:
    leftovers = [t.path for t in TARGETS if (REPO / (t.path + ".bak")).exists()]
    if leftovers:
        sys.exit(f"mutate: {leftovers}: a .bak of an interrupted run is there; restore it (mv X.bak X) first")
    lines: dict[str, set[int]] = {}
    if args.changed is None:
        targets = list(TARGETS)
    else:  # the CI lane: the changed lines of the changed modules
        global CHANGED_ONLY
        CHANGED_ONLY = True
        picked = changed_targets(args.changed or None)
        targets, lines = [t for t, _ in picked], {t.path: ls for t, ls in picked}
    if args.only:
        targets = [t for t in targets if t.path in args.only]
    if args.report_only:
        targets = []
    elif not targets:
        print("mutate: no line of a safety module changed: nothing to mutate, skipped")
        return 0
    WORK.mkdir(parents=True, exist_ok=True)
    fatal = 0
    if targets:
        print("mutate:", ", ".join(t.path for t in targets))
        sock = WORK / "fork.sock"
        server = subprocess.Popen(
            [str(BIN / "python"), str(REPO / "tools" / "mutation_runner.py"), "serve", str(sock)],
            cwd=REPO,
            stdout=subprocess.PIPE,
            text=True,
        )
        try:
            assert server.stdout is not None and "serving" in server.stdout.readline(), (
                "the fork server did not start"
            )
            for t in targets:
                fatal |= run_mutmut(t, sock, lines.get(t.path), args.again)
        finally:
            server.terminate()
            server.wait()
            sock.unlink(missing_ok=True)
    # the CI lane reports on what it ran; `make mutate` (and --only, --report-only) on every module run so far
    shown = targets if args.changed is not None else [t for t in TARGETS if cache_of(t).exists()]
    body, survivors, ok = summarise(shown, load_equivalent())
    head = [
        "# Mutation testing of the safety code",
        "",
        f"`make mutate` (`python tools/safety_quality.py mutate`; one module: `--only MODULE`), mutmut "
        f"{mutmut_version()}: each module against its targeted tests, `pytest -x -q -k '{DESELECT} ...' <tests>` "
        "(table `TARGETS` in tools/safety_targets.py), on a 2-core machine shared with other jobs. The CI lane "
        "(`make mutate-changed`) mutates the lines a change touched in these modules.",
        "",
        "Score = killed / (mutants - equivalent). Killed counts mutants the tests failed on, timed out on "
        "(a mutant that hangs the tests is caught) or failed on slowly. Equivalent mutants (the behaviour "
        "cannot change) are listed with the reason in tools/mutation_equivalent.toml. "
        f"Target: at least {TARGET_SCORE:g} % per module.",
        "",
    ]
    text = "\n".join(head + body) + "\n"
    out = WORK / "mutation.md" if args.changed is not None else REPORT
    out.write_text(text)
    print(text)
    print(f"mutate: report {out.relative_to(REPO)}")
    if fatal:
        print("mutate: mutmut failed (the unmutated tests must pass first)", file=sys.stderr)
        return 1
    if not ok:
        print(
            f"mutate: below {TARGET_SCORE:g} % killed in a module, or survivors: {len(survivors)}",
            file=sys.stderr,
        )
        return 1
    return 0


def summarise(
    targets: list[Target], equivalent: dict[tuple[str, str, str], str]
) -> tuple[list[str], list[Mutant], bool]:
    lines = [
        "| module | run | minutes | mutants | killed | equivalent | survived | not run | score |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    survivors: list[Mutant] = []
    listed: list[tuple[Mutant, str]] = []
    ok = True
    for t in targets:
        meta = json.loads(cache_of(t).with_suffix(".json").read_text())
        ms = read_cache(t)
        killed = sum(m.status in KILLED for m in ms)
        eq = [(m, equivalent[m.key()]) for m in ms if m.status == "bad_survived" and m.key() in equivalent]
        surv = [m for m in ms if m.status == "bad_survived" and m.key() not in equivalent]
        other = [m for m in ms if m.status not in (*KILLED, "bad_survived")]
        denom = len(ms) - len(eq)
        score = 100.0 * killed / denom if denom else 100.0
        # a changed line may have no mutants (a comment); a whole module without any is a broken run
        ok = ok and score >= TARGET_SCORE and not other and (bool(ms) or CHANGED_ONLY) and not meta["fatal"]
        label = t.path + (f" ({', '.join(f.split('.')[-1] for f in t.functions)})" if t.functions else "")
        when = meta["date"] + ("" if meta["source"] == source_hash(t) else " (source changed since)")
        lines.append(
            f"| {label} | {when} | {meta['minutes']:g} | {len(ms)} | {killed} | {len(eq)} | {len(surv)} | "
            f"{len(other)} | {score:.1f} % |"
        )
        survivors += surv
        listed += eq
    lines += ["", "## Surviving mutants", ""]
    lines += [
        f"- `{m.path}:{m.line_number + 1}` `{m.original.strip()}` -> `{m.mutated.strip()}`" for m in survivors
    ]
    lines += ["none"] if not survivors else []
    lines += ["", "## Equivalent mutants", ""]
    lines += [
        f"- `{m.path}:{m.line_number + 1}` `{m.original.strip()}` -> `{m.mutated.strip()}`: {why}"
        for m, why in listed
    ]
    lines += ["none"] if not listed else []
    return lines, survivors, ok


def mutmut_version() -> str:
    from importlib.metadata import version

    return version("mutmut")
