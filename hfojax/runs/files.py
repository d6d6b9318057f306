"""A run directory's file names, its atomic writes, temp files and lock.

A run directory holds
  config.json   the Config (and hfojax's version), the seeds and base seed (and the
                seed slice a run trains of them, `seed_slice`); a resume refuses another one,
                except a new train_iters (to train longer); a branch (`Run.start_from`)
                also records the run and iteration it started from, and its changes;
                `platform` is where it was started (`config_record.platform`), and a
                resume elsewhere is noted in the log and appended to `platform_changes`
                (`hfojax.runs.config_record`),
  metrics.csv   one row per chunk per seed, written after each chunk (wall_s: the
                training's seconds since iteration 0, summed over resumes;
                `hfojax.runs.metrics`),
  checkpoint.msgpack   the whole training state of every seed (replay included),
                flax serialisation, written after the metrics of the same chunk
                (`checksums.CheckedFiles`: a temp file, fsync, read back and verified,
                rename; `hfojax.runs.checkpoints`),
  checkpoint.previous.msgpack  the checkpoint before it, kept until the next one is
                verified on disk: a damaged latest falls back to it,
  best.msgpack  with `select_episodes` > 0: each seed's best exploiter actor so far,
                its selection success and iteration, written (as the checkpoint, with
                best.previous.msgpack) after every chunk's selection episodes, before
                that chunk's checkpoint (`hfojax.runs.selection`),
  checksums.json       each of those files' SHA-256 and size, and the run it was written
                for (config, seeds, base seed), which every reader checks; a run
                directory written before it loads unverified (noted once),
  evaluation.json      written by `evaluate` (evaluation_best.json: `--model best`).
The training loop that writes them is `hfojax.runs.run`.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import re
from collections.abc import Callable

from hfojax.errors import RunError

CONFIG, METRICS, CHECKPOINT, BEST, CHECKSUMS = (
    "config.json", "metrics.csv", "checkpoint.msgpack", "best.msgpack", "checksums.json")
# The file that keeps the last good version while a new one is written and verified.
PREVIOUS = {CHECKPOINT: "checkpoint.previous.msgpack", BEST: "best.previous.msgpack"}
EVALUATION = {"last": "evaluation.json", "best": "evaluation_best.json"}


def temp_name(path: str) -> str:
    """The temp file this process writes `path` through (`remove_stale_temps` knows its form)."""
    return f"{path}.tmp{os.getpid()}"


def write_synced(path: str, data, digest=None) -> int:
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
        write_synced(tmp, data)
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


def require_dir(run_dir: str) -> None:
    if not os.path.isdir(run_dir):
        raise RunError(f"no run directory {run_dir!r}")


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
                      *EVALUATION.values()))


def remove_stale_temps(run_dir: str, names: frozenset | None = None,
                       log: Callable[[str], None] | None = None) -> list[str]:
    """Remove the temp files of the files `names` (by default `run_file_names`) whose writer
    is gone (killed inside a write, as a kill -9 does); returns their names, and says them to
    `log` where one is given. A live writer's stay."""
    names = run_file_names() if names is None else names
    stale = [name for name in sorted(os.listdir(run_dir))
             if (m := _TEMP.fullmatch(name)) and m.group(1) in names
             and not _alive(int(m.group(2) or 0))]
    for name in stale:
        remove_file(os.path.join(run_dir, name))
    if stale and log is not None:
        log(f"removed {', '.join(stale)} from {run_dir}: a killed write's temp files")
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


@contextlib.contextmanager
def exclusive(run_dir: str):
    """Hold the run directory against a second trainer (a second `reproduce` into the
    same --out would append to the same metrics.csv): an flock on the directory, which the
    kernel drops when the process ends, however."""
    require_dir(run_dir)
    fd = os.open(run_dir, os.O_RDONLY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise RunError(f"{run_dir} is being trained by another process; let it "
                           f"end, or stop it (its last checkpoint is kept), then resume") from None
        yield
    finally:
        os.close(fd)  # releases the lock
