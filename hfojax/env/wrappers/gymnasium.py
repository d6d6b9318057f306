"""gym-soccer's tasks through Gymnasium: `hfojax/Soccer-v0` and `hfojax/SoccerEmptyGoal-v0`.

    import gymnasium, hfojax
    env = gymnasium.make("hfojax/Soccer-v0")                  # one episode at a time
    envs = gymnasium.make_vec("hfojax/Soccer-v0", num_envs=1024)  # one jitted call per step

gym-soccer (the HFO interface of Hausknecht and Stone 2016's and the MP-DQN
papers' code) poses HFO 1v0 with a parametrised action: `Tuple(Discrete(3),
Box([0, -180], [100, 180]), Box([-180], [180]), Box([0, -180], [100, 180]))`,
the kind (DASH, TURN, KICK), then the dash's power and direction, the turn's
direction, the kick's power and direction; only the chosen kind's parameters
are read. The observation is HFO's 59 low-level features. `Soccer-v0` pays
+1 for a goal and 0 otherwise (the paper's binary reward, at scale 1);
`SoccerEmptyGoal-v0` pays the hand-crafted reward (`hfojax.env.rewards`). A goal
or an out of bounds terminates an episode, HFO's time limits truncate it.

Both run `hfojax.HFOEnv`: `SoccerEnv` steps one episode per call,
`SoccerVectorEnv` a batch in one jitted call, NumPy in and out, with
Gymnasium's same-step autoreset (the returned observation of an ended episode
is the next one's first; `infos["final_obs"]` holds its last). Requires the
`gymnasium` extra; `hfojax` registers both ids when it is imported with
Gymnasium installed.
"""

from __future__ import annotations

import functools
from typing import Any

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from hfojax.env.actions import Action
from hfojax.env.environment import HFOEnv
from hfojax.env.params import REWARD_BINARY, REWARD_HAND_CRAFTED, make_params
from hfojax.env.physics import DASH, KICK, TURN

REWARDS = {"binary": dict(reward_kind=REWARD_BINARY, reward_scale=1.0),
           "hand_crafted": dict(reward_kind=REWARD_HAND_CRAFTED, reward_scale=5.0)}
IDS = {"hfojax/Soccer-v0": "binary", "hfojax/SoccerEmptyGoal-v0": "hand_crafted"}
N_KINDS = 3  # gym-soccer's DASH, TURN, KICK


def action_space() -> spaces.Tuple:
    """gym-soccer's action: (kind, [dash power, direction], [turn direction], [kick power, direction])."""
    f32 = np.float32
    return spaces.Tuple((spaces.Discrete(N_KINDS),
                         spaces.Box(np.array([0, -180], f32), np.array([100, 180], f32), dtype=f32),
                         spaces.Box(np.array([-180], f32), np.array([180], f32), dtype=f32),
                         spaces.Box(np.array([0, -180], f32), np.array([100, 180], f32), dtype=f32)))


def observation_space() -> spaces.Box:
    return spaces.Box(-1.0, 1.0, (59,), np.float32)


def _params(reward: str, overrides: dict[str, Any]):
    """The task's EnvParams, as device arrays (a call then passes no Python scalars)."""
    if reward not in REWARDS:
        raise ValueError(f"reward = {reward!r}: must be one of {sorted(REWARDS)}")
    return jax.tree.map(jnp.asarray, make_params(**{**REWARDS[reward], **overrides}))


def to_action(action, batch: int | None = None) -> Action:
    """An hfojax `Action` of NumPy arrays from gym-soccer actions (one, or `batch` of them stacked), with a
    one-line ValueError naming what is wrong: a missing part, a shape, a kind outside
    0-2, a parameter that is not finite."""
    if not isinstance(action, (tuple, list)) or len(action) != 4:
        raise ValueError("a gym-soccer action is a tuple (kind, [dash power, direction], "
                         f"[turn direction], [kick power, direction]); got {type(action).__name__}"
                         f" {action!r}"[:200])
    lead = () if batch is None else (batch,)
    kind = np.asarray(action[0])
    if kind.shape != lead or not np.issubdtype(kind.dtype, np.integer) and not np.all(
            kind == np.round(kind)):
        raise ValueError(f"action kind: an integer of shape {lead}, got {kind!r}"[:200])
    kind = kind.astype(np.int32)
    if np.any((kind < 0) | (kind >= N_KINDS)):
        raise ValueError(f"action kind {kind[(kind < 0) | (kind >= N_KINDS)][:4] if lead else kind}"
                         f" outside 0 (DASH), 1 (TURN), 2 (KICK)")
    parts = []
    for name, value, size in (("dash", action[1], 2), ("turn", action[2], 1),
                              ("kick", action[3], 2)):
        value = np.asarray(value, np.float32)
        if value.shape != lead + (size,):
            raise ValueError(f"action {name} parameters: shape {lead + (size,)}, got {value.shape}")
        parts.append(value)
    dash, turn, kick = parts
    chosen = np.stack([np.where(kind == DASH, dash[..., 0], np.where(kind == KICK, kick[..., 0], 0.0)),
                       np.where(kind == DASH, dash[..., 1], np.where(kind == TURN, turn[..., 0],
                                                                     kick[..., 1]))])
    if not np.all(np.isfinite(chosen)):
        raise ValueError("action parameters of the chosen kind must be finite, got "
                         f"{chosen[:, ~np.all(np.isfinite(chosen), axis=0)][:, :4].T.tolist()}")
    return Action(kind=kind, power=chosen[0], direction=chosen[1])


