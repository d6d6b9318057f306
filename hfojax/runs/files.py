"""A run directory's files: their names and format, config.json's record, metrics.csv.

A run directory holds
  config.json   the Config (and hfojax's version); a resume refuses another one,
                except a new train_iters (to train longer); a branch (`Run.branch`)
                also records the run and iteration it started from, and its changes;
                `platform` is where it was started (`platform()`), and a resume
                elsewhere is noted in the log and appended to `platform_changes`,
  metrics.csv   one row per chunk per seed, written after each chunk (wall_s: the
                training's seconds since iteration 0, summed over resumes),
  checkpoint.msgpack   the whole training state of every seed (replay included),
                flax serialisation, written after the metrics of the same chunk
                (`CheckedFiles`: a temp file, fsync, read back and verified, rename),
  checkpoint.previous.msgpack  the checkpoint before it, kept until the next one is
                verified on disk: a damaged latest falls back to it,
  best.msgpack  with `select_episodes` > 0: each seed's best exploiter actor so far,
                its selection success and iteration, written (as the checkpoint, with
                best.previous.msgpack) after every chunk's selection episodes, before
                that chunk's checkpoint,
  checksums.json       each of those files' SHA-256 and size, and the run it was written
                for (config, seeds, base seed), which every reader checks; a run
                directory written before it loads unverified (noted once),
  evaluation.json      written by `evaluate` (evaluation_best.json: `--model best`),
  fifo_prefix.msgpack  with `keep_fifo_prefix` (an RMR run with the binary reward): the
                checkpoint of the last chunk at which its replay was still FIFO's, hard-
                linked, with fifo_prefix_best.msgpack and fifo_prefix.json (its iteration,
                and `final` once no later chunk can be); a CE run starts there
                (`Run.from_fifo_prefix`, `hfojax.study.fifo_prefix`), as the two are one
                computation up to it; `reproduce` then removes the two .msgpack.
The training loop that writes them is `hfojax.runs.run`.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import hashlib
import io
import json
import math
import os
import platform as pyplatform
import re
from collections.abc import Callable

import jax
import numpy as np

from hfojax.learner.config import Config, from_dict
from hfojax.errors import RunError

CONFIG, METRICS, CHECKPOINT, BEST, CHECKSUMS = (
    "config.json", "metrics.csv", "checkpoint.msgpack", "best.msgpack", "checksums.json")
# The file that keeps the last good version while a new one is written and verified.
PREVIOUS = {CHECKPOINT: "checkpoint.previous.msgpack", BEST: "best.previous.msgpack"}
EVALUATION = {"last": "evaluation.json", "best": "evaluation_best.json"}
FIFO_PREFIX, FIFO_PREFIX_BEST, FIFO_PREFIX_META = (
    "fifo_prefix.msgpack", "fifo_prefix_best.msgpack", "fifo_prefix.json")
FORMAT_VERSION = 1
KEPT_META = ("branched_from", "platform", "platform_changes")  # kept when config.json is rewritten

METRIC_COLUMNS = (
    "seed", "chunk", "iteration", "env_steps", "episodes", "goals", "goal_rate", "outs",
    "timeouts", "kicks", "mean_return", "mean_length", "epsilon", "critic_loss", "actor_loss", "q",
    "explorer_critic_loss", "predictor_loss", "intrinsic_mean", "replay_size",
    "replay_mean_return", "select_success", "first_goal_iteration", "wall_s")
# The columns `training_run._rows` writes as integers, which the readers parse with `int`.
INTEGER_COLUMNS = frozenset((
    "seed", "chunk", "iteration", "env_steps", "episodes", "goals", "outs", "timeouts",
    "kicks", "replay_size", "first_goal_iteration"))
# Columns added after the first runs: an earlier metrics.csv lacks them (and, rewritten on
# resume, leaves them blank in its rows).
LATER_COLUMNS = frozenset(("select_success", "first_goal_iteration"))
# The columns a value may be blank in: a metric the run does not have (`training_run._rows`).
BLANK_COLUMNS = LATER_COLUMNS | frozenset((
    "critic_loss", "actor_loss", "q", "explorer_critic_loss", "predictor_loss"))


def platform() -> str:
    """Where the numbers are computed: JAX's backend and device kind; on a CPU, its kind
    (`cpu_kind`) and the cores this process may use, which size XLA's thread pool; and
    JAX's version. Each can change the numbers: the same checkpoint resumed on 1 and on
    2 CPU cores parts within 1,000 iterations, and the same run on two AMD EPYCs, one with
    AVX2 and one with AVX-512, parts before the first goal (RESULTS.md)."""
    device = jax.devices()[0]
    out = f"{device.platform}:{device.device_kind}"
    if device.platform == "cpu":
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") \
            else os.cpu_count()
        out += f":{cpu_kind()}:{cores} cores"
    return f"{out}:jax {jax.__version__}"


def cpu_kind(cpuinfo: str = "/proc/cpuinfo") -> str:
    """The host CPU that XLA compiles for: on x86 its vendor, family, model and widest
    vector instructions (`GenuineIntel family 6 model 85 avx512f`), read from Linux's
    `cpuinfo`; elsewhere the machine's name (`aarch64`)."""
    try:
        with open(cpuinfo) as f:
            first = f.read().split("\n\n")[0]
    except OSError:
        first = ""
    fields = dict(line.split(":", 1) for line in first.splitlines() if ":" in line)
    fields = {k.strip(): v.strip() for k, v in fields.items()}
    if "vendor_id" not in fields:
        return pyplatform.machine() or "unknown"
    flags = fields.get("flags", "").split()
    vector = next((v for v in ("avx512f", "avx2", "avx") if v in flags), "sse")
    return (f"{fields['vendor_id']} family {fields.get('cpu family', '?')} "
            f"model {fields.get('model', '?')} {vector}")


