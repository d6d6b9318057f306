"""Half Field Offense 1v0, "score on an empty goal", as a gymnax-style environment.

    env = HFOEnv()
    obs, state = env.reset(key, params)
    obs, state, reward, terminated, truncated, info = env.step(key, state, action, params)

`reset` and `step` are pure and jittable and `vmap` over episodes (and over a
batch of `EnvParams`). `step` auto-resets: when an episode ends, the returned
`obs` and `state` are those of a fresh episode, and `info["final_observation"]`
and `info["final_state"]` hold the observation and state the ending step
reached. A goal or an out of bounds is `terminated`; OUT_OF_TIME (the
untouched limit or `frames_per_trial`) is `truncated`. The outcome uses HFO's
status codes (`hfojax.env.referee`).

Episode rules (`docs/HFO_DOMAIN.md`, "Episodes" and "One cycle", step 4):
after each cycle the HFO referee checks GOAL, then OUT_OF_BOUNDS on the ball
position of the previous check, then OUT_OF_TIME. Departure from HFO, stated
as the spec asks: the server's extra cycle after an ending and HFO's three
no-op cycles after a reset are skipped, so an episode's first observation is
the reset state itself and its step counter starts at 0 there; with no touch
the untouched limit ends an episode after `untouched_time` + 1 steps, and no
episode lasts more than `frames_per_trial` + 1 steps.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from hfojax.env import actions, features, physics, referee, rewards, rng, spaces
from hfojax.env.xla_barrier import materialize
from hfojax.errors import InputError
from hfojax.env.params import EnvParams, make_params

# HFO's placement of an offense player not given the ball (HFO trainer).
AGENT_OFFSETS = ((-1, -1), (-1, 1), (1, 1), (1, -1), (0, 2), (0, -2), (-2, -2), (-2, 2),
                 (2, 2), (2, -2))
AGENT_SPREAD = 10.5  # m, 0.2 * 52.5
AGENT_X_RANGE = (-0.1, 52.5)
AGENT_Y_MAX = 27.2  # 0.8 * 34


@struct.dataclass
class EnvState:
    world: physics.World
    time: jax.Array  # int32: cycles since the episode's reset
    untouched: jax.Array  # int32: HFO's untouched counter
    last_sent: jax.Array  # bool: the agent library sent the previous command
    collided_ball: jax.Array  # bool: events of the step that produced this state
    collided_post: jax.Array  # bool: the player (not the ball) hit a post
    touched: jax.Array  # bool: the agent has been within the kickable area
    kick_rewarded: jax.Array  # bool: the shaped rewards' I_kick was given
    episode_return: jax.Array  # float32


RESET_DRAWS = 5  # U(0, 1) draws of a reset: ball x, ball y, offset, agent x, agent y


def reset_world(u, params: EnvParams, body) -> physics.World:
    """HFO's reset distribution from `RESET_DRAWS` U(0, 1) draws `u` ([RESET_DRAWS, ...]);
    the body angle carries over (`body`)."""
    half_l, half_w = params.pitch_length / 2.0, params.pitch_width / 2.0
    bx = (params.ball_x_min + (params.ball_x_max - params.ball_x_min) * u[0]) * half_l
    by = params.ball_y_max * (2.0 * u[1] - 1.0) * half_w
    n_offsets = len(AGENT_OFFSETS)
    index = jnp.minimum((u[2] * n_offsets).astype(jnp.int32), n_offsets - 1)
    ox, oy = (jnp.asarray(o, jnp.float32)[index] for o in zip(*AGENT_OFFSETS))
    ax = jnp.clip(bx + AGENT_SPREAD * (u[3] + ox), *AGENT_X_RANGE)
    ay = jnp.clip(by + AGENT_SPREAD * (u[4] + oy), -AGENT_Y_MAX, AGENT_Y_MAX)
    ball = physics.pair(bx, by)
    rest = jnp.zeros_like(ball)
    return physics.make_world(physics.pair(ax, ay), body, ball, params, player_vel=rest,
                              ball_vel=rest)


def _new_episode(world: physics.World) -> EnvState:
    false = jnp.bool_(False)
    return EnvState(world=world, time=jnp.int32(0), untouched=jnp.int32(0), last_sent=false,
                    collided_ball=false, collided_post=false, touched=false,
                    kick_rewarded=false, episode_return=jnp.float32(0.0))


def observe(state: EnvState, params: EnvParams) -> jax.Array:
    """The 59 low-level features of a state."""
    return features.features(state.world, state.collided_ball, state.collided_post,
                             state.last_sent, params)


def _transition(key_words, state: EnvState, action: actions.Action, params: EnvParams):
    """One cycle and HFO's referee, no reset: (state reached, reward, terminated,
    truncated, info, the reset's draws), of one episode or of a batch (every array's
    batch axes last: vectors [2, ...])."""
    # One draw of the key per step: the cycle's, then a possible reset's.
    u = rng.uniform(key_words, physics.N_DRAWS + RESET_DRAWS)
    prev = state.world
    command, sent, invalid = actions.to_command(prev, action, params)
    world, events = physics.cycle(u[:physics.N_DRAWS], prev, command, params)

    goal = referee.goal_side(prev.ball_pos, world.ball_pos, params) == 1
    out = ~goal & ~referee.in_hfo_area(prev.ball_pos, params)
    time = state.time + 1
    near = physics.norm(world.ball_pos - world.player_pos) < params.kickable_area
    untouched = jnp.where(near, 0, state.untouched + 1)
    timeout = ~goal & ~out & ((untouched > params.untouched_time) | (time > params.frames_per_trial))
    outcome = jnp.where(goal, referee.GOAL, jnp.where(
        out, referee.OUT_OF_BOUNDS, jnp.where(timeout, referee.OUT_OF_TIME, referee.IN_GAME)))

    first = state.time == 0
    kick_bonus = rewards.kick_bonus(features.library_kickable(world, params),
                                    features.library_kickable(prev, params), state.kick_rewarded,
                                    first, params)
    touched = state.touched | near
    reward = rewards.reward(prev, world, goal=goal, kick_bonus=kick_bonus, touched=touched,
                            first=first, done=outcome != referee.IN_GAME, params=params)
    stepped = EnvState(
        world=world, time=time.astype(jnp.int32), untouched=untouched.astype(jnp.int32),
        last_sent=sent, collided_ball=events.collided_ball, collided_post=events.player_post,
        touched=touched, kick_rewarded=state.kick_rewarded | kick_bonus,
        episode_return=state.episode_return + reward)
    info = {
        "outcome": outcome.astype(jnp.int32),
        "episode_length": time.astype(jnp.int32),
        "episode_return": stepped.episode_return,
        "invalid_action": invalid.astype(jnp.int32),
        "kicked": events.kicked,
    }
    return stepped, reward, goal | out, timeout, info, u[physics.N_DRAWS:]


def _step_env(key_words, state: EnvState, action: actions.Action, params: EnvParams):
    """`HFOEnv.step`: a transition, then HFO's reset where the episode ended (the body
    angle carries over, as in HFO)."""
    stepped, reward, terminated, truncated, info, u_reset = _transition(key_words, state,
                                                                       action, params)
    stepped, done = materialize((stepped, terminated | truncated))
    fresh = _new_episode(reset_world(u_reset, params, stepped.world.body))
    next_state = materialize(jax.tree.map(lambda a, b: jnp.where(done, a, b), fresh, stepped))
    info = {**info, "final_observation": observe(stepped, params),
            "final_state": stepped}  # the state this step reached, before any auto-reset
    return observe(next_state, params), next_state, reward, terminated, truncated, info


@jax.custom_batching.custom_vmap
def _step(key, state, action, params):
    return _step_env(rng.words(key), state, action, params)


@_step.def_vmap
def _step_batched(axis_size, in_batched, key, state, action, params):
    """`vmap` of a step over episodes, computed with the episodes on the last axis.

    XLA's CPU code for a batch of small vectors (a position's 2 components, the
    59 features) is several times faster with the batch as the minor,
    contiguous axis; the step's inputs and outputs keep the batch first.
    """
    key_batched, state_batched, action_batched, params_batched = in_batched

    def last(x, batched):  # the batch axis moved last, or added there
        return (jnp.moveaxis(x, 0, -1) if batched
                else jnp.broadcast_to(x[..., None], x.shape + (axis_size,)))

    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        key_words = rng.words(key)  # [W, B] for a batch of typed keys
        key_words = key_words if key_batched else last(key_words, False)
    else:
        key_words = last(key, key_batched)
    state, action = jax.tree.map(last, (state, action), (state_batched, action_batched))
    params = jax.tree.map(lambda x, b: x if not b else jnp.moveaxis(x, 0, -1), params,
                          params_batched)
    key_words, state, action = materialize((key_words, state, action))
    out = _step_env(key_words, state, action, params)
    out = jax.tree.map(lambda x: jnp.moveaxis(x, -1, 0), out)
    return out, jax.tree.map(lambda _: True, out)


class HFOEnv:
    """HFO 1v0 with parametrised actions; `n_kinds` 3 (DASH, TURN, KICK) or 4 (+ TACKLE).

    gymnax's `Environment` interface: `reset(key, params=None)` and
    `step(key, state, action, params=None)` (auto-reset) over `reset_env` and
    `step_env`, `default_params`, `action_space(params)` (the flat actor
    output, `hfojax.env.actions`, in physical units), `observation_space(params)`,
    `name` and `num_actions`.
    """

    def __init__(self, n_kinds: int = 3):
        self.n_kinds = n_kinds
        self.action_dim = actions.flat_dim(n_kinds)
        self.observation_dim = features.N_FEATURES

    @property
    def name(self) -> str:
        return "HFO-1v0"

    @property
    def num_actions(self) -> int:
        """Size of a flat action: the kinds' scores, then their parameters."""
        return self.action_dim

    @property
    def default_params(self) -> EnvParams:
        return make_params()

    def action_space(self, params: EnvParams | None = None):
        lo, hi = actions.bounds(self.n_kinds)
        return spaces.box(lo, hi, (self.action_dim,))

    def observation_space(self, params: EnvParams | None = None):
        return spaces.box(-1.0, 1.0, (self.observation_dim,))

    def _action(self, action) -> actions.Action:
        if isinstance(action, actions.Action):
            return action
        shape = jnp.shape(action)
        if shape != (self.action_dim,):
            raise InputError(
                f"HFOEnv.step: a flat action has shape {shape}, it must be ({self.action_dim},): "
                f"{self.n_kinds} kind scores, then the kinds' parameters (hfojax.env.actions)")
        return actions.from_flat(action, self.n_kinds)

    def reset_env(self, key, params: EnvParams) -> tuple[jax.Array, EnvState]:
        """A new episode with a uniformly random body angle."""
        u = rng.uniform(rng.words(key), RESET_DRAWS + 1)
        state = _new_episode(reset_world(u[1:], params, 360.0 * u[0] - 180.0))
        return observe(state, params), state

    def step_env(self, key, state: EnvState, action, params: EnvParams):
        """One cycle with no reset: (obs, state, reward, terminated, info), the time-out
        in `info["truncated"]`."""
        stepped, reward, terminated, truncated, info, _ = _transition(
            rng.words(key), state, self._action(action), params)
        return observe(stepped, params), stepped, reward, terminated, {**info,
                                                                      "truncated": truncated}

    def reset(self, key, params: EnvParams | None = None) -> tuple[jax.Array, EnvState]:
        return self.reset_env(key, self.default_params if params is None else params)

    def step(self, key, state: EnvState, action, params: EnvParams | None = None
             ) -> tuple[jax.Array, EnvState, jax.Array, jax.Array, jax.Array, dict[str, Any]]:
        """One cycle for an `Action`, or a flat actor output, with auto-reset."""
        params = self.default_params if params is None else params
        return _step(key, state, self._action(action), params)
