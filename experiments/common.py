"""Helpers shared by the experiment scripts: the small CLI, progress lines, resumable parts, tables."""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import sys
import time
from pathlib import Path

import jax

from vjax.io import read_json, write_json


def base_parser(description: str, default_out: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--quick", action="store_true", help="small budgets: finishes in well under a minute on 2 CPU cores")
    parser.add_argument("--seed", type=int, default=0, help="PRNG seed (every result is a function of it)")
    parser.add_argument("--out", type=Path, default=Path(default_out), help="output folder")
    return parser


class Progress:
    """Timestamped progress lines on stderr (the library itself never prints)."""

    def __init__(self, name: str):
        self.name, self.start = name, time.perf_counter()

    def __call__(self, message: str) -> None:
        print(f"[{self.name} {time.perf_counter() - self.start:6.1f}s] {message}", file=sys.stderr, flush=True)


def config_hash(config: dict) -> str:
    return hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()[:16]


def resumable(out: Path, name: str, config: dict, compute, progress: Progress | None = None):
    """Return the stored result of part ``name`` if it was computed with the same ``config``, else
    compute it, store it atomically under ``out/parts/name.json`` and return it. A sweep interrupted
    midway therefore restarts where it stopped, and nothing finished is recomputed."""
    path = out / "parts" / f"{name}.json"
    digest = config_hash(config)
    if path.exists():
        stored = read_json(path)
        if stored.get("config_hash") == digest:
            if progress:
                progress(f"{name}: already computed, reusing {path}")
            return stored["result"]
    result = compute()
    write_json(path, {"config_hash": digest, "config": config, "result": result})
    return result


def error_summary(error: BaseException, limit: int = 300) -> str:
    """``"TypeName: message"``, the message cut to ``limit`` characters (for warnings and report notes)."""
    return f"{type(error).__name__}: {str(error)[:limit]}"


def format_table(header, rows, float_format: str = "{:.4f}") -> str:
    """A plain-text table (numbers formatted with ``float_format``)."""
    cells = [[float_format.format(c) if isinstance(c, float) else str(c) for c in row] for row in rows]
    widths = [max(len(str(h)), *(len(r[i]) for r in cells)) for i, h in enumerate(header)]
    line = "  ".join(str(h).rjust(w) for h, w in zip(header, widths))
    body = ["  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in cells]
    return "\n".join([line, "-" * len(line), *body])


def ensure_dir(path: Path) -> Path:
    os.makedirs(path, exist_ok=True)
    return path


@contextlib.contextmanager
def float64():
    """Run a block with jax_enable_x64 on, restoring the previous setting afterwards."""
    previous = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    try:
        yield
    finally:
        jax.config.update("jax_enable_x64", previous)