def temp_name(path: str) -> str:
    """The temp file this process writes `path` through (`remove_stale_temps` knows its form)."""
    return f"{path}.tmp{os.getpid()}"


def _write_synced(path: str, data, digest=None) -> int:
    """`data` (bytes, or an iterable of buffers in order) into `path`, synced; its size.
    `digest`: a hashlib object that is fed the same bytes."""
    size = 0
    with open(path, "wb") as f:
        for part in [data] if isinstance(data, bytes) else data:
            size += f.write(part)
            if digest is not None:
                digest.update(part)
        f.flush()
        os.fsync(f.fileno())
    return size


def remove_file(path: str) -> None:
    with contextlib.suppress(FileNotFoundError):
        os.remove(path)


def atomic_write(path: str, data) -> None:
    """Write a file so a reader sees the old or the new content, never a part, and no temp
    file is left (a failure removes it). `data`: bytes, or an iterable of buffers in order."""
    tmp = temp_name(path)
    try:
        _write_synced(tmp, data)
        os.replace(tmp, path)
    except BaseException:
        remove_file(tmp)
        raise


def read_text(path: str) -> str:
    """A text file hfojax wrote (UTF-8); RunError naming the line of a byte that is not UTF-8."""
    with open(path, "rb") as f:
        data = f.read()
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise RunError(f"{path}, line {line}: byte {data[exc.start]:#04x} is not UTF-8 text "
                       f"(hfojax writes this file as UTF-8)") from None


def read_config(run_dir: str) -> tuple[Config, int, int]:
    """(config, seeds, base seed) of a run directory; RunError if it is not one."""
    return parse_meta(run_dir, read_meta(run_dir))


def run_platforms(run_dir: str) -> list:
    """Where a run was trained (`platforms` of its config.json)."""
    return platforms(read_meta(run_dir))