def _seed_key(seed: int | None, np_random: np.random.Generator) -> jax.Array:
    """A JAX key from Gymnasium's seed, or from the env's generator when none is given."""
    if seed is None:
        seed = int(np_random.integers(0, 2**31))
    return jax.random.PRNGKey(seed)


def _info(outcome, length, returns) -> dict[str, Any]:
    """HFO's status code of the step (`hfojax.env.referee`: IN_GAME 0, GOAL 1, OUT_OF_BOUNDS 3,
    OUT_OF_TIME 4), the episode's length and return so far."""
    return {"outcome": outcome, "episode_length": length, "episode_return": returns}


@functools.cache
def _programs(batch: int | None):
    """(reset(key, params), step(key, state, action, params)), jitted: one episode, or a
    batch vmapped over episodes; each carries its key."""
    env = HFOEnv(N_KINDS)

    def reset(key, params):
        key, k = jax.random.split(key)
        keys = k if batch is None else jax.random.split(k, batch)
        obs, state = (env.reset if batch is None else
                      jax.vmap(env.reset, in_axes=(0, None)))(keys, params)
        return key, obs, state

    def step(key, state, action, params):
        key, k = jax.random.split(key)
        keys = k if batch is None else jax.random.split(k, batch)
        obs, state, reward, term, trunc, info = (env.step if batch is None else jax.vmap(
            env.step, in_axes=(0, 0, 0, None)))(keys, state, action, params)
        small = (info["outcome"], info["episode_length"], info["episode_return"])
        return key, obs, state, reward, term, trunc, small, info["final_observation"]

    return jax.jit(reset), jax.jit(step)


class _Episodes:
    """The JAX side of both envs: a key and a state, reset and stepped by one jitted call."""

    def _start(self, batch: int | None, reward: str, params: dict[str, Any]) -> None:
        self.params = _params(reward, params)
        self._batch = batch
        self._reset, self._step = _programs(batch)
        self._key = self._state = None

    def _begin(self, seed: int | None):
        self._key, obs, self._state = self._reset(_seed_key(seed, self.np_random), self.params)
        return np.asarray(obs), {}

    def _advance(self, action):
        if self._state is None:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        self._key, obs, self._state, reward, term, trunc, small, final = self._step(
            self._key, self._state, to_action(action, self._batch), self.params)
        return obs, reward, term, trunc, _info(*(np.asarray(x) for x in small)), final


class SoccerEnv(_Episodes, gymnasium.Env):
    """One HFO 1v0 episode at a time, with gym-soccer's spaces (`hfojax.env.wrappers.gymnasium`)."""

    metadata = {"render_modes": []}

    def __init__(self, reward: str = "binary", **params: Any):
        self._start(None, reward, params)
        self.observation_space = observation_space()
        self.action_space = action_space()

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        return self._begin(seed)

    def step(self, action):
        obs, reward, term, trunc, info, final = self._advance(action)
        term, trunc = bool(term), bool(trunc)
        info = {k: v.item() for k, v in info.items()}
        # after an ending, the observation is the episode's last (HFOEnv.step has reset it)
        return np.asarray(final if term or trunc else obs), float(reward), term, trunc, info


class SoccerVectorEnv(_Episodes, VectorEnv):
    """`num_envs` HFO 1v0 episodes stepped in one jitted call, NumPy in and out."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(self, num_envs: int, reward: str = "binary", **params: Any):
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs = {num_envs!r}: must be an integer >= 1")
        self.num_envs = num_envs
        self._start(num_envs, reward, params)
        self.single_observation_space = observation_space()
        self.single_action_space = action_space()
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        return self._begin(seed)

    def step(self, actions):
        obs, reward, term, trunc, info, final = self._advance(actions)
        term, trunc = np.asarray(term), np.asarray(trunc)
        info.update(final_obs=np.asarray(final), _final_obs=term | trunc)
        return np.asarray(obs), np.asarray(reward), term, trunc, info


def register() -> None:
    """Register `hfojax/Soccer-v0` and `hfojax/SoccerEmptyGoal-v0` with Gymnasium."""
    for env_id, reward in IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(env_id, entry_point="hfojax.env.wrappers.gymnasium:SoccerEnv",
                               vector_entry_point="hfojax.env.wrappers.gymnasium:SoccerVectorEnv",
                               kwargs={"reward": reward})
