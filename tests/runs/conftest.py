"""The runs layer's test fixtures: a saved run (a checkpoint of a fresh state), a trained
one (two chunks, with checksums and best models), and `Run.train` replaced by a recorder."""

from __future__ import annotations

import os

import numpy as np
import pytest

from hfojax.runs.files import METRICS
from hfojax.runs.metrics import METRIC_COLUMNS, append_metrics
from hfojax.runs.run import Run
from tests.runs.helpers import quiet, tiny_config


@pytest.fixture
def no_training(monkeypatch):
    """Run.train replaced by a recorder, so a CLI that wrongly accepts input trains nothing."""
    calls = []
    monkeypatch.setattr(Run, "train", lambda self, **kw: calls.append(self.config) or 0)
    return calls


@pytest.fixture(scope="session")
def saved_run(tmp_path_factory):
    """A run directory with a real checkpoint (of a fresh state: no training needed)."""
    run_dir = str(tmp_path_factory.mktemp("saved") / "run")
    run = Run(tiny_config("ddpg"), run_dir, 1)
    run.write_config()
    append_metrics(os.path.join(run_dir, METRICS), [{**{k: 0 for k in METRIC_COLUMNS}, "iteration": 40}])
    run.save(run.fresh_state(), 40, np.full(1, -1, np.int64))
    return run_dir


@pytest.fixture(scope="session")
def checked_run(tmp_path_factory):
    """Two chunks of the tiny DDPG config, 2 seeds (the quick preset's selection): its
    checkpoints of iterations 80 and 40 and best models, with their checksums."""
    run_dir = str(tmp_path_factory.mktemp("checked") / "run")
    assert Run(tiny_config("ddpg"), run_dir, 2).train(log=quiet) == 0
    return run_dir
