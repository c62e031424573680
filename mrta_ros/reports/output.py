"""Text output for people: the one write function and the per-scenario summary table.

Used by the ``mrta`` CLI and the dispatcher (which prints the same table after a graph run).
"""
from __future__ import annotations

import os
import sys

__all__ = ["emit", "print_table"]


def emit(text: str = "", *, stream=None) -> None:
    """The one place CLI output is written."""
    (stream or sys.stdout).write(text + "\n")
    (stream or sys.stdout).flush()


def _fmt_row(name: str, r: dict) -> str:
    return (f"{name:<28} {r['cost'] / 1e3:9.2f} {r['trto'] / 1e3:8.2f} {r['ttgt'] / 1e3:8.2f} "
            f"{r['delivered']:6.0f} {r['makespan']:9.1f} {r['wait_mean']:8.1f} {r['wait_p95']:8.1f} "
            f"{r['charges']:5.0f}")


def print_table(rows: list, names: list, *, policy: str, motion: str) -> None:
    emit(f"policy {policy}, motion {motion}; cost = sum TRTO + alpha * sum TTGT, "
         f"shown x 10^3 as in the paper")
    emit(f"{'scenario':<28} {'cost':>9} {'TRTO':>8} {'TTGT':>8} {'deliv':>6} {'makespan':>9} "
         f"{'wait':>8} {'wait95':>8} {'chg':>5}")
    for name, r in zip(names, rows, strict=True):
        emit(_fmt_row(os.path.basename(name)[:28], r))
    if len(rows) > 1:
        from ..core.evaluate import mean_row

        emit(_fmt_row("mean", mean_row(rows)))
    extra = rows[0]
    if "collisions" in extra:
        emit(f"safety: collisions {sum(r['collisions'] for r in rows)}, min separation "
             f"{min(r['min_separation'] for r in rows):.3f} m, max speed "
             f"{max(r['max_speed'] for r in rows):.3f} m/s")
    emit(f"decisions {sum(r['decisions'] for r in rows)}, time in policy "
         f"{sum(r['decide_seconds'] for r in rows):.3f} s")
