"""The daemon's cycle log across its chunks: every cycle kept once, in order, whatever mix of single appends
and engine hand-overs filled it, with the refusal texts where they changed."""

from __future__ import annotations

import numpy as np

from controller.record import CHUNK, CycleLog, CycleRecord
from hil.telemetry.schema import pack_raw


def _raw(i: int) -> bytes:
    return pack_raw(i, CycleRecord(t=i * 1e-3, q=np.array([i, -i, 0.5 * i], dtype=float), faults=i % 7))


def test_appends_and_hand_overs_across_chunk_boundaries() -> None:
    log = CycleLog()
    n, singles = 0, []
    for k in (1, CHUNK - 2, 3, 2 * CHUNK + 5, 1, CHUNK):  # single cycles and blocks straddling chunk ends
        if k == 1:
            singles.append(n)
            log.append_raw(_raw(n), compute_us=1.0 + n, refused="enable refused: x" if n > CHUNK else "")
        else:
            log.extend_raw(b"".join(_raw(i) for i in range(n, n + k)), [])
        n += k
    cols = log.columns()
    assert log.n == n and len(cols["t"]) == n
    np.testing.assert_array_equal(cols["t"], np.arange(n) * 1e-3)  # each cycle once, in order
    np.testing.assert_array_equal(cols["q"][:, 1], -np.arange(n, dtype=float))
    np.testing.assert_array_equal(cols["faults"], np.arange(n) % 7)
    compute = np.zeros(n)
    compute[singles] = 1.0 + np.array(singles)  # the hand-overs carry no compute times
    np.testing.assert_array_equal(cols["compute_us"], compute)
    assert [text for _, text in log.refusals] == ["enable refused: x"]


def test_a_hand_over_that_is_not_whole_records_is_refused() -> None:
    import pytest

    with pytest.raises(ValueError, match="whole"):
        CycleLog().extend_raw(_raw(0)[:-1], [])
