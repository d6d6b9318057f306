"""config.json: a run's Config, seeds and base seed, written and read, and where it ran.

Its record of platforms (`platform`, `cpu_kind`) says where the numbers were computed:
a resume on another one goes on to other numbers (`note_platform`). A resume or a
file written for the run is checked against it (`check_resumable`, `config_diff`).
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform as pyplatform
from collections.abc import Callable

import jax

from hfojax import __version__
from hfojax.errors import InputError, RunError
from hfojax.learner.config import Config, from_dict
from hfojax.runs.files import CONFIG, atomic_write, read_text, require_dir

FORMAT_VERSION = 1
KEPT_META = ("branched_from", "platform", "platform_changes")  # kept when config.json is rewritten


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


def read_config(run_dir: str) -> tuple[Config, int, int]:
    """(config, seeds, base seed) of a run directory; RunError if it is not one."""
    return parse_meta(run_dir, read_meta(run_dir))


def seed_slice(text_or_pair, seeds: int) -> tuple[int, int] | None:
    """`--seed-slice A:B` (or a pair) of a run of `seeds` seeds as (A, B), seeds A to
    B - 1; None for all of them; InputError naming the flag and the range."""
    if text_or_pair is None:
        return None
    try:
        a, b = (text_or_pair.split(":") if isinstance(text_or_pair, str) else text_or_pair)
        a, b = int(a), int(b)
    except (TypeError, ValueError):
        a = b = None
    if a is None or not 0 <= a < b <= seeds:
        raise InputError(f"--seed-slice {text_or_pair!r}: expected A:B with 0 <= A < B <= "
                         f"{seeds} (--seeds): seeds A to B - 1")
    return None if (a, b) == (0, seeds) else (a, b)


def slice_record(seeds_held: tuple[int, int] | None) -> dict:
    """What config.json and checksums.json record of a run's seed slice: `seed_slice`
    [A, B], or nothing for a run of all its seeds."""
    return {} if seeds_held is None else {"seed_slice": list(seeds_held)}


def read_seed_slice(run_dir: str) -> tuple[int, int] | None:
    """The seeds a run directory holds of its `seeds` (config.json's `seed_slice`)."""
    meta = read_meta(run_dir)
    return seed_slice(meta.get("seed_slice"), int(meta.get("seeds", 0)))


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


def write_config(run_dir: str, config: Config, seeds: int, seed: int,
                 kept: dict | None = None, seeds_held: tuple[int, int] | None = None) -> None:
    """config.json, on this platform; `kept`: a stored config.json whose KEPT_META
    fields stay (a branch's origin, the platform it started on and its changes);
    `seeds_held`: the seed slice (A, B) the run trains, where not all `seeds`."""
    path = os.path.join(run_dir, CONFIG)
    os.makedirs(run_dir, exist_ok=True)
    meta = {"format_version": FORMAT_VERSION, "hfojax": __version__, "seeds": seeds,
            **slice_record(seeds_held), "seed": seed, "config": dataclasses.asdict(config),
            "platform": platform()}
    meta.update({k: v for k, v in (kept or {}).items() if k in KEPT_META})
    atomic_write(path, json.dumps(meta, indent=1).encode())


def note_platform(run_dir: str, meta: dict, iteration: int, log: Callable[[str], None]) -> bool:
    """On a resume: whether this platform differs from the run's latest (then noted in
    the log and appended to meta's `platform_changes`). A run whose config.json
    predates the record is not checked."""
    latest = platforms(meta)[-1]
    now = platform()
    if latest in (None, now):
        return False
    log(f"note: {run_dir} ran on {latest} up to iteration {iteration}; on {now} it "
        f"goes on to other numbers than it would have there (RESULTS.md)")
    meta["platform_changes"] = meta.get("platform_changes", []) + [
        {"iteration": iteration, "platform": now}]
    return True


def check_resumable(run_dir: str, config: Config, seeds: int, seed: int,
                    seeds_held: tuple[int, int] | None = None) -> tuple[Config, dict]:
    """The stored config and config.json as stored; RunError unless the run directory
    holds this config, seeds, base seed and seed slice. Only `train_iters` and the
    preset's name may differ (EXTENDABLE)."""
    meta = read_meta(run_dir)
    stored, stored_seeds, stored_seed = parse_meta(run_dir, meta)
    diff = config_diff(stored, config, ignore=EXTENDABLE)
    if (stored_seeds, stored_seed) != (seeds, seed):
        diff.append(f"seeds, seed: {stored_seeds}, {stored_seed} -> {seeds}, {seed}")
    stored_slice = seed_slice(meta.get("seed_slice"), stored_seeds)
    if stored_slice != seeds_held:
        diff.append(f"seed_slice: {stored_slice} -> {seeds_held}")
    if diff:
        raise RunError(f"{run_dir}: the config differs from the run's "
                       f"({'; '.join(diff)}); only train_iters may change on resume")
    return stored, meta
