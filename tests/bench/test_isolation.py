"""Each two-process bench run takes a bus address of its own (hil.bench.busaddr): two benches run side by
side on one host, each with the default bus, and neither sees a frame of the other.

Why this needs a test: python-can's udp_multicast binds the port, not the group, so two runs on the default
port saw each other's frames even with different groups (one run's frames faulted the other's). The check
is the runs' own logs: every frame of a run's can.blf must be one of that run's frames, i.e. pass its own
codec (E2E counter and CRC in sequence, and the SecOC MAC under that run's key file: the other run has
other keys), and its BENCH_SYNC steps must be exactly 0, 1, ..., N-1 once each.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import can
import pytest

from hil.bench.busaddr import own_udp_bus
from hil.bench.cli import load_scenario, scenario_dir
from hil.bench.run import run_bus
from hil.bus import parse_spec
from hil.codec import Codec, Frame
from hil.secoc import load_keys

REPO = Path(__file__).resolve().parents[2]


def test_a_run_takes_its_own_address_unless_one_is_given() -> None:
    scn = load_scenario("ci-vcan-short.toml")
    a, b = parse_spec(run_bus(scn, None)), parse_spec(run_bus(scn, None))
    assert a.kind == b.kind == "udp_multicast" and a.port != b.port and a.port != 43113
    assert run_bus(scn, "socketcan:vcan0") == "socketcan:vcan0"  # --bus
    explicit = scn.model_validate(scn.model_dump() | {"bus": "udp_multicast:239.74.163.9:43999"})
    assert run_bus(explicit, None) == "udp_multicast:239.74.163.9:43999"  # `bus =` in the scenario
    assert parse_spec(own_udp_bus()).channel.startswith("239.74.")


def _foreign_frames(run: Path) -> tuple[int, list[int], int]:
    """(frames of the log its own codec rejects, the BENCH_SYNC steps in order, frames read)."""
    codec = Codec(None, keys=load_keys(run / "keys.toml"))  # every message, with this run's keys
    rejected, steps, n = 0, [], 0
    with can.BLFReader(str(run / "can.blf")) as log:
        for msg in log:
            n += 1
            item = codec.decode(msg)
            if not isinstance(item, Frame):
                rejected += 1
            elif item.name == "BENCH_SYNC":
                steps.append(int(item.values["STEP"]))
    return rejected, steps, n


@pytest.mark.slow
def test_two_benches_side_by_side_never_see_each_others_frames(tmp_path: Path) -> None:
    outs = [tmp_path / "a", tmp_path / "b"]
    # the short CI run, four times as long: at the compiled engines' ~5x its 1.6 s took ~0.3 s of stepping, less
    # than the two processes' start-up stagger on a loaded 2-core host, and the runs did not always overlap
    scn = (scenario_dir() / "ci-vcan-short.toml").read_text()
    assert "duration = 1.6\n" in scn
    longer = tmp_path / "side-by-side.toml"
    longer.write_text(scn.replace("duration = 1.6\n", "duration = 6.4\n"))
    procs = [
        subprocess.Popen([sys.executable, "-m", "hil.cli", "bench", "run", str(longer), "--out", str(o),
                          "--no-plots", "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=REPO)
        for o in outs
    ]  # fmt: skip
    texts = [p.communicate(timeout=900)[0] for p in procs]
    docs = [json.loads((o / "metrics.json").read_text()) for o in outs]
    for p, text, doc in zip(procs, texts, docs, strict=True):
        assert p.returncode == 0, text
        assert doc["verdict"] == "PASS" and doc["info"]["controller_rejected_frames"] == 0, text
        assert doc["info"]["plant_rejected_frames"] == {} and doc["info"]["lockstep_timeout_steps"] == 0
        assert f"bus {doc['info']['bus']}" in text  # the address is in the run's report
    buses = [parse_spec(d["info"]["bus"]) for d in docs]
    assert buses[0].port != buses[1].port and buses[0].channel != buses[1].channel
    spans = []
    for o, doc in zip(outs, docs, strict=True):
        rejected, steps, n = _foreign_frames(o)
        assert rejected == 0, f"{o.name}: {rejected} of {n} logged frames are not this run's"
        assert steps == list(range(doc["info"]["plant_steps"]))  # one plant, once each step
        with can.BLFReader(str(o / "can.blf")) as log:
            ts = [m.timestamp for m in log]
        spans.append((min(ts), max(ts)))
    (a0, a1), (b0, b1) = spans
    assert a0 < b1 and b0 < a1, f"the two runs did not overlap in time: {spans}"  # the test tested something
    # and the check would have seen a foreign frame: run b's log under run a's keys is rejected MACs, but for what
    # VALVE_CMD's 16-bit MAC lets through by chance (2 / 2^16 a frame, docs/reliability.md: ~0.4 of the ~6400
    # frames of a run; one did, in CI, at frame 3445)
    codec = Codec(None, keys=load_keys(outs[0] / "keys.toml"))
    with can.BLFReader(str(outs[1] / "can.blf")) as log:
        valve = [codec.decode(m) for m in log if m.arbitration_id == 0x020]
    assert valve and sum(isinstance(v, Frame) for v in valve) <= 5, len(valve)  # P(> 5) ~ 4e-6
