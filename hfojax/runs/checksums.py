"""Checked files: a run's checkpoint files written verified and read verified.

Each version's SHA-256 and size are recorded in checksums.json; a damaged latest
version falls back to the previous one (`CheckedFiles`).
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from collections.abc import Callable

import numpy as np

from hfojax.errors import RunError
from hfojax.runs.files import (CHECKSUMS, PREVIOUS, atomic_write, link_file, read_text,
                               remove_file, temp_name, write_synced)


def note(line: str) -> None:
    """A reader's note outside training (evaluate, render): on stderr, beside the results."""
    print(f"hfojax: {line}", file=sys.stderr)


READ_BLOCK = 1 << 24  # 16 MiB at a time: a checksum is streamed, never a second copy


def holds(path: str, parts: list) -> bool:
    """Whether the file holds `parts` (bytes-like, in order) and nothing more, read back from
    the disk (it is synced: its cached pages are dropped first) in blocks."""
    with open(path, "rb") as f:
        if hasattr(os, "posix_fadvise"):
            os.posix_fadvise(f.fileno(), 0, 0, os.POSIX_FADV_DONTNEED)
        for part in parts:
            want = np.frombuffer(part, np.uint8)
            for start in range(0, want.size, READ_BLOCK):
                got = np.frombuffer(f.read(min(READ_BLOCK, want.size - start)), np.uint8)
                if not np.array_equal(got, want[start:start + READ_BLOCK]):
                    return False
        return f.read(1) == b""


def write_verified(path: str, data) -> dict:
    """`data` (bytes, or buffers in order) into the file `path`, synced, then read back from
    the disk and compared: {"sha256", "bytes"} of what was written; RunError if the disk gives
    back other bytes."""
    parts = [data] if isinstance(data, bytes) else list(data)  # views: no copy
    digest = hashlib.sha256()
    size = write_synced(path, parts, digest)
    if not holds(path, parts):
        raise RunError(f"{path}: the disk gave back other bytes than were written (a failing "
                       f"disk, or one that is full?); the last good version is kept")
    return {"sha256": digest.hexdigest(), "bytes": size}


def _read_digested(path: str) -> tuple[bytes, str]:
    with open(path, "rb") as f:
        data = f.read()
    return data, hashlib.sha256(data).hexdigest()


class CheckedFiles:
    """A run directory's checkpoint files, each version's SHA-256 and size recorded in
    checksums.json with what the writer adds (the iteration, the run it was written for).

    A version is written beside the last good one, read back from the disk, recorded,
    and only then replaces it; the last good one becomes the previous file (`PREVIOUS`), so
    a damaged latest falls back to it. checksums.json records every version that may be on
    disk at that moment (three at most), and readers check the SHA-256 ("good" means
    verified), so a write stopped at any step leaves the two last good ones readable.
    This object remembers which file holds each name's last good version, as this process
    read or wrote it; a name's older version that it does not know to be good is not kept.
    """

    def __init__(self, run_dir: str):
        self.run_dir = run_dir
        self.good: dict[str, tuple[str, dict]] = {}  # name -> (file, its version's record)
        self.noted = False  # whether the run's files were said to carry no checksum

    def path(self, name: str) -> str:
        return os.path.join(self.run_dir, name)

    def exists(self, name: str) -> bool:
        """Whether a version of `name` is on disk (the file or its previous)."""
        return any(n and os.path.exists(self.path(n)) for n in (name, PREVIOUS.get(name)))

    def records(self, name: str) -> list[dict] | None:
        """checksums.json's records of the versions of `name` that may be on disk; None
        where it has none (a file of an earlier hfojax)."""
        return self._checksums().get(name) or None

    def _checksums(self) -> dict:
        path = self.path(CHECKSUMS)
        if not os.path.exists(path):
            return {}
        try:
            files = json.loads(read_text(path))["files"]
            good = isinstance(files, dict) and all(
                isinstance(v, list) and all(isinstance(r, dict) and isinstance(
                    r.get("sha256"), str) for r in v) for v in files.values())
        except (json.JSONDecodeError, KeyError, TypeError):
            good = False
        if not good:
            raise RunError(f"{path} is not hfojax's record of checksums (expected "
                           f'{{"files": {{name: [{{"sha256": ..., "bytes": ...}}, ...]}}}}); '
                           f"remove it to read the run's files unverified")
        return files

    def _record(self, name: str, records: list[dict]) -> None:
        files = {**self._checksums(), name: records}
        atomic_write(self.path(CHECKSUMS), json.dumps({"files": files}, indent=1).encode())

    def write(self, name: str, data, record: dict) -> None:
        """Write `data` (buffers) as `name`'s new version, with `record` in checksums.json."""
        path = self.path(name)
        tmp = temp_name(path)
        try:
            new = {**write_verified(tmp, data), **record}
            held = self.good.get(name)
            # the versions that may be on disk until the rename: the new one, the last good
            # one and the one in the previous file (the last good one's too, once linked)
            known = ([held[1]] if held else []) + (self.records(name) or [])
            kept = [r for i, r in enumerate(known) if r["sha256"] not in
                    {k["sha256"] for k in known[:i]}]
            self._record(name, [new] + kept[:2])
            if held and held[0] == name and name in PREVIOUS:
                link_file(path, self.path(PREVIOUS[name]))
            os.replace(tmp, path)
        except BaseException:
            remove_file(tmp)
            raise
        self.good[name] = (name, new)

    def link(self, source: str, target: str) -> None:
        """`target` becomes a hard link of `source` (`link_file`), recorded as its version."""
        held = self.good.get(source)
        new = [held[1]] if held and held[0] == source else []
        self._record(target, new + (self.records(target) or [])[:1] if new else [])
        link_file(self.path(source), self.path(target))

    def read(self, name: str, log: Callable[[str], None]) -> tuple[bytes, dict, bool]:
        """The bytes of `name`'s last good version, its record and whether it was verified:
        the file where its SHA-256 is recorded, else the previous one (saying so); without a
        record (an earlier hfojax's file) the file itself, unverified (`note_unverified`).
        RunError where no good version is left."""
        records = self.records(name)
        if records is None:
            data, sha = _read_digested(self.path(name))
            self.good[name] = (name, {"sha256": sha, "bytes": len(data)})
            return data, self.good[name][1], False
        for candidate in (name, PREVIOUS.get(name)):
            if candidate and os.path.exists(self.path(candidate)):
                data, sha = _read_digested(self.path(candidate))
                record = next((r for r in records if r["sha256"] == sha), None)
                if record is not None:
                    if candidate != name:
                        log(f"note: {self._damaged(name)}; using the previous version, "
                            f"{self.path(candidate)} (iteration {record.get('iteration')})")
                    self.good[name] = (candidate, record)
                    return data, record, True
                del data
        raise RunError(f"{self._damaged(name)}, and no verified earlier version is left")

    def _damaged(self, name: str) -> str:
        path = self.path(name)
        if not os.path.exists(path):
            return f"{path} is missing"
        return (f"{path} is corrupt or truncated (its SHA-256 is not the one recorded when it "
                f"was written)")

    def note_unverified(self, log: Callable[[str], None]) -> None:
        """Say, once, that the run's files carry no checksum (an earlier hfojax's)."""
        if not self.noted:
            log(f"note: {self.run_dir} was written by an earlier hfojax: its checkpoints carry "
                f"no checksum and are read unverified (the next ones will carry one)")
            self.noted = True
