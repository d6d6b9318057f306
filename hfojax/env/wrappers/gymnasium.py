"""gym-soccer's tasks through Gymnasium: `hfojax/Soccer-v0`, `hfojax/SoccerEmptyGoal-v0` and
`hfojax/SoccerScoreGoal-v0`.

    import gymnasium, hfojax
    env = gymnasium.make("hfojax/SoccerScoreGoal-v0")          # one episode at a time
    envs = gymnasium.make_vec("hfojax/Soccer-v0", num_envs=1024)  # one jitted call per step

gym-soccer (the HFO interface of Hausknecht and Stone 2016's and the MP-DQN
papers' code) poses HFO 1v0 with a parametrised action: `Tuple(Discrete(3),
Box([0, -180], [100, 180]), Box([-180], [180]), Box([0, -180], [100, 180]))`,
the kind (DASH, TURN, KICK), then the dash's power and direction, the turn's
direction, the kick's power and direction; only the chosen kind's parameters
are read. `step` takes that tuple, or the flat action gym-soccer's own `step`
reads by index (cycraig/gym-soccer at a65f514, gym_soccer/envs/soccer_env.py,
`_take_action`): `action[0]` the kind, `action[1:3]` the dash's power and direction,
`action[3]` the turn's direction, `action[4:6]` the kick's power and direction, later
entries ignored (MP-DQN's `pad_action` builds 7 numbers); the vector env takes a
batch of either, the flat one as an array `(num_envs, >= 6)`. The observation is
HFO's 59 low-level features, a writable float32 array. Each id pays its namesake's
reward (`hfojax.env.rewards`): `Soccer-v0` +1 for a goal (openai/gym-soccer's
soccer_env.py), `SoccerEmptyGoal-v0` openai/gym-soccer's shaped reward
(soccer_empty_goal.py), `SoccerScoreGoal-v0` cycraig/gym-soccer's, which is Hausknecht
and Stone's (soccer_score_goal.py); `reward="hand_crafted"` gives hfojax's own
hand-crafted reward (the learner's `ddpg-shaped`). A goal or an out of bounds
terminates an episode, HFO's time limits truncate it; `info["status"]` names the
step's HFO status as gym-soccer's `info` does ('IN_GAME', 'GOAL', 'OUT_OF_BOUNDS',
'OUT_OF_TIME').

Both run `hfojax.HFOEnv`: `SoccerEnv` steps one episode per call (and draws it with
`render_mode="rgb_array"`, `hfojax.env.render`), `SoccerVectorEnv` a batch in one jitted
call, NumPy in and out, with Gymnasium's same-step autoreset (the returned observation
of an ended episode is the next one's first; `infos["final_obs"]`, read-only, holds its
last). Requires the `gymnasium` extra; `hfojax` registers the ids when it is imported
with Gymnasium installed.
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
from hfojax.env.params import (REWARD_BINARY, REWARD_EMPTY_GOAL, REWARD_HAND_CRAFTED,
                               REWARD_SCORE_GOAL, make_params)
from hfojax.env.physics import DASH, KICK, TURN
from hfojax.env.referee import OUTCOME_NAMES

REWARDS = {"binary": dict(reward_kind=REWARD_BINARY, reward_scale=1.0),
           "hand_crafted": dict(reward_kind=REWARD_HAND_CRAFTED, reward_scale=5.0),
           "empty_goal": dict(reward_kind=REWARD_EMPTY_GOAL, reward_scale=5.0),
           "score_goal": dict(reward_kind=REWARD_SCORE_GOAL, reward_scale=5.0)}
IDS = {"hfojax/Soccer-v0": "binary", "hfojax/SoccerEmptyGoal-v0": "empty_goal",
       "hfojax/SoccerScoreGoal-v0": "score_goal"}
N_KINDS = 3  # gym-soccer's DASH, TURN, KICK
FLAT_MIN = 6  # a flat action's entries gym-soccer reads: kind, dash (2), turn, kick (2)
# by HFO code; Python strings (a batch's lookup copies pointers, not 19 characters each)
STATUS = np.array([OUTCOME_NAMES[code] for code in range(len(OUTCOME_NAMES))], dtype=object)
RENDER_MODES = ["rgb_array"]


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


def _parts(action, lead: tuple[int, ...]):
    """(kind, dash, turn, kick) of a tuple action, or of a flat one read by index as
    gym-soccer's `_take_action` reads it (`action[1:3]`, `action[3]`, `action[4:6]`)."""
    if isinstance(action, (tuple, list)) and len(action) == 4 and np.ndim(action[1]) == len(lead) + 1:
        return action
    try:
        flat = np.asarray(action, np.float32)
    except (TypeError, ValueError):
        flat = None
    if flat is None or flat.ndim != len(lead) + 1 or flat.shape[:-1] != lead or flat.shape[-1] < FLAT_MIN:
        got = f"shape {flat.shape}" if flat is not None else repr(action)
        shape = "(" + "".join(f"{n}, " for n in lead) + f">= {FLAT_MIN}" + ("," if not lead else "") + ")"
        raise ValueError(
            "a gym-soccer action is a tuple (kind, [dash power, direction], [turn direction], "
            f"[kick power, direction]) or a flat array of shape {shape} (kind, dash power, dash "
            f"direction, turn direction, kick power, kick direction, ...); got "
            f"{type(action).__name__} {got}"[:300])
    return flat[..., 0], flat[..., 1:3], flat[..., 3:4], flat[..., 4:6]


