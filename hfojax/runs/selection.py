"""The best model: the reference code's model selection after each chunk, kept in
best.msgpack (each seed's best exploiter actor so far, its success and iteration)."""

from __future__ import annotations

import os
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from hfojax.env.referee import GOAL
from hfojax.errors import RunError
from hfojax.learner.evaluation import seeds_episodes
from hfojax.learner.train import Learner, select_rows
from hfojax.runs import serialize
from hfojax.runs.checkpoints import Checkpoints
from hfojax.runs.checksums import CheckedFiles, note
from hfojax.runs.files import BEST
from hfojax.runs.sharding import Placement

SELECT_STREAM = 0x5E1EC7  # folded into the base seed: selection keys apart from training's


class Selection:
    """The best model of the run whose files are `checkpoints`, trained by `learner`;
    `state_shapes`: a callable giving its training state's ShapeDtypeStructs; `split`: a
    key's split into the run's seeds' keys; `placement`: where the run's seeds live (the
    best actors are kept there, the rest on the host)."""

    def __init__(self, learner: Learner, checkpoints: Checkpoints, state_shapes: Callable,
                 split: Callable, placement: Placement):
        self.learner, self.checkpoints, self.state_shapes = learner, checkpoints, state_shapes
        self.split, self.placement = split, placement
        self.config, self.seeds, self.seed = checkpoints.config, checkpoints.seeds, checkpoints.seed
        if self.config.select_episodes:
            self._select_episodes = seeds_episodes(self.config, self.config.select_episodes)

    def policy_params(self, state):
        """Every seed's greedy exploiter (`Learner.policy_params`), leading seed axis."""
        return jax.vmap(lambda agent: self.learner.policy_params(agent))(state.exploiter)

    def fresh(self, state) -> dict:
        """No selection yet: success -1, so the first selection keeps its actor."""
        return _best(jax.tree.map(jnp.copy, self.policy_params(state)),
                     np.full(self.seeds, -1.0, np.float32), np.full(self.seeds, -1, np.int64), 0)

    def select(self, state, iteration: int, best: dict) -> tuple[dict, np.ndarray]:
        """The reference code's model selection: `select_episodes` greedy episodes per
        seed (keys from the base seed and the iteration, not the test's); a seed keeps
        the new actor when it scores at least as often as its best so far (ties: the
        later, more trained one). Returns the new best and this selection's success."""
        key = jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(self.seed), SELECT_STREAM),
                                 iteration)
        current = self.policy_params(state)
        counts = self._select_episodes(self.placement.pad(self.split(key)),
                                       self.learner.params, current)
        success = (self.placement.to_host(counts["outcomes"])[:, GOAL]
                   / self.config.select_episodes).astype(np.float32)
        better = success >= best["success"]
        actor_params = select_rows(self.placement.pad(jnp.asarray(better)), current,
                                   best["actor_params"])
        return _best(actor_params, np.where(better, success, best["success"]),
                     np.where(better, iteration, best["iteration"]), iteration), success

    def save(self, best: dict) -> None:
        """best.msgpack, its actors gathered to the host (every process calls this)."""
        host = {**best, "actor_params": self.placement.to_host(best["actor_params"])}
        self.checkpoints.write(BEST, serialize.to_chunks(host), best["last_iteration"])

    def copy(self, source: str, log: Callable[[str], None] = note) -> None:
        """`source` (another run's best model file), read verified, as this run's best.msgpack."""
        data, record, _ = CheckedFiles(os.path.dirname(source)).read(os.path.basename(source),
                                                                     log)
        self.checkpoints.write(BEST, data, record.get("iteration", 0))

    def load(self, log: Callable[[str], None] = note) -> dict:
        """best.msgpack (each seed's best actor), verified; RunError if the run has none or
        no good version of it."""
        run_dir = self.checkpoints.run_dir
        if not self.config.select_episodes:
            raise RunError(f"{run_dir!r} keeps no best model (Config.select_episodes = 0)")
        if not self.checkpoints.files.exists(BEST):
            raise RunError(f"{run_dir!r} has no best model yet ({BEST})")
        target = _best(jax.eval_shape(self.policy_params, self.state_shapes()),
                       np.zeros(self.seeds, np.float32), np.zeros(self.seeds, np.int64), 0)
        best = self.checkpoints.restore(BEST, target, log)
        best["actor_params"] = self.placement.place_rows(
            jax.tree.map(jnp.asarray, best["actor_params"]))
        return best


def _best(actor_params, success, iteration, last_iteration) -> dict:
    """best.msgpack's record: each seed's kept actor (its `Learner.policy_params`: with
    MP-DQN the actor and the critic that picks the kind), its selection success and
    iteration, and the iteration of the last selection."""
    return {"actor_params": actor_params, "success": np.asarray(success, np.float32),
            "iteration": np.asarray(iteration, np.int64),
            "last_iteration": np.int64(last_iteration)}
