"""Greedy test episodes of the exploiter (hfojax.learner.evaluation)."""

import jax
import jax.numpy as jnp

from hfojax.learner import evaluation
from hfojax.learner.presets import make_config
from hfojax.learner.train import Learner

# The paper's P-DDPG, so that an actor's parameters are the policy's.
P_DDPG = {"learner": "p-ddpg"}


def test_evaluate_reports_rates_under_the_files_keys():
    cfg = make_config("tiny", "ddpg", **P_DDPG)
    state = Learner(cfg).init(jax.random.PRNGKey(0))
    result = evaluation.evaluate(state.exploiter.actor_params, cfg, jax.random.PRNGKey(1), 20)
    assert set(result) == set(evaluation.RESULT_KEYS.values())
    assert result["episodes"] == 20
    assert 0.0 <= result["success_rate"] <= 1.0
    assert abs(sum(result["shares"].values()) - 1.0) < 1e-6


def test_evaluate_seeds_equals_one_seed_at_a_time():
    """Seeds play one after another (lax.map). Played vmapped, the quick study's
    hand-crafted rounds tested 0.922 0.534 0.879 0.794 0.790 where each alone
    gives 0.921 0.534 0.875 0.796 0.793."""
    cfg = make_config("tiny", "ddpg", **P_DDPG)
    trainer = Learner(cfg)
    actors = [trainer.init(jax.random.PRNGKey(s)).exploiter.actor_params for s in (0, 1)]
    keys = jnp.stack([jax.random.PRNGKey(7), jax.random.PRNGKey(8)])
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *actors)
    assert evaluation.evaluate_seeds(stacked, cfg, keys, 20) == [
        evaluation.evaluate(a, cfg, k, 20) for a, k in zip(actors, keys)]
