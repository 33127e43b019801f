"""Atomic file output and keyed result parts.

Every result is written to a temporary file in the target folder, then renamed, so an interrupted run
never leaves a half-written file behind. Files get the ordinary mode for the user's umask (0666 &
~umask, e.g. 0644 under umask 022), like any file ``open(path, "w")`` creates.

A *part* is one stored, resumable piece of a long computation: a JSON file holding the result, the
configuration it was computed with, the vjax version and a fingerprint of the vjax source code, keyed
by one hash of all of them (:func:`part_key`). :func:`load_part` tells apart a missing, unreadable,
stale (other key) and valid part, so that a caller can reuse only what was computed with exactly its
configuration and code. This module never prints; the experiment scripts report what it finds.
"""

from __future__ import annotations

import contextlib
import csv
import functools
import hashlib
import io
import json
import os
import secrets
from pathlib import Path
from typing import Any, NamedTuple

PART_FORMAT = 1


def _create_temporary(directory: str, suffix: str):
    """A new file ``directory/.tmp-<random><suffix>`` opened for writing, created with mode 0666 so
    that the umask alone decides its permissions (``tempfile.mkstemp`` would force 0600)."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    for _ in range(100):
        path = os.path.join(directory, f".tmp-{secrets.token_hex(8)}{suffix}")
        try:
            fd = os.open(path, flags, 0o666)
        except FileExistsError:
            continue
        return path, fd
    raise FileExistsError(f"could not create a temporary file in {directory}")


@contextlib.contextmanager
def atomic_open(path, mode: str = "w"):
    """Open a temporary file beside ``path``; on success it replaces ``path``, on error it is removed.

    ``mode`` is ``"w"`` (text) or ``"wb"`` (binary). The file's permissions follow the umask.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open: mode must be 'w' or 'wb', got {mode!r}")
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    tmp, fd = _create_temporary(directory, os.path.splitext(path)[1])
    try:
        with os.fdopen(fd, mode, **({} if "b" in mode else {"encoding": "utf-8"})) as f:
            yield f
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.remove(tmp)
        raise


def write_json(path, data) -> None:
    """Write ``data`` as indented JSON (UTF-8), atomically."""
    with atomic_open(path) as f:
        json.dump(data, f, indent=2, sort_keys=False)
        f.write("\n")


def read_json(path):
    """Read a JSON file; a file that is not valid UTF-8 JSON raises ``ValueError`` naming the file."""
    with open(path, encoding="utf-8") as f:
        try:
            text = f.read()
        except UnicodeDecodeError as error:
            raise ValueError(f"{os.fspath(path)}: not UTF-8 text ({error})") from error
    try:
        return json.loads(text)
    except json.JSONDecodeError as error:
        raise ValueError(f"{os.fspath(path)}: not valid JSON ({error})") from error


def write_csv(path, header, rows) -> None:
    """Write a CSV with a header row, atomically."""
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    writer.writerow(header)
    writer.writerows(rows)
    with atomic_open(path) as f:
        f.write(buffer.getvalue())


def save_figure(figure, path, **kwargs) -> None:
    """Save a matplotlib figure atomically (format from the file name)."""
    fmt = os.path.splitext(os.fspath(path))[1].lstrip(".") or "png"
    with atomic_open(path, "wb") as f:
        figure.savefig(f, format=fmt, **kwargs)


# ---------------------------------------------------------------------------------------- parts


@functools.lru_cache(maxsize=None)
def _file_digest(path: str, mtime_ns: int, size: int) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


SOURCE_SUFFIXES = (".py", ".npz", ".json")  # what computes a result: the code and the data files shipped with it


