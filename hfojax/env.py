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
status codes (`hfojax.referee`).

Episode rules (`../shared/spec/HFO_DOMAIN.md`, "Episodes" and "One cycle" 4):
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

import chex
import jax
import jax.numpy as jnp
from flax import struct

from hfojax import actions, features, physics, referee, rewards
from hfojax.params import EnvParams, make_params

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
    collided_post: jax.Array
    touched: jax.Array  # bool: the agent has been within the kickable area
    kick_rewarded: jax.Array  # bool: the hand-crafted I_kick was given
    episode_return: jax.Array  # float32


RESET_DRAWS = 5  # U(0, 1) draws of a reset: ball x, ball y, offset, agent x, agent y


def reset_world(u, params: EnvParams, body) -> physics.World:
    """HFO's reset distribution from `RESET_DRAWS` U(0, 1) draws `u`; the body
    angle carries over (`body`)."""
    half_l, half_w = params.pitch_length / 2.0, params.pitch_width / 2.0
    ball = jnp.stack([
        (params.ball_x_min + (params.ball_x_max - params.ball_x_min) * u[0]) * half_l,
        params.ball_y_max * (2.0 * u[1] - 1.0) * half_w,
    ])
    n_offsets = len(AGENT_OFFSETS)
    index = jnp.minimum((u[2] * n_offsets).astype(jnp.int32), n_offsets - 1)
    offset = jnp.asarray(AGENT_OFFSETS, jnp.float32)[index]
    agent = ball + AGENT_SPREAD * (u[3:5] + offset)
    agent = jnp.stack([jnp.clip(agent[0], *AGENT_X_RANGE),
                       jnp.clip(agent[1], -AGENT_Y_MAX, AGENT_Y_MAX)])
    return physics.make_world(agent, body, ball, params)


def _new_episode(world: physics.World) -> EnvState:
    false = jnp.bool_(False)
    return EnvState(world=world, time=jnp.int32(0), untouched=jnp.int32(0), last_sent=false,
                    collided_ball=false, collided_post=false, touched=false,
                    kick_rewarded=false, episode_return=jnp.float32(0.0))


def observe(state: EnvState, params: EnvParams) -> jax.Array:
    """The 59 low-level features of a state."""
    return features.features(state.world, state.collided_ball, state.collided_post,
                             state.last_sent, params)


class HFOEnv:
    """HFO 1v0 with parametrised actions; `n_kinds` 3 (DASH, TURN, KICK) or 4 (+ TACKLE)."""

    def __init__(self, n_kinds: int = 3):
        self.n_kinds = n_kinds
        self.action_dim = actions.flat_dim(n_kinds)
        self.observation_dim = features.N_FEATURES

    @property
    def default_params(self) -> EnvParams:
        return make_params()

    def reset(self, key, params: EnvParams) -> tuple[jax.Array, EnvState]:
        """A new episode with a uniformly random body angle."""
        u = jax.random.uniform(key, (RESET_DRAWS + 1,))
        state = _new_episode(reset_world(u[1:], params, 360.0 * u[0] - 180.0))
        return observe(state, params), state

    def step(self, key, state: EnvState, action: actions.Action, params: EnvParams
             ) -> tuple[jax.Array, EnvState, jax.Array, jax.Array, jax.Array, dict[str, Any]]:
        """One cycle for an `Action`, or a flat actor output (see `hfojax.actions`)."""
        if not isinstance(action, actions.Action):
            chex.assert_shape(action, (self.action_dim,))
            action = actions.from_flat(action, self.n_kinds)
        # One RNG call per step: the cycle's draws, then a possible reset's.
        u = jax.random.uniform(key, (physics.N_DRAWS + RESET_DRAWS,))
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
        done = outcome != referee.IN_GAME

        kickable = features.library_kickable(world, params)
        kick_bonus = kickable & ~features.library_kickable(prev, params) & ~state.kick_rewarded
        touched = state.touched | near
        reward = rewards.reward(prev, world, goal=goal, kick_bonus=kick_bonus, touched=touched,
                                first=state.time == 0, done=done, params=params)
        stepped = EnvState(
            world=world, time=time.astype(jnp.int32), untouched=untouched.astype(jnp.int32),
            last_sent=sent, collided_ball=events.collided_ball, collided_post=events.collided_post,
            touched=touched, kick_rewarded=state.kick_rewarded | kick_bonus,
            episode_return=state.episode_return + reward)
        final_obs = observe(stepped, params)

        fresh = _new_episode(reset_world(u[physics.N_DRAWS:], params, world.body))
        next_state = jax.tree.map(lambda a, b: jnp.where(done, a, b), fresh, stepped)
        obs = jnp.where(done, observe(fresh, params), final_obs)
        info = {
            "final_observation": final_obs,
            "final_state": stepped,  # the state this step reached, before any auto-reset
            "outcome": outcome.astype(jnp.int32),
            "episode_length": time.astype(jnp.int32),
            "episode_return": stepped.episode_return,
            "invalid_action": invalid.astype(jnp.int32),
            "kicked": events.kicked,
        }
        terminated = goal | out
        return obs, next_state, reward, terminated, timeout, info
