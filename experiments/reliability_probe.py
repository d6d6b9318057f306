"""Probe the `hfojax` command as a user would, apart from the tests: absurd sizes,
damaged and edited run files, killed writes, a diverging run, two Ctrl-Cs.

    python experiments/reliability_probe.py [--dir DIR]

Each case runs the installed command in a subprocess on a tiny config and passes
when it ends as a user should see it: no traceback, a one-line error (exit status 2)
where it refuses, nothing of the run's files lost or changed where it refuses, and
every absurd size refused within a minute. Prints one line per case and exits 1 if
any fails.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time

TINY = ("--preset", "tiny")  # every part of a run, in seconds (hfojax.learner.presets)


def sets(values: dict) -> list[str]:
    """Config fields as `--set name=JSON` arguments."""
    return [a for k, v in values.items() for a in ("--set", f"{k}={json.dumps(v)}")]


ENV = {**os.environ, "JAX_PLATFORMS": "cpu"}


def hfojax(*argv, limit_kib: int | None = None, timeout: float = 300):
    """(exit status, stdout, stderr, seconds) of `hfojax argv`."""
    cmd = [sys.executable, "-m", "hfojax", *argv]
    if limit_kib:
        cmd = ["sh", "-c", f'ulimit -v {limit_kib} && exec "$@"', "sh", *cmd]
    t = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, env=ENV, timeout=timeout)
    return done.returncode, done.stdout, done.stderr, time.perf_counter() - t


def snapshot(run_dir: str) -> dict:
    return {n: hashlib.sha256(open(os.path.join(run_dir, n), "rb").read()).hexdigest()
            for n in sorted(os.listdir(run_dir))}


def refused(code, _out, err, seconds, needle="", within=60.0) -> str | None:
    """Why a refusal is not as a user should see it (None: it is)."""
    lines = err.strip().splitlines()
    if "Traceback" in err:
        return "a traceback"
    if code != 2 or len(lines) != 1:
        return f"exit status {code}, {len(lines)} stderr lines: {err.strip()[:200]!r}"
    if needle not in lines[0]:
        return f"{needle!r} not in {lines[0]!r}"
    if seconds > within:
        return f"{seconds:.0f} s"
    return None


def damage(path: str, size: int = 4096) -> None:
    data = bytearray(open(path, "rb").read())
    mid = len(data) // 2
    data[mid:mid + size] = os.urandom(min(size, len(data) - mid))
    open(path, "wb").write(bytes(data))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dir", default=None, help="where to write (default: a temp dir)")
    args = parser.parse_args()
    root = args.dir or tempfile.mkdtemp(prefix="hfojax_probe_")
    os.makedirs(root, exist_ok=True)
    base = os.path.join(root, "base")
    if not os.path.exists(os.path.join(base, "checkpoint.msgpack")):
        code, _, err, _ = hfojax("train", "--agent", "ddpg", "--seeds", "2", "--out", base,
                                 *TINY)
        assert code == 0, err
    results = []

    def case(name, check):
        try:
            why = check()
        except subprocess.TimeoutExpired:
            why = "no answer within its time limit"
        results.append((name, why))
        print(f"{'pass' if why is None else 'FAIL'}  {name}" + (f": {why}" if why else ""),
              flush=True)

    def copy(name):
        path = os.path.join(root, name)
        shutil.rmtree(path, ignore_errors=True)
        return shutil.copytree(base, path)

    def new(name):
        path = os.path.join(root, name)
        shutil.rmtree(path, ignore_errors=True)
        return path

    # 1. sizes
    for label, values, seeds, limit in (
            ("1e9 envs and replay under an 8 GB address-space limit",
             {"n_envs": 10**9, "replay_capacity": 10**9}, 1, 8 * 2**20),
            ("a million seeds", {}, 10**6, None),
            ("hidden [10,000,000]", {"hidden": [10**7]}, 1, None),
            ("replay_capacity 1e9", {"replay_capacity": 10**9}, 1, None),
            ("replay_capacity 2^31", {"replay_capacity": 2**31}, 1, None)):
        out = new("size")
        case(f"size: {label}", lambda v=values, s=seeds, lim=limit, o=out: refused(
            *hfojax("train", "--agent", "ddpg", "--seeds", str(s), "--out", o,
                    *TINY, *sets(v), limit_kib=lim, timeout=90))
            or (f"{o} was written" if os.path.exists(o) else None))

    # 2. checkpoints
    def damaged_checkpoint():
        run = copy("damaged")
        damage(os.path.join(run, "checkpoint.msgpack"))
        code, _, err, _ = hfojax("evaluate", run, "--episodes", "4")
        if code != 0 or "corrupt" not in err or "previous version" not in err:
            return f"evaluate: exit {code}, {err.strip()[:200]!r}"
        code, out, err, _ = hfojax("train", "--resume", run, "--set", "train_iters=120")
        if code != 0 or "previous version" not in out + err or "Traceback" in err:
            return f"resume: exit {code}, {(out + err).strip()[-200:]!r}"
        return None

    def both_damaged():
        run = copy("both_damaged")
        for name in ("checkpoint.msgpack", "checkpoint.previous.msgpack"):
            damage(os.path.join(run, name))
        before = snapshot(run)
        why = refused(*hfojax("evaluate", run), needle="no verified earlier version")
        return why or (None if snapshot(run) == before else "the run's files changed")

    def killed_in_first_chunk():
        run = new("first_chunk")
        proc = subprocess.Popen([sys.executable, "-m", "hfojax", "train", "--agent", "ddpg",
                                 "--out", run, *TINY], env=ENV,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        for line in proc.stdout:
            if "compiling" in line:
                break
        proc.kill()
        proc.wait()
        code, out, err, _ = hfojax("train", "--resume", run)
        if code != 0 or "no checkpoint yet" not in out:
            return f"exit {code}, {(out + err).strip()[-200:]!r}"
        return None

    def killed_write():
        run = copy("killed_write")
        dead = subprocess.Popen(["true"])
        dead.wait()
        open(os.path.join(run, f"checkpoint.msgpack.tmp{dead.pid}"), "wb").write(b"\0" * 10**6)
        code, out, err, _ = hfojax("train", "--resume", run, "--set", "train_iters=120")
        left = [n for n in os.listdir(run) if ".tmp" in n]
        return None if code == 0 and not left else f"exit {code}, left {left}, {err[-200:]!r}"

    case("checkpoint: 4 KiB of random bytes in the latest", damaged_checkpoint)
    case("checkpoint: the latest and the previous damaged", both_damaged)
    case("checkpoint: killed in its first chunk, then --resume", killed_in_first_chunk)
    case("checkpoint: a killed write's temp file", killed_write)

    # 3. metrics.csv and the other files
    def edited(name, edit, needle, argv=("train", "--resume")):
        def check():
            run = copy(name)
            edit(run)
            before = snapshot(run)
            why = refused(*hfojax(*argv, run), needle=needle)
            return why or (None if snapshot(run) == before else "the run's files changed")
        return check

    def metrics_edit(fn):
        def edit(run):
            path = os.path.join(run, "metrics.csv")
            lines = open(path, "rb").read().split(b"\r\n")
            fn(lines)
            open(path, "wb").write(b"\r\n".join(lines))
        return edit

    def cell(column, value):
        def fn(lines):
            header = lines[0].split(b",")
            row = lines[1].split(b",")
            row[header.index(column)] = value
            lines[1] = b",".join(row)
        return fn

    def config_edit(field, value):
        def edit(run):
            path = os.path.join(run, "config.json")
            meta = json.load(open(path))
            (meta if field == "seeds" else meta["config"])[field] = value
            json.dump(meta, open(path, "w"))
        return edit

    case("metrics.csv: a garbled header", edited(
        "header", metrics_edit(lambda lines: lines.__setitem__(0, lines[0].replace(
            b"seed", b"sXed"))), "metrics.csv, line 1"))
    case("metrics.csv: nan in a cell", edited("nan", metrics_edit(cell(b"mean_return", b"nan")),
                                              "line 2"))
    case("metrics.csv: a blank cell", edited("blank", metrics_edit(cell(b"wall_s", b"")),
                                             "line 2"))
    case("metrics.csv: not UTF-8", edited("utf8m", metrics_edit(cell(b"goals", b"\xff")),
                                          "not UTF-8"))
    case("config.json: not UTF-8", edited("utf8c", lambda run: open(
        os.path.join(run, "config.json"), "wb").write(b'{"seeds": "\xe9"}'), "not UTF-8",
        argv=("evaluate",)))
    case("config.json: n_envs 8 -> 16", edited("n_envs", config_edit("n_envs", 16),
                                               "n_envs: 8 -> 16", argv=("evaluate",)))
    case("config.json: seeds 2 -> 3", edited("seeds", config_edit("seeds", 3),
                                             "seeds: 2 -> 3", argv=("evaluate",)))

    def diverging():
        run = new("diverging")
        code, out, err, _ = hfojax("train", "--agent", "ce", "--out", run,
                                   *TINY, *sets({"init_std": 1e30, "train_iters": 40}))
        metrics = os.path.join(run, "metrics.csv")
        rows = open(metrics).read() if os.path.exists(metrics) else ""
        if code != 3 or "non-finite" not in out + err or "nan" in rows or "Traceback" in err:
            return f"exit {code}, {(out + err).strip()[-200:]!r}"
        return None

    case("a diverging run (init_std 1e30)", diverging)

    # 4. what a user sees
    def two_ctrl_c():
        run = new("ctrl_c")
        proc = subprocess.Popen([sys.executable, "-m", "hfojax", "train", "--agent", "ddpg",
                                 "--out", run, *TINY, *sets({"train_iters": 10**6,
                                                      "chunk_iters": 10**5})],
                                env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
        for line in proc.stdout:
            if "compiled in" in line:
                break
        else:
            return "no 'compiled in' line"
        time.sleep(1)
        proc.send_signal(signal.SIGINT)
        time.sleep(1)
        t = time.perf_counter()
        proc.send_signal(signal.SIGINT)
        try:
            _, err = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            return "still running 30 s after the second Ctrl-C"
        seconds = time.perf_counter() - t
        if proc.returncode != 130 or "Traceback" in err or seconds > 10:
            return f"exit {proc.returncode} after {seconds:.0f} s, {err.strip()[-200:]!r}"
        return None

    case("two Ctrl-Cs in a long chunk", two_ctrl_c)
    failed = [name for name, why in results if why is not None]
    print(f"{len(results) - len(failed)} of {len(results)} cases pass ({root})")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
