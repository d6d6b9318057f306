"""HFO's parametrised actions, the flat actor layout, and the agent library's rewrite.

Actions are `Action(kind, power, direction)` (the same record as a server
`Command`): DASH(power, direction), TURN(direction), KICK(power, direction),
TACKLE(direction), NOOP.

Flat layout (parametrised-action DDPG, Hausknecht and Stone 2016): the actor
outputs `n_kinds` scores, one per kind in the order DASH, TURN, KICK[, TACKLE],
then every parameter: dash power, dash direction, turn direction, kick power,
kick direction[, tackle direction]. The action played is the argmax of the
scores with that kind's parameters. `n_kinds` = 3 is the paper's and the
reference code's space (8 outputs); 4 adds TACKLE (10 outputs).

The agent library (librcsc) rewrites commands before the server sees them
(`docs/HFO_DOMAIN.md`, "The agent library's rewrite"): kick power clamped to
[0, 100]; a turn's moment multiplied by (1 + inertia_moment * speed) and
clamped to the server's range; no command at all for a KICK when the ball is
not kickable by the library's test, or while the player is frozen.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from hfojax.env import physics, rng
from hfojax.errors import InputError
from hfojax.env.features import library_kickable
from hfojax.env.params import EnvParams
from hfojax.env.physics import DASH, KICK, NOOP, TACKLE, TURN, Command

Action = Command
KIND_NAMES = ("DASH", "TURN", "KICK", "TACKLE", "NOOP")
PARAM_NAMES = ("dash_power", "dash_direction", "turn_direction", "kick_power",
               "kick_direction", "tackle_direction")
# (power index, direction index) of each kind in the parameter block; -1: none.
_PARAM_INDEX = {DASH: (0, 1), TURN: (-1, 2), KICK: (3, 4), TACKLE: (-1, 5)}


def n_params(n_kinds: int) -> int:
    return 5 if n_kinds == 3 else 6


def param_mask(n_kinds: int) -> np.ndarray:
    """[n_kinds, n_params] float32: 1 where a parameter belongs to the kind (its power and
    direction), 0 elsewhere; the multi-pass critic's masks (Bester et al. 2019, MP-DQN)."""
    mask = np.zeros((n_kinds, n_params(n_kinds)), np.float32)
    for kind in range(n_kinds):
        mask[kind, [i for i in _PARAM_INDEX[kind] if i >= 0]] = 1.0
    return mask


def flat_dim(n_kinds: int) -> int:
    """Size of the flat actor output: scores then parameters."""
    if n_kinds not in (3, 4):
        raise InputError(f"n_kinds = {n_kinds!r} must be 3 (DASH, TURN, KICK) or 4 (+ TACKLE)")
    return n_kinds + n_params(n_kinds)


def bounds(n_kinds: int, dash_power_min: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) of every flat output: scores in [-1, 1], each parameter's range.

    Dash power in [dash_power_min, 100] (the paper and reference code: 0; the
    HFO server accepts -100), kick power in [0, 100], directions in [-180, 180].
    """
    lo = [-1.0] * n_kinds + [dash_power_min, -180.0, -180.0, 0.0, -180.0, -180.0]
    hi = [1.0] * n_kinds + [100.0, 180.0, 180.0, 100.0, 180.0, 180.0]
    size = flat_dim(n_kinds)
    return np.asarray(lo[:size], np.float32), np.asarray(hi[:size], np.float32)


def denormalize(unit: jax.Array, n_kinds: int, dash_power_min: float = 0.0) -> jax.Array:
    """Map a flat output in [-1, 1] per entry to the bounds of `bounds`, affinely.

    Lets a learner work in normalised units (every output in [-1, 1], so the
    critic's inputs are of one scale) while the environment gets physical ones.
    """
    lo, hi = bounds(n_kinds, dash_power_min)
    return lo + (jnp.asarray(unit) + 1.0) * (0.5 * (hi - lo))


def normalize(flat: jax.Array, n_kinds: int, dash_power_min: float = 0.0) -> jax.Array:
    """The inverse of `denormalize`: a flat action in physical units to [-1, 1] per entry."""
    lo, hi = bounds(n_kinds, dash_power_min)
    return (jnp.asarray(flat) - lo) / (0.5 * (hi - lo)) - 1.0


def greedy_kind(flat: jax.Array, n_kinds: int) -> jax.Array:
    """Index (int32) of the highest-scoring discrete action, over the last axis."""
    return jnp.argmax(flat[..., :n_kinds], axis=-1).astype(jnp.int32)


def from_flat(flat: jax.Array, n_kinds: int) -> Action:
    """Map one flat actor output to an Action (argmax over the scores).

    Non-finite scores give kind -1, which the environment counts as invalid.
    """
    flat = jnp.asarray(flat, jnp.float32)
    scores, prm = flat[:n_kinds], flat[n_kinds:]
    kind = greedy_kind(flat, n_kinds)
    kind = jnp.where(jnp.all(jnp.isfinite(scores)), kind, -1)
    power = jnp.float32(0.0)
    direction = jnp.float32(0.0)
    for k in range(n_kinds):
        p_i, d_i = _PARAM_INDEX[k]
        if p_i >= 0:
            power = jnp.where(kind == k, prm[p_i], power)
        direction = jnp.where(kind == k, prm[d_i], direction)
    return Action(kind=kind, power=power, direction=direction)


def sample_flat(key, n_kinds: int, dash_power_min: float = 0.0) -> jax.Array:
    """A uniformly random flat output within the bounds (`hfojax.env.rng`'s draws of `key`)."""
    lo, hi = bounds(n_kinds, dash_power_min)
    return lo + rng.uniform(rng.words(key), lo.size) * (hi - lo)


def is_valid(action: Action):
    """A known kind whose used parameters are finite."""
    known = (action.kind >= DASH) & (action.kind <= NOOP)
    uses_power = (action.kind == DASH) | (action.kind == KICK)
    uses_dir = (action.kind >= DASH) & (action.kind <= TACKLE)
    finite = (~uses_power | jnp.isfinite(action.power)) & (~uses_dir | jnp.isfinite(action.direction))
    return known & finite


def to_command(world: physics.World, action: Action, params: EnvParams):
    """The command that reaches the server, whether it was sent, and validity.

    An invalid action (unknown kind, NaN or infinite parameter) becomes NOOP.
    With `params.agent_library` the librcsc rewrite applies (module docstring).
    """
    valid = is_valid(action)
    kind = jnp.where(valid, action.kind, NOOP).astype(jnp.int32)
    power = jnp.where(valid & jnp.isfinite(action.power), action.power, 0.0)
    direction = jnp.where(valid & jnp.isfinite(action.direction), action.direction, 0.0)
    lib = params.agent_library
    speed = physics.norm(world.player_vel)
    moment = jnp.clip(direction * (1.0 + params.inertia_moment * speed),
                      params.min_moment, params.max_moment)
    direction = jnp.where(lib & (kind == TURN), moment, direction)
    power = jnp.where(lib & (kind == KICK), jnp.clip(power, 0.0, 100.0), power)
    blocked = lib & (((kind == KICK) & ~library_kickable(world, params)) | (world.frozen > 0))
    kind = jnp.where(blocked, NOOP, kind)
    sent = (kind != NOOP) & (world.frozen <= 0)
    return (Command(kind=kind, power=power.astype(jnp.float32), direction=direction.astype(jnp.float32)),
            sent, ~valid)
