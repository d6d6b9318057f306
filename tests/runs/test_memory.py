"""Sizes: a run that cannot fit in the machine's memory is refused before anything is
allocated or compiled, naming its largest parts and their fields; what fails inside XLA is
one line naming the fields likely to blame."""

from __future__ import annotations

import resource
import subprocess
import sys
import time

import jax
import pytest

from hfojax import cli
from hfojax.errors import RunError
from hfojax.runs import memory
from hfojax.runs.run import Run
from tests.runs.helpers import ENV, one_line_error, quiet, tiny_config
from tests.tiny_runs import TINY, sets


ABSURD = [({"n_envs": 10**8, "replay_capacity": 7 * 10**8}, 1, "staging"),
          ({}, 10**6, "replay"),
          ({"hidden": [10**7]}, 1, "networks")]


@pytest.mark.parametrize("values, seeds, part", ABSURD)
def test_an_absurd_size_is_refused_at_once_naming_its_fields(values, seeds, part, tmp_path,
                                                            capsys):
    out = tmp_path / "out"
    argv = ["train", "--agent", "ddpg", "--seeds", str(seeds), "--out", str(out),
            *sets({**TINY, **values})]
    assert cli.main(argv) == 2
    line = one_line_error(capsys, "of memory, more than the ", silent=True)
    assert f"{part} " in line and memory.PART_FIELDS[part] in line, line
    assert "GB available" in line and "smaller" in line
    assert not out.exists()
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    assert cli.main(argv) == 2  # the first call also traced JAX's primitives once
    assert time.perf_counter() - t0 < 1.0
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - peak < 100_000  # KiB
    one_line_error(capsys, "of memory")


def test_the_address_space_limit_is_part_of_the_estimate(tmp_path, monkeypatch):
    monkeypatch.setattr(resource, "getrlimit", lambda _: (2 * 10**9, resource.RLIM_INFINITY))
    with pytest.raises(RunError, match=r"needs about 2\.2 GB of address space, more than the "
                                       r"2\.0 GB the address-space limit allows"):
        Run(tiny_config("ddpg"), str(tmp_path / "run"), 1).train(log=quiet)
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("values", [{"n_envs": 10**9, "replay_capacity": 10**9},
                                    {"n_envs": 10**8, "replay_capacity": 7 * 10**8}])
def test_an_absurd_size_under_an_address_space_limit_is_one_line(values, tmp_path):
    """The issue's probe: under an 8 GB address-space limit this hung on a lock, deaf to
    SIGTERM; now it is refused before anything is allocated."""
    limited = ["sh", "-c", f'ulimit -v {8 * 2**20} && exec "$@"', "sh"]  # KiB
    done = subprocess.run([*limited, sys.executable, "-m", "hfojax", "train", "--agent", "ddpg",
                           "--out", str(tmp_path / "out"), *sets({**TINY, **values})],
                          capture_output=True, text=True, env=ENV, timeout=60)
    assert done.returncode == 2 and done.stdout == "", done
    err = done.stderr.strip().splitlines()
    assert len(err) == 1 and "replay_capacity" in err[0], err
    assert not (tmp_path / "out").exists()


def test_an_error_inside_xla_is_one_line_naming_the_likely_fields(tmp_path, capsys,
                                                                  monkeypatch):
    def out_of_memory(self):
        raise jax.errors.JaxRuntimeError(
            "RESOURCE_EXHAUSTED: Out of memory while trying to allocate 8000000000 bytes.\n"
            "BufferAssignment OOM Debugging.")

    monkeypatch.setattr(Run, "fresh_state", out_of_memory)
    assert cli.main(["train", "--agent", "ddpg", "--out", str(tmp_path / "out"),
                     *sets(TINY)]) == 2
    line = one_line_error(capsys, "XLA failed: JaxRuntimeError: RESOURCE_EXHAUSTED: Out of "
                                  "memory while trying to allocate 8000000000 bytes.")
    assert "replay_capacity" in line and "n_envs" in line and "hidden" in line
