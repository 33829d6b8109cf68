"""The bench's two ways of starting a node (hil.bench.launch) behave as one: the fork server's child gets
the caller's argv, environment and working directory, writes stdout and stderr into its log, runs its exit
handlers (the SecOC trip store's last write is one) and exits with the code or signal `python -m` would."""

from __future__ import annotations

import signal
from pathlib import Path

import pytest

from hil.bench import launch

REPO = Path(__file__).resolve().parents[2]
PROBE = "tests.bench.launch_probe"


@pytest.fixture(autouse=True)
def _at_repo(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(REPO)  # `python -m tests.bench.launch_probe` finds the module from here
    monkeypatch.setenv("LAUNCH_PROBE", "set by the caller")


@pytest.mark.parametrize("how, code", [("0", 0), ("3", 3), ("message", 1)])
def test_both_launchers_give_the_same_log_exit_code_and_exit_handlers(
    tmp_path: Path, how: str, code: int
) -> None:
    seen = {}
    for mode in launch.LAUNCHES:
        log, marker = tmp_path / f"{mode}.log", tmp_path / f"{mode}.marker"
        child = launch.start(PROBE, [str(marker), how], log, mode)
        assert child.wait(60) == code and child.returncode == code and child.poll() == code, mode
        assert marker.read_text() == "exit handlers ran", mode
        seen[mode] = sorted(log.read_text().replace(str(marker), "MARKER").splitlines())
    assert seen["fork"] == seen["exec"]
    assert any(f"cwd {REPO} env set by the caller" in line for line in seen["fork"])
    if how == "message":
        assert "probe: a one-line error" in seen["fork"]


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_a_signalled_child_reports_minus_the_signal(tmp_path: Path, sig: signal.Signals) -> None:
    for mode in launch.LAUNCHES:
        child = launch.start(PROBE, [str(tmp_path / "m"), "wait"], tmp_path / f"{mode}.log", mode)
        assert child.poll() is None
        child.send_signal(sig)
        assert child.wait(60) == -sig, mode
        child.kill()  # a reaped child is not signalled again (as Popen)


def test_an_unknown_launcher_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(launch.ENV, "spawn")
    with pytest.raises(ValueError, match="HIL_BENCH_LAUNCH='spawn'"):
        launch.launch_mode()