def to_action(action, batch: int | None = None) -> Action:
    """An hfojax `Action` of NumPy arrays from gym-soccer actions (one, or `batch` of them
    stacked), tuples or flat arrays (`_parts`), with a one-line ValueError naming what is
    wrong: a missing part, a shape, a kind outside 0-2, a parameter that is not finite."""
    lead = () if batch is None else (batch,)
    action = _parts(action, lead)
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
    """HFO's status of the step, as its code (`hfojax.env.referee`: IN_GAME 0, GOAL 1,
    OUT_OF_BOUNDS 3, OUT_OF_TIME 4) and as gym-soccer's `info["status"]` names it
    (cycraig/gym-soccer at a65f514, soccer_env.py, `STATUS_LOOKUP`), the episode's length
    and return so far."""
    return {"outcome": outcome, "status": STATUS[outcome], "episode_length": length,
            "episode_return": returns}


@functools.cache
def _programs(batch: int | None, drawn: bool = False):
    """(reset(key, params), step(key, state, action, params)), jitted: one episode, or a
    batch vmapped over episodes; each carries its key. A `drawn` episode's step also returns
    the state it reached before any reset (what `render` draws after an ending)."""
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
        final = (info["final_observation"],) + ((info["final_state"],) if drawn else ())
        return key, obs, state, reward, term, trunc, small, final

    return jax.jit(reset), jax.jit(step)


class _Episodes:
    """The JAX side of both envs: a key and a state, reset and stepped by one jitted call."""

    def _start(self, batch: int | None, reward: str, params: dict[str, Any],
               drawn: bool = False) -> None:
        self.params = _params(reward, params)
        self._batch = batch
        self._reset, self._step = _programs(batch, drawn)
        self._key = self._state = None

    def _begin(self, seed: int | None):
        self._key, obs, self._state = self._reset(_seed_key(seed, self.np_random), self.params)
        return np.array(obs), {}

    def _advance(self, action):
        if self._state is None:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        self._key, obs, self._state, reward, term, trunc, small, final = self._step(
            self._key, self._state, to_action(action, self._batch), self.params)
        return obs, reward, term, trunc, _info(*(np.asarray(x) for x in small)), final


class SoccerEnv(_Episodes, gymnasium.Env):
    """One HFO 1v0 episode at a time, with gym-soccer's spaces (`hfojax.env.wrappers.gymnasium`);
    `render_mode="rgb_array"` draws the episode's state with `hfojax.env.render`."""

    metadata = {"render_modes": RENDER_MODES, "render_fps": 10}  # an HFO cycle is 100 ms

    def __init__(self, reward: str = "binary", render_mode: str | None = None, **params: Any):
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode = {render_mode!r}: this env draws 'rgb_array' "
                             "(hfojax.env.render) or nothing (None)")
        self.render_mode = render_mode
        self._start(None, reward, params, drawn=render_mode is not None)
        self.observation_space = observation_space()
        self.action_space = action_space()
        self._shown = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        out = self._begin(seed)
        self._shown = self._state
        return out

    def step(self, action):
        obs, reward, term, trunc, info, final = self._advance(action)
        term, trunc = bool(term), bool(trunc)
        info = {k: np.asarray(v).item() for k, v in info.items()}  # Python scalars and str
        # after an ending, the observation is the episode's last (HFOEnv.step has reset it)
        ended = term or trunc
        if self.render_mode is not None:
            self._shown = final[1] if ended else self._state
        return np.array(final[0] if ended else obs), float(reward), term, trunc, info

    def render(self):
        """The state the last reset or step reached, as an RGB array (height, width, 3)."""
        if self.render_mode is None:
            raise ValueError("render(): make the env with render_mode='rgb_array', e.g. "
                             "gymnasium.make(id, render_mode='rgb_array')")
        if self._shown is None:
            raise gymnasium.error.ResetNeeded("call reset() before render()")
        from hfojax.env.render import render_rgb

        return render_rgb(jax.device_get(self._shown), jax.device_get(self.params))


class SoccerVectorEnv(_Episodes, VectorEnv):
    """`num_envs` HFO 1v0 episodes stepped in one jitted call, NumPy in and out."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(self, num_envs: int, reward: str = "binary", render_mode: str | None = None,
                 **params: Any):
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs = {num_envs!r}: must be an integer >= 1")
        if render_mode is not None:
            raise ValueError(f"render_mode = {render_mode!r}: the vector env does not draw; "
                             "gymnasium.make(id, render_mode='rgb_array') draws one episode")
        self.render_mode = None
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
        obs, reward, term, trunc, info, (final,) = self._advance(actions)
        term, trunc = np.asarray(term), np.asarray(trunc)
        info.update(final_obs=np.asarray(final), _final_obs=term | trunc)  # read-only: no copy
        return np.array(obs), np.asarray(reward), term, trunc, info


def register() -> None:
    """Register `hfojax/Soccer-v0`, `hfojax/SoccerEmptyGoal-v0` and `hfojax/SoccerScoreGoal-v0`
    with Gymnasium."""
    for env_id, reward in IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(env_id, entry_point="hfojax.env.wrappers.gymnasium:SoccerEnv",
                               vector_entry_point="hfojax.env.wrappers.gymnasium:SoccerVectorEnv",
                               kwargs={"reward": reward})
