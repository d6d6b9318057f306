"""`hfojax evaluate`: greedy test episodes of a run's exploiters, written to evaluation.json."""

from __future__ import annotations

import json
import os

import jax
import jax.numpy as jnp

from hfojax.errors import INT32_MAX, device_errors, require_int
from hfojax.learner.evaluation import evaluate_seeds
from hfojax.runs.files import EVALUATION, atomic_write, remove_stale_temps
from hfojax.runs.run import Run


PER_SEED = ("success_rate", "steps_to_goal", "shares")  # an evaluation file's lists, by seed


def per_seed_lists(per_seed: list[dict]) -> dict:
    """An evaluation file's per-seed lists (`PER_SEED`) of each seed's result
    (`hfojax.learner.evaluation.result_of`)."""
    return {k: [r[k] for r in per_seed] for k in PER_SEED}


def evaluate_run(run_dir: str, episodes: int, seed: int = 1234, model: str = "last") -> dict:
    """Greedy test episodes of every seed's exploiter (`Run.exploiters`), all seeds in one
    program; writes evaluation.json or evaluation_best.json. Both models play the same
    test episodes' keys (seed s: PRNGKey(seed + s), s numbered as in the whole run where
    the run is a seed slice), unlike the selection's."""
    # checked before the checkpoint is read (make_episodes checks episodes again, later)
    episodes = require_int("episodes", episodes, 1, INT32_MAX)
    seed = require_int("seed", seed, 0, 2**32 - 1)
    run = Run.open(run_dir)
    # the goal episodes' steps are summed in an int32; seed s plays from PRNGKey(seed + s)
    require_int("episodes", episodes, 1, INT32_MAX // run.config.staging_window)
    require_int("seed", seed, 0, 2**32 - run.total_seeds)
    remove_stale_temps(run_dir)
    with device_errors("--episodes, hidden, seeds"):
        actors, it, extra = run.exploiters(model)
        keys = jnp.stack([jax.random.PRNGKey(seed + run.first_seed + s)
                          for s in range(run.seeds)])
        per_seed = evaluate_seeds(actors, run.config, keys, episodes)
    result = {"model": model, "iteration": it, "episodes": episodes,
              **per_seed_lists(per_seed), **extra}
    atomic_write(os.path.join(run_dir, EVALUATION[model]), json.dumps(result, indent=1).encode())
    return result