def platforms(meta: dict) -> list:
    """A branch's source's platforms up to the branch, the platform the run started on
    (None for a run older than the record), then each one a resume moved it to; a
    platform that follows itself is given once."""
    platforms = (meta.get("branched_from", {}).get("platforms", []) + [meta.get("platform")]
                 + [c["platform"] for c in meta.get("platform_changes", [])])
    return [p for i, p in enumerate(platforms) if i == 0 or p != platforms[i - 1]]


def require_dir(run_dir: str) -> None:
    if not os.path.isdir(run_dir):
        raise RunError(f"no run directory {run_dir!r}")


def read_meta(run_dir: str) -> dict:
    """config.json of a run directory as stored, its format checked; RunError if it is not one."""
    path = os.path.join(run_dir, CONFIG)
    require_dir(run_dir)
    try:
        meta = json.loads(read_text(path))
    except FileNotFoundError:
        raise RunError(f"{run_dir!r} is not a run directory (no {CONFIG})") from None
    except json.JSONDecodeError as exc:
        raise RunError(f"{path} is not valid JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise RunError(f"{path} is not a run's config (expected a JSON object)")
    if meta.get("format_version") != FORMAT_VERSION:
        raise RunError(f"{path} is from another hfojax version (format "
                       f"{meta.get('format_version')!r}, this one reads {FORMAT_VERSION})")
    return meta


def parse_meta(run_dir: str, meta: dict) -> tuple[Config, int, int]:
    try:
        return from_dict(meta["config"]), int(meta["seeds"]), int(meta["seed"])
    except (KeyError, TypeError, ValueError) as exc:
        raise RunError(f"{os.path.join(run_dir, CONFIG)}: bad config ({exc})") from None


# A resumed run may be given more iterations: nothing but the loop's bound reads
# train_iters, so the longer run equals an uninterrupted one of that length. The preset's
# name is a label: a `quick` run goes on as a `long` one (the same learner, longer).
EXTENDABLE = frozenset({"train_iters", "preset"})


def config_diff(a: Config, b: Config, ignore=frozenset()) -> list[str]:
    """'field: a -> b' for each field (not in `ignore`) where `b` differs from `a`."""
    da, db = dataclasses.asdict(a), dataclasses.asdict(b)
    return [f"{k}: {da[k]!r} -> {db[k]!r}" for k in da if da[k] != db[k] and k not in ignore]


def branched_at(run_dir: str) -> int:
    """The iteration a branch started at (config.json's `branched_from`), else 0."""
    return read_meta(run_dir).get("branched_from", {}).get("iteration", 0)


def holds_run(run_dir: str) -> bool:
    """Whether `run_dir` holds (part of) a run: its config, metrics or checkpoint."""
    return any(os.path.exists(os.path.join(run_dir, f)) for f in (CONFIG, METRICS, CHECKPOINT))


def require_no_run(run_dir: str) -> None:
    if holds_run(run_dir):
        raise RunError(f"{run_dir} already holds a run; branch into another directory")


def copy_file(source: str, target: str) -> None:
    """`source`'s bytes into `target`, written atomically (`atomic_write`)."""
    with open(source, "rb") as f:
        atomic_write(target, iter(lambda: f.read(1 << 24), b""))


def link_file(source: str, target: str) -> None:
    """`target` becomes a hard link of `source` (atomically: a temp link, then rename); the
    checkpoint is replaced by rename, so the link keeps this chunk's file."""
    tmp = temp_name(target)
    remove_file(tmp)
    try:
        os.link(source, tmp)
        os.replace(tmp, target)
    except BaseException:
        remove_file(tmp)
        raise


# What `temp_name` makes of a run directory's file: the name, ".tmp" and the writer's pid
# (none: an earlier hfojax's link).
_TEMP = re.compile(r"(.+)\.tmp(\d*)")


def run_file_names() -> frozenset:
    """The names of the files hfojax writes in a run directory."""
    return frozenset((CONFIG, METRICS, CHECKPOINT, BEST, CHECKSUMS, *PREVIOUS.values(),
                      *EVALUATION.values(), FIFO_PREFIX, FIFO_PREFIX_BEST, FIFO_PREFIX_META))


def remove_stale_temps(run_dir: str) -> list[str]:
    """Remove the temp files of run files whose writer is gone (killed inside a write, as a
    kill -9 does); returns their names. A live writer's stay."""
    names = run_file_names()
    stale = [name for name in sorted(os.listdir(run_dir))
             if (m := _TEMP.fullmatch(name)) and m.group(1) in names
             and not _alive(int(m.group(2) or 0))]
    for name in stale:
        remove_file(os.path.join(run_dir, name))
    return stale


def _alive(pid: int) -> bool:
    """Whether process `pid` runs (0: none)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's
        return True
    return True


def read_metrics_rows(path: str) -> list[dict]:
    """The rows of metrics.csv, every column's value (blank where the column is not in the
    file); the last row dropped where it is torn (no line end: a kill inside an append, which
    always ends after the last checkpoint). Anything else the reader does not understand is
    a RunError naming the line and what was expected; the file is left as it is."""
    lines = read_text(path).split("\n")
    lines = [line.removesuffix("\r") for line in lines[:-1]]  # the last is "" or torn
    reader = csv.reader(lines)
    header = next(reader, None)
    if header is None:
        return []
    _check_header(path, header)
    rows = []
    for fields in reader:
        if not fields:
            continue  # a blank line
        if len(fields) != len(header):
            raise RunError(f"{path}, line {reader.line_num}: {len(fields)} values where its "
                           f"header has {len(header)} columns")
        row = dict(zip(header, fields))
        for column, value in row.items():
            _check_value(path, reader.line_num, column, value)
        rows.append({column: row.get(column, "") for column in METRIC_COLUMNS})
    return rows


def _check_header(path: str, header: list[str]) -> None:
    """RunError unless `header` is metrics.csv's (an earlier one may lack LATER_COLUMNS)."""
    unknown = [c for c in header if c not in METRIC_COLUMNS]
    missing = [c for c in METRIC_COLUMNS if c not in header and c not in LATER_COLUMNS]
    repeated = sorted({c for c in header if header.count(c) > 1})
    problems = [f"{what} {', '.join(map(repr, names))}" for what, names in
                (("unknown column(s)", unknown), ("no", missing), ("repeated", repeated)) if names]
    if problems:
        raise RunError(f"{path}, line 1: not metrics.csv's header ({'; '.join(problems)}); "
                       f"expected {','.join(METRIC_COLUMNS)}")


