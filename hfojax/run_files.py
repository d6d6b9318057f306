"""A run directory's files: their names and format, config.json's record, metrics.csv.

A run directory holds
  config.json   the Config (and hfojax's version); a resume refuses another one,
                except a new train_iters (to train longer); a branch (`TrainingRun.branch`)
                also records the run and iteration it started from, and its changes;
                `platform` is where it was started (`platform()`), and a resume
                elsewhere is noted in the log and appended to `platform_changes`,
  metrics.csv   one row per chunk per seed, written after each chunk (wall_s: the
                training's seconds since iteration 0, summed over resumes),
  checkpoint.msgpack   the whole training state of every seed (replay included),
                flax serialisation, written atomically (temp file, fsync, rename)
                after the metrics of the same chunk,
  best.msgpack  with `select_episodes` > 0: each seed's best exploiter actor so far,
                its selection success and iteration, written (atomically) after
                every chunk's selection episodes, before that chunk's checkpoint,
  evaluation.json      written by `evaluate` (evaluation_best.json: `--model best`),
  fifo_prefix.msgpack  with `keep_fifo_prefix` (an RMR run with the binary reward): the
                checkpoint of the last chunk at which its replay was still FIFO's, hard-
                linked, with fifo_prefix_best.msgpack and fifo_prefix.json (its iteration,
                and `final` once no later chunk can be); a CE run starts there
                (`TrainingRun.from_fifo_prefix`, `hfojax.fifo_prefix`), as the two are one
                computation up to it; `reproduce` then removes the two .msgpack.
The training loop that writes them is `hfojax.training_run`.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import os
import platform as pyplatform

import jax

from hfojax.config import Config, from_dict
from hfojax.errors import RunError

CONFIG, METRICS, CHECKPOINT, BEST = (
    "config.json", "metrics.csv", "checkpoint.msgpack", "best.msgpack")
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


def atomic_write(path: str, data) -> None:
    """Write a file so a reader sees the old or the new content, never a part.
    `data`: bytes, or an iterable of buffers written in order."""
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "wb") as f:
        for part in [data] if isinstance(data, bytes) else data:
            f.write(part)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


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
        with open(path) as f:
            meta = json.load(f)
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
# train_iters, so the longer run equals an uninterrupted one of that length.
EXTENDABLE = frozenset({"train_iters"})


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
    tmp = f"{target}.tmp"
    if os.path.exists(tmp):
        os.remove(tmp)
    os.link(source, tmp)
    os.replace(tmp, target)


def read_metrics_rows(path: str) -> list[dict]:
    """The rows of a metrics.csv written whole: a torn one (a kill inside an append) is
    dropped; a value that is not a number elsewhere is a RunError naming its line."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    whole = [(line, r) for line, r in enumerate(rows, 2) if _complete(r)]
    for line, row in whole:
        for column in METRIC_COLUMNS:
            value = row.get(column)
            if value in (None, ""):
                continue  # a metric this run does not have
            integer = column in INTEGER_COLUMNS
            try:
                (int if integer else float)(value)
            except ValueError:
                raise RunError(f"{path}, line {line}: {column} = {value!r} is not "
                               f"{'an integer' if integer else 'a number'}") from None
    return [r for _, r in whole]


def _complete(row: dict) -> bool:
    """A metrics row written whole (a kill can tear the last one)."""
    try:
        return all(row.get(k) not in (None, "") for k in ("seed", "iteration", "wall_s")) and \
            int(row["iteration"]) >= 0 and float(row["wall_s"]) >= 0
    except ValueError:
        return False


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