def source_fingerprint(*extra_files, package_root=None, exclude=()) -> str:
    """A 16-hex-digit hash of every ``.py`` file and shipped data file (``.npz``: the recorded demonstrations, the
    installed recovery policy; ``.json``: the installed layer-3 RFDMs) of the installed vjax package (or of the
    folder ``package_root``), and of ``extra_files`` (e.g. the experiment script itself): it changes whenever the
    code or data that compute a result change (hidden files, such as an interrupted atomic write's ``.tmp-*``, and
    caches are not part of it). ``exclude``: package files left out (an experiment's own output installed into the
    package, which its results do not depend on)."""
    root = Path(package_root).resolve() if package_root is not None else Path(__file__).resolve().parent
    if not root.is_dir():
        raise ValueError(f"package_root: expected an existing folder, got {package_root!r}")
    skip = {Path(f).resolve() for f in exclude}
    files = sorted(f for f in root.rglob("*") if f.suffix in SOURCE_SUFFIXES and f.is_file()
                   and not any(part.startswith(".") or part == "__pycache__" for part in f.relative_to(root).parts)
                   and f.resolve() not in skip) + [Path(f).resolve() for f in extra_files]
    digest = hashlib.sha256()
    for f in files:
        stat = f.stat()
        name = f.relative_to(root).as_posix() if f.is_relative_to(root) else f.name
        digest.update(name.encode() + b"\0" + _file_digest(str(f), stat.st_mtime_ns, stat.st_size).encode())
    return digest.hexdigest()[:16]


def _canonical(config) -> str:
    return json.dumps(config, sort_keys=True, default=repr, separators=(",", ":"))


def part_key(config: dict, version: str, code: str) -> str:
    """The key of a part: one hash of its full configuration, the vjax version and the code fingerprint."""
    return hashlib.sha256(_canonical({"config": config, "version": version, "code": code}).encode()).hexdigest()[:20]


class PartLookup(NamedTuple):
    """What :func:`load_part` found: ``status`` is ``"missing"``, ``"corrupt"`` (unreadable: ``reason``
    says why), ``"stale"`` (computed with another configuration, version or code: ``reason`` names
    what differs) or ``"valid"`` (``result`` holds the stored result)."""

    status: str
    result: Any = None
    reason: str = ""


def _flatten(config, prefix: str = "") -> dict:
    if not isinstance(config, dict):
        return {prefix: config}
    flat = {}
    for key, value in config.items():
        flat.update(_flatten(value, f"{prefix}.{key}" if prefix else str(key)))
    return flat


def _differences(old: dict, new: dict, limit: int = 4) -> str:
    """``"a.b: 1 -> 2; c: <unset> -> 3"`` for the settings that differ (nested keys dotted)."""
    old, new = _flatten(old), _flatten(json.loads(_canonical(new)))
    keys = sorted(set(old) | set(new))
    changed = [f"{k}: {old.get(k, '<unset>')!r} -> {new.get(k, '<unset>')!r}" for k in keys
               if _canonical(old.get(k)) != _canonical(new.get(k))]
    if not changed:
        return ""
    return "; ".join(changed[:limit]) + (f"; and {len(changed) - limit} more" if len(changed) > limit else "")


def load_part(path, config: dict, version: str, code: str) -> PartLookup:
    """Look up the part stored at ``path`` for ``config`` (see :class:`PartLookup`)."""
    path = Path(path)
    if not path.exists():
        return PartLookup("missing")
    try:
        stored = read_json(path)
    except ValueError as error:  # names the file
        return PartLookup("corrupt", reason=str(error))
    except OSError as error:
        return PartLookup("corrupt", reason=f"{path}: {error}")
    if not isinstance(stored, dict) or "result" not in stored or "key" not in stored:
        return PartLookup("corrupt", reason=f"{path}: not a vjax result part (no key or result)")
    if stored["key"] == part_key(config, version, code):
        return PartLookup("valid", stored["result"])
    reasons = []
    if stored.get("vjax_version") != version:
        reasons.append(f"vjax version {stored.get('vjax_version')} -> {version}")
    if stored.get("code") != code:
        reasons.append("vjax or script source changed")
    old = stored.get("config")
    if isinstance(old, dict):
        diff = _differences(old, config)
        if diff:
            reasons.append(f"settings changed ({diff})")
    return PartLookup("stale", reason=", ".join(reasons) or "other key")


def store_part(path, config: dict, version: str, code: str, result) -> None:
    """Store ``result`` atomically at ``path`` with its key, configuration, version and code fingerprint."""
    write_json(path, {"format": PART_FORMAT, "key": part_key(config, version, code), "vjax_version": version,
                      "code": code, "config": config, "result": result})
