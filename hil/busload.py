"""Worst-case bus load of the DBC's schedule at 1 Mbit/s, bit stuffing included.

A classic standard-id data frame with n data bytes has 47 + 8n bits, of which 34 + 8n are subject to
stuffing; worst case one stuff bit per four bits after the first: floor((34 + 8n - 1) / 4)
(Davis, Burns, Bril, Lukkien: "Controller Area Network schedulability analysis: refuted, revisited and
revised", 2007). Load = sum over messages of bits / (bitrate * period).
"""

from __future__ import annotations

from dataclasses import dataclass

from hil.contract import Contract, default_contract

DEPLOYABLE_LIMIT = 0.50


def frame_bits_worst_case(n_bytes: int) -> int:
    return 47 + 8 * n_bytes + (34 + 8 * n_bytes - 1) // 4


@dataclass(frozen=True)
class Row:
    name: str
    frame_id: int
    dlc: int
    period_s: float
    bits: int
    load: float
    bench_only: bool


def schedule(contract: Contract | None = None, bitrate: float = 1e6, loop_hz: float = 1000.0) -> list[Row]:
    """One row per cyclic message; 1 ms messages follow the control loop rate `loop_hz`."""
    c = contract or default_contract()
    rows = []
    for info in sorted(c.info.values(), key=lambda i: i.frame_id):
        if info.cycle_time_s <= 0:
            continue
        period = 1.0 / loop_hz if info.cycle_time_s <= 0.001 else info.cycle_time_s
        bits = frame_bits_worst_case(info.length)
        rows.append(
            Row(
                info.name,
                info.frame_id,
                info.length,
                period,
                bits,
                bits / (bitrate * period),
                info.bench_only,
            )
        )
    return rows


def totals(rows: list[Row]) -> tuple[float, float]:
    deploy = sum(r.load for r in rows if not r.bench_only)
    return deploy, deploy + sum(r.load for r in rows if r.bench_only)


def format_table(rows: list[Row], bitrate: float = 1e6) -> str:
    lines = [
        f"Worst-case bus load at {bitrate / 1e6:g} Mbit/s (bit stuffing included)",
        f"{'message':<16} {'id':>5} {'dlc':>3} {'period':>8} {'bits':>5} {'load':>7}",
    ]
    for r in rows:
        tag = "  bench-only" if r.bench_only else ""
        lines.append(
            f"{r.name:<16} 0x{r.frame_id:03X} {r.dlc:>3} {r.period_s * 1e3:6.1f}ms {r.bits:>5} {100 * r.load:6.2f}%{tag}"
        )
    deploy, total = totals(rows)
    verdict = "ok" if deploy <= DEPLOYABLE_LIMIT else "OVER BUDGET"
    lines += [
        f"{'deployable total':<40} {100 * deploy:6.2f}%  (budget {100 * DEPLOYABLE_LIMIT:.0f} %: {verdict})",
        f"{'with bench-only frames':<40} {100 * total:6.2f}%"
        + (
            "  (exceeds a real 1 Mbit/s bus: bench frames exist only on virtual buses)" if total > 1.0 else ""
        ),
    ]
    return "\n".join(lines)
