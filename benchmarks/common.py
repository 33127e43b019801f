"""Timing and reporting helpers of the benchmark scripts."""

from __future__ import annotations

import datetime
import os
import platform
import sys
import time
import traceback

import jax

from experiments.common import error_summary, format_table

DOCS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs", "benchmarks.md")


def device_description() -> str:
    device = jax.devices()[0]
    kind = getattr(device, "device_kind", device.platform)
    return f"{device.platform.upper()} ({kind}, {jax.device_count()} device(s)), jax {jax.__version__}, host {platform.processor() or platform.machine()} x{os.cpu_count()}"


def time_call(fn, *args, repeats: int = 3, min_seconds: float = 0.2):
    """Best wall time per call of ``fn(*args)`` after one warm-up call (compilation excluded)."""
    jax.block_until_ready(fn(*args))
    best = float("inf")
    for _ in range(repeats):
        count, start = 0, time.perf_counter()
        while True:
            jax.block_until_ready(fn(*args))
            count += 1
            elapsed = time.perf_counter() - start
            if elapsed >= min_seconds or count >= 1000:
                break
        best = min(best, elapsed / count)
    return best


def add_row(rows: list, row: list) -> None:
    """Append ``row`` to ``rows`` and print it at once (to stderr), so that a run cut off by a time
    limit still shows what it had measured."""
    rows.append(row)
    print("  ".join(f"{x:.4g}" if isinstance(x, float) else str(x) for x in row), file=sys.stderr, flush=True)


def report_failure(failures: dict, key: str, error: BaseException) -> None:
    """Print the traceback of a variant that failed (a Pallas kernel a toolchain rejects, say) and
    record ``failures[key]`` for the report's notes, instead of ending the benchmark."""
    traceback.print_exc()
    failures[key] = f"{key} failed: {error_summary(error)}."


def append_report(title: str, header, rows, notes: str = "", write: bool = True) -> str:
    """Format a table, append it with device and date to docs/benchmarks.md (unless ``write`` is
    False), and return the text."""
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    text = f"### {title}\n\n{stamp}; {device_description()}\n\n```\n{format_table(header, rows, '{:.4g}')}\n```\n"
    if notes:
        text += f"\n{notes}\n"
    if not write:
        return text
    os.makedirs(os.path.dirname(DOCS), exist_ok=True)
    with open(DOCS, "a") as f:
        f.write("\n" + text)
    return text
