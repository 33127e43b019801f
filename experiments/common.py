"""Helpers shared by the experiment scripts: the command line (checked arguments, an output folder
checked before any work, Ctrl-C), JAX's persistent compilation cache, progress lines, resumable parts
keyed by the full configuration, tables."""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
import tempfile
import textwrap
import time
import warnings
from pathlib import Path

import jax
import numpy as np

import vjax
from vjax.io import load_part, source_fingerprint, store_part

SEED_MAX = 2**32 - 1
QUIET_INTERRUPT = "VJAX_QUIET_INTERRUPT"  # set by reproduce for its child processes: it prints the one line
# Flags that never change a stored result: where it goes, whether to recompute, which parts to run.
NOT_CONFIGURATION = frozenset({"out", "fresh", "only", "optimisers"})


def resume_epilog(parts: str = "OUT/parts/") -> str:
    return textwrap.fill(
        f"Resuming: every finished part of the computation is stored at once under {parts}, keyed by a hash "
        "of all the settings above (except --out and --fresh), the vjax version and the vjax source; rerunning "
        "the same command reuses the finished parts, so an interrupted run (Ctrl-C included) resumes where it "
        "stopped, and a part computed with other settings or code is recomputed, never reused. --fresh "
        "recomputes and overwrites every part.", 100)


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Defaults shown after each option (but not for plain on/off flags or options whose default the
    help states); the description (a module docstring) kept as written."""

    def _get_help_string(self, action):
        if action.default is None or action.default is False or isinstance(action, argparse._StoreTrueAction):
            return action.help
        return super()._get_help_string(action)


# ---------------------------------------------------------------------------- argument types


def _number(text: str, kind):
    try:
        value = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {'an integer' if kind is int else 'a number'}, got {text!r}")
    if kind is float and not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def bounded(kind=int, low=None, high=None, *, low_open: bool = False, high_open: bool = False):
    """An argparse ``type`` accepting ``kind`` (int or float) values between ``low`` and ``high``
    (inclusive unless ``low_open``/``high_open``; None = unbounded); its error names the range."""
    what = "an integer" if kind is int else "a number"
    if high is None:
        interval = f"{'>' if low_open else '>='} {low:g}"
    elif low is None:
        interval = f"{'<' if high_open else '<='} {high:g}"
    else:
        interval = f"in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"

    def parse(text: str):
        try:
            value = _number(text, kind)
        except argparse.ArgumentTypeError:
            raise argparse.ArgumentTypeError(f"expected {what} {interval}, got {text!r}") from None
        too_low = low is not None and (value <= low if low_open else value < low)
        too_high = high is not None and (value >= high if high_open else value > high)
        if too_low or too_high:
            raise argparse.ArgumentTypeError(f"expected {what} {interval}, got {text!r}")
        return value

    parse.__name__ = f"{what} {interval}"
    return parse


positive_int = bounded(int, 1)
positive_float = bounded(float, 0.0, low_open=True)
unit_fraction = bounded(float, 0.0, 1.0, low_open=True)  # (0, 1]


def seed(text: str) -> int:
    """A PRNG seed: an integer in [0, 2**32 - 1] (what ``jax.random.key`` and NumPy both accept)."""
    message = f"expected an integer in [0, 2**32 - 1 = {SEED_MAX}], got {text!r}"
    try:
        value = _number(text, int)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(message) from None
    if not 0 <= value <= SEED_MAX:
        raise argparse.ArgumentTypeError(message)
    return value


# ------------------------------------------------------------------------------- the parser


def base_parser(doc: str, default_out: str, *, quick: str | None = None, resumable: bool = False,
                parts: str = "OUT/parts/") -> argparse.ArgumentParser:
    """The options every experiment has: ``--quick`` (``quick`` says how long it takes), ``--seed``,
    ``--out``, and ``--fresh`` where the experiment stores resumable parts (under ``parts``, for the
    help). ``doc`` is the module docstring (the help's description)."""
    parser = argparse.ArgumentParser(description=doc, formatter_class=HelpFormatter,
                                     epilog=resume_epilog(parts) if resumable else None)
    parser.add_argument("--quick", action="store_true", help=f"small budgets ({quick})" if quick else "small budgets")
    parser.add_argument("--seed", type=seed, default=0,
                        help="PRNG seed, an integer in [0, 2**32 - 1] (every result is a function of it)")
    parser.add_argument("--out", type=Path, default=Path(default_out), help="output folder (created if needed)")
    if resumable:
        parser.add_argument("--fresh", action="store_true",
                            help=f"ignore the stored parts under {parts} and recompute (and overwrite) them")
    return parser


def output_problem(out: Path) -> str | None:
    """Why nothing can be written under ``out`` (created if missing), or None if a file can be."""
    try:
        os.makedirs(out, exist_ok=True)
    except OSError as error:
        return f"cannot create the folder ({error.strerror or error})"
    try:
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as error:
        return f"cannot write a file there ({error.strerror or error})"
    return None


def parse_args(parser: argparse.ArgumentParser, argv=None) -> argparse.Namespace:
    """Parse ``argv``; check FIRST that ``--out`` can be written (a one-line error and exit status 2
    otherwise), then turn on the persistent compilation cache."""
    args = parser.parse_args(argv)
    problem = output_problem(args.out)
    if problem:
        parser.exit(2, f"{parser.prog}: error: --out {args.out}: {problem}\n")
    enable_compilation_cache()
    return args


def cache_dir() -> Path:
    """Where the experiments keep JAX's compiled programs: ``$XDG_CACHE_HOME/vjax/jax`` (default
    ``~/.cache/vjax/jax``)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "vjax" / "jax"


def enable_compilation_cache() -> None:
    """Use JAX's persistent compilation cache, small programs included, so that a rerun (and any
    program compiled twice within a run) loads the compiled code instead of compiling it again. A
    directory set by the user (``JAX_COMPILATION_CACHE_DIR``) is kept; ``VJAX_NO_COMPILATION_CACHE=1``
    turns the cache off. It takes effect only if nothing was compiled before in this process (JAX
    fixes the cache at its first compilation), which is the case when a script is run from the shell."""
    if os.environ.get("VJAX_NO_COMPILATION_CACHE", "") not in ("", "0"):
        return
    if not jax.config.jax_compilation_cache_dir:
        directory = cache_dir()
        try:
            os.makedirs(directory, exist_ok=True)
        except OSError:
            return  # no cache rather than no run
        jax.config.update("jax_compilation_cache_dir", str(directory))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)


def compiler_options(quick: bool) -> dict | None:
    """XLA options for the programs an experiment compiles itself: in quick mode on a CPU, the
    backend's optimisation level 0, which halves the compile time of these scan-heavy programs (for
    example 3.1 -> 1.6 CPU s for a Modified Price run) and about doubles their run time (0.36 -> 0.62
    s): a good trade where the budgets are small and compiling is most of the time (an experiment
    uses it only for such programs). Not for MJX programs with contacts: there level 0 made the run
    about 600x slower (experiments/mjx_valve_reach.py: 8 episodes of 0.5 s, 84 s vs 0.13 s at the
    default level, with a compile only ~30 % shorter), so those compile at XLA's defaults. None
    otherwise (full mode, or an accelerator: XLA's defaults).
    Every evaluation agrees with the default compilation to rounding; a chaotic search (CMA-ES with a
    small population, say) can still take another path from such a difference."""
    if quick and jax.default_backend() == "cpu":
        return {"xla_backend_optimization_level": 0}
    return None


def cli(main, argv=None) -> int:
    """Run ``main(argv)`` as a command: Ctrl-C prints one line and gives exit status 130 (what a shell
    reports for SIGINT); whatever was finished is kept (every file is written atomically)."""
    try:
        status = main(argv)
    except KeyboardInterrupt:
        if not os.environ.get(QUIET_INTERRUPT):
            print("\ninterrupted (Ctrl-C): finished results and parts are kept; run the same command again to "
                  "resume", file=sys.stderr, flush=True)
        return 130
    return status if isinstance(status, int) and not isinstance(status, bool) else 0


# ----------------------------------------------------------------------------- progress, parts


class Progress:
    """Timestamped progress lines on stderr (the library itself never prints)."""

    def __init__(self, name: str):
        self.name, self.start = name, time.perf_counter()

    def __call__(self, message: str) -> None:
        print(f"[{self.name} {time.perf_counter() - self.start:6.1f}s] {message}", file=sys.stderr, flush=True)


def run_configuration(args: argparse.Namespace, ignore=()) -> dict:
    """The settings of a run that can change its results: every option except those in
    ``NOT_CONFIGURATION`` and ``ignore``."""
    skip = NOT_CONFIGURATION | set(ignore)
    return {k: (str(v) if isinstance(v, Path) else v) for k, v in sorted(vars(args).items()) if k not in skip}


class Parts:
    """Resumable parts of one run, stored under ``OUT/parts/<name>.json``.

    ``get(name, compute, **settings)`` returns the stored result of part ``name`` if it was computed
    with the same configuration (the run's options, see :func:`run_configuration`, plus ``settings``,
    the part's own settings, e.g. its budgets), the same vjax version and the same code (vjax's
    source and data files and the experiment script, ``script``; ``exclude_files``: package files the parts do not
    depend on, e.g. the experiment's own installed output); otherwise, or with ``--fresh``, it computes it,
    stores it atomically at once and returns it. An unreadable part (a truncated file, say) is named in
    a warning and recomputed.
    """

    def __init__(self, args: argparse.Namespace, script: str, progress: Progress | None = None, ignore=(),
                 exclude_files=()):
        self.folder = Path(args.out) / "parts"
        self.fresh = bool(getattr(args, "fresh", False))
        self.run = run_configuration(args, ignore)
        self.script = os.path.basename(script)
        self.code = source_fingerprint(script, exclude=exclude_files)  # vjax files the results do not depend on
        self.progress = progress

    def path(self, name: str) -> Path:
        return self.folder / f"{''.join(c if c.isalnum() or c in '-_.' else '_' for c in name)}.json"

    def config(self, settings: dict) -> dict:
        return {"script": self.script, "run": self.run, "part": settings}

    def get(self, name: str, compute, **settings):
        path, config = self.path(name), self.config(settings)
        if not self.fresh:
            found = load_part(path, config, vjax.__version__, self.code)
            if found.status == "valid":
                self._say(f"{name}: already computed, reusing {path}")
                return found.result
            if found.status == "corrupt":
                warnings.warn(f"resumable part {path} is unreadable and is recomputed: {found.reason}",
                              stacklevel=2)
            elif found.status == "stale":
                self._say(f"{name}: stored part {path} is stale ({found.reason}); recomputing")
        result = compute()
        store_part(path, config, vjax.__version__, self.code, result)
        return result

    def _say(self, message: str) -> None:
        if self.progress:
            self.progress(message)


def error_summary(error: BaseException, limit: int = 300) -> str:
    """``"TypeName: message"``, the message cut to ``limit`` characters (for warnings and report notes)."""
    return f"{type(error).__name__}: {str(error)[:limit]}"


def status_note(result, label: str) -> str | None:
    """``vjax.optim.status_summary``'s one line for an optimiser's result (or a vmapped batch of them)
    labelled ``label``, when it is not clean (non-finite values, diverged, stalled runs), else None."""
    from vjax.optim import status_summary

    return status_summary(result, label)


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


def wilson_interval(successes: int, trials: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (Wilson 1927; 95 % for the default ``z``);
    ``(nan, nan)`` for 0 trials. The interval always holds the rate: at 0 or all successes the exact bound
    (0 or 1) replaces centre -/+ half, which rounding can leave a few ulps inside the rate."""
    if trials <= 0:
        return float("nan"), float("nan")
    p = successes / trials
    denominator = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denominator
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denominator
    return min(max(0.0, centre - half), p), max(min(1.0, centre + half), p)


def success_rate(success) -> dict:
    """``{success_rate, interval, n, successes}`` of a boolean array: the fraction, its 95 % Wilson
    interval (:func:`wilson_interval`) and the counts; rate and interval nan for an empty array."""
    success = np.asarray(success, bool)
    n, k = int(success.size), int(success.sum())
    return {"success_rate": k / n if n else float("nan"), "interval": list(wilson_interval(k, n)), "n": n,
            "successes": k}