def _check_value(path: str, line: int, column: str, value: str) -> None:
    """RunError unless `value` is what `training_run._rows` writes in `column`."""
    if value == "" and column in BLANK_COLUMNS:
        return
    integer = column in INTEGER_COLUMNS
    try:
        number = (int if integer else float)(value)
    except ValueError:
        number = None
    if number is None or not math.isfinite(number):
        expected = "an integer" if integer else "a number" if number is None else \
            "a finite number"
        raise RunError(f"{path}, line {line}: {column} = {value!r} is not {expected}")


def write_metrics(path: str, rows: list[dict]) -> None:
    """metrics.csv with these rows only, written atomically."""
    out = io.StringIO()
    writer = csv.DictWriter(out, METRIC_COLUMNS)
    writer.writeheader()
    writer.writerows(rows)
    atomic_write(path, out.getvalue().encode())


def append_metrics(path: str, rows: list[dict]) -> None:
    """These rows at the end of metrics.csv (its header first if it is new), synced."""
    new = not os.path.exists(path)
    with open(path, "a", newline="") as f:
        writer = csv.DictWriter(f, METRIC_COLUMNS)
        if new:
            writer.writeheader()
        writer.writerows(rows)
        f.flush()
        os.fsync(f.fileno())


# --- checked files: a checkpoint's SHA-256, and the one kept before it -----------------------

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
    size = _write_synced(path, parts, digest)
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
