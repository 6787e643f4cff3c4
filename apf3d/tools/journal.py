"""BENCH.jsonl: every finished problem of ``apf3d bench`` / ``apf3d sweep``, one JSON line each,
appended (flushed and fsynced) as results arrive, so that a killed run loses nothing.

A line is ``{"key": {"file", "index", "planner", "options"}, "row": {...}}``: the problem's file
(resolved path), its index, the planner and a digest of the planner options, and the row the
benchmark reports for it. ``--resume`` reads the journal and skips the problems whose key is in
it; a last line cut short by a kill is dropped (and cut off the file) before appending.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from apf3d.exceptions import InvalidParameter


def journal_path(out: str | os.PathLike[str]) -> Path:
    """The journal beside ``out``: ``BENCH.json`` -> ``BENCH.jsonl``."""
    return Path(out).with_suffix(".jsonl")


def options_digest(options: Any) -> str:
    """16 hex digits of the SHA-256 of the options as sorted JSON."""
    text = json.dumps(dict(options or {}), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def task_key(file: str, index: int, planner: str, options: Any,
             verify: str | None = None) -> str:
    """The journal key of one problem, as a canonical JSON string (``verify``: the original
    problem set of ``--verify-against``, part of the key only when given)."""
    key: dict[str, Any] = {"file": str(Path(file).resolve()), "index": int(index),
                           "planner": planner, "options": options_digest(options)}
    if verify is not None:
        key["verify"] = str(Path(verify).resolve())
    return json.dumps(key, sort_keys=True)


def read_journal(path: str | os.PathLike[str]) -> dict[str, dict[str, Any]]:
    """key -> row of every complete line of the journal (none if it does not exist).

    Raises:
        InvalidParameter: a line other than the last one is not a journal line.
    """
    path = Path(path)
    if not path.exists():
        return {}
    lines = path.read_bytes().split(b"\n")
    out: dict[str, dict[str, Any]] = {}
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            item = json.loads(line)
            out[json.dumps(item["key"], sort_keys=True)] = item["row"]
        except (ValueError, KeyError, TypeError) as exc:
            if number == len(lines):  # cut short by a kill: dropped
                break
            raise InvalidParameter(f"{path}:{number}: not a journal line ({exc}); delete the "
                                   "file to start over") from None
    return out


class Journal:
    """The open journal of one run: what was done before (``done``) and the appender."""

    def __init__(self, path: str | os.PathLike[str], resume: bool = False) -> None:
        self.path = Path(path)
        self.done: dict[str, dict[str, Any]] = read_journal(self.path) if resume else {}
        self.earlier = 0 if resume or not self.path.exists() else len(read_journal(self.path))
        if resume and self.path.exists():
            _cut_torn_line(self.path)
        self._file = open(self.path, "ab" if resume else "wb")  # noqa: SIM115

    def append(self, key: str, row: Mapping[str, Any]) -> None:
        """Write one line and make it durable (flush + fsync) before returning."""
        line = json.dumps({"key": json.loads(key), "row": row}, separators=(",", ":"))
        self._file.write(line.encode() + b"\n")
        self._file.flush()
        os.fsync(self._file.fileno())

    def close(self) -> None:
        """Close the file."""
        self._file.close()

    def __enter__(self) -> Journal:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _cut_torn_line(path: Path) -> None:
    data = path.read_bytes()
    end = data.rfind(b"\n") + 1
    if end != len(data):
        with open(path, "r+b") as f:
            f.truncate(end)


__all__ = ["Journal", "journal_path", "options_digest", "read_journal", "task_key"]
