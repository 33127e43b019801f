"""Timing and reporting helpers of the benchmark scripts."""

from __future__ import annotations

import datetime
import math
import os
import platform
import re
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


def goal_device_note(goal_device: str = "H100") -> str:
    """"" when the first JAX device is the card a goal names (``goal_device`` in its device kind), else a
    clause saying which device measured it (a verdict on another card is not the goal's)."""
    if not isinstance(goal_device, str) or not goal_device.strip():
        raise ValueError(f"goal_device: expected a card's name such as 'H100', got {goal_device!r}")
    device = jax.devices()[0]
    kind = getattr(device, "device_kind", device.platform)
    return "" if goal_device.lower() in str(kind).lower() else f" (measured on {kind}, not an {goal_device})"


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


_SIZES = {"pred": 1, "s8": 1, "u8": 1, "bf16": 2, "f16": 2, "s16": 2, "u16": 2, "f32": 4, "s32": 4, "u32": 4,
          "f64": 8, "s64": 8, "u64": 8}
_NOT_KERNELS = {"parameter", "get-tuple-element", "tuple", "constant", "bitcast", "after-all", "opt-barrier"}
_INSTRUCTION = re.compile(r"^\s*(?:ROOT )?%?([\w.\-]+) = (\([^=]*?\)|\w+\[[\d,]*\](?:\{[^}]*\})?) ([\w\-]+)\((.*)")


def _array_bytes(shape: str) -> int:
    """Bytes of an HLO array shape such as ``f32[6,1000]{1,0}`` (0 for a tuple or token)."""
    match = re.match(r"(\w+)\[([\d,]*)\]", shape)
    if not match or match.group(1) not in _SIZES:
        return 0
    return _SIZES[match.group(1)] * math.prod(int(d) for d in match.group(2).split(",") if d)


def loop_body_kernels(hlo_text: str) -> tuple[int, int]:
    """(kernels, bytes) of one iteration of the outermost ``while`` loop in optimised HLO text
    (``jax.jit(f).lower(...).compile().as_text()``): the instructions of the loop body that launch
    work (fusions, copies, custom calls, ...; not parameters, tuples, constants, bitcasts), and the bytes
    they read and write (operands + results). The bytes are an upper bound of the memory traffic of a
    step, assuming nothing stays in cache between kernels. Raises ``ValueError`` without a loop."""
    entry = hlo_text.find("\nENTRY ")  # the outermost loop is the one the entry computation calls
    loop = re.compile(r"while\(.*?body=%?([\w.\-]+)")
    match = (loop.search(hlo_text, entry) if entry >= 0 else None) or loop.search(hlo_text)
    if match is None:
        raise ValueError("the HLO has no while loop")
    lines = hlo_text.splitlines()
    start = next(i for i, line in enumerate(lines) if re.match(rf"^%?{re.escape(match.group(1))} ", line))
    shapes, kernels, traffic = {}, 0, 0
    for line in lines[start + 1:]:
        if line.startswith("}"):
            break
        instruction = _INSTRUCTION.match(line)
        if instruction is None:
            continue
        name, shape, opcode, rest = instruction.groups()
        shapes[name] = _array_bytes(shape)
        if opcode in _NOT_KERNELS:
            continue
        operands = re.findall(r"%([\w.\-]+)", rest.split("), ")[0])
        kernels += 1
        traffic += shapes[name] + sum(shapes.get(o, 0) for o in operands)
    return kernels, traffic
