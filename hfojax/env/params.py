"""`EnvParams`: every physics constant and episode rule of the HFO 1v0 domain.

Defaults are HFO's setup as the paper ran it (`docs/HFO_DOMAIN.md`,
"Constants" and "Episodes"): the soccer server HFO builds (rcssserver 15.2.2 as
patched for HFO), default player type 0, noise on, the agent library's command
rewrite on, binary reward of scale 5, ball start x in [0, 0.2] of the half
field, `untouched_time` 100 and `frames_per_trial` 500.

Every field is a pytree leaf, so a batch of parameter sets can be `vmap`ped.
Build parameters with :func:`make_params` (validated) or
:func:`from_server_param` (from a golden file's header); the class constructor
itself does not validate, because flax rebuilds the dataclass with tracers.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import jax
import numpy as np
from flax import struct

from hfojax.errors import InputError

# Reward kinds (EnvParams.reward_kind, `hfojax.env.rewards`).
REWARD_BINARY = 0
REWARD_HAND_CRAFTED = 1
REWARD_EMPTY_GOAL = 2  # openai/gym-soccer's SoccerEmptyGoal-v0
REWARD_SCORE_GOAL = 3  # cycraig/gym-soccer's SoccerScoreGoal-v0


@struct.dataclass
class EnvParams:
    """Physics constants (server names) and HFO episode rules."""

    # --- ball (srv serverparam) ---
    ball_size: float = 0.085
    ball_decay: float = 0.94
    ball_speed_max: float = 3.0
    ball_accel_max: float = 2.7
    ball_rand: float = 0.05
    # --- player type 0 ---
    player_size: float = 0.3
    player_decay: float = 0.4
    player_speed_max: float = 1.05
    player_accel_max: float = 1.0
    player_rand: float = 0.1
    inertia_moment: float = 5.0
    dash_power_rate: float = 0.006
    kick_power_rate: float = 0.027
    kickable_margin: float = 0.7
    kick_rand: float = 0.1
    # --- command ranges ---
    min_moment: float = -180.0
    max_moment: float = 180.0
    min_dash_power: float = -100.0  # srv; rcssserver 19: 0
    max_dash_power: float = 100.0
    min_dash_angle: float = -180.0
    max_dash_angle: float = 180.0
    dash_angle_step: float = 45.0  # srv; rcssserver 19: 1
    side_dash_rate: float = 0.4
    back_dash_rate: float = 0.6  # srv; rcssserver 19: 0.7
    min_kick_power: float = -100.0  # server `minpower`
    max_kick_power: float = 100.0  # server `maxpower`
    # --- stamina model ---
    stamina_max: float = 8000.0
    stamina_inc_max: float = 45.0
    stamina_capacity: float = 130600.0  # < 0: unlimited (server convention)
    extra_stamina: float = 50.0
    effort_init: float = 1.0
    effort_min: float = 0.6
    effort_max: float = 1.0
    effort_dec_thr: float = 0.3
    effort_dec: float = 0.005
    effort_inc_thr: float = 0.6
    effort_inc: float = 0.01
    recover_init: float = 1.0
    recover_min: float = 0.5
    recover_dec_thr: float = 0.3
    recover_dec: float = 0.002
    # --- tackle ---
    tackle_dist: float = 2.0
    tackle_back_dist: float = 0.0
    tackle_width: float = 1.25
    tackle_exponent: float = 6.0
    tackle_cycles: int = 10
    tackle_power_rate: float = 0.027
    max_tackle_power: float = 100.0
    max_back_tackle_power: float = 0.0
    # --- field ---
    pitch_length: float = 105.0
    pitch_width: float = 68.0
    pitch_margin: float = 5.0
    goal_width: float = 14.02
    goal_post_radius: float = 0.06
    # --- noise: player_rand, ball_rand and kick_rand act only when True ---
    noise: bool = True
    # --- HFO episode rules ---
    ball_x_min: float = 0.0  # fraction of the half field length (52.5 m)
    ball_x_max: float = 0.2
    ball_y_max: float = 0.8  # |y| <= ball_y_max * 34 m
    untouched_time: int = 100
    frames_per_trial: int = 500
    # --- agent library (librcsc) command rewrite at the action boundary ---
    agent_library: bool = True
    library_kickable_margin: float = 0.055  # librcsc kickable = kickable_area - this
    # --- rewards ---
    reward_kind: int = REWARD_BINARY
    reward_scale: float = 5.0  # paper text; the authors' code: 1
    # --- features: proximity scale (HFO since Sept 2018: sqrt(52.5^2 + 68^2)) ---
    feature_max_dist: float = math.hypot(52.5, 68.0)

    @property
    def kickable_area(self):
        """player_size + ball_size + kickable_margin (1.085 m by default)."""
        return self.player_size + self.ball_size + self.kickable_margin

    @property
    def collision_dist(self):
        """Ball-player collision distance: player_size + ball_size."""
        return self.player_size + self.ball_size


# (field, low, high, low_open, high_open): the allowed range of each field.
_INF = float("inf")
_RANGES: dict[str, tuple[float, float, bool, bool]] = {
    **{f: (0.0, 1.0, False, False) for f in (
        "ball_decay", "player_decay", "ball_rand", "player_rand", "kick_rand",
        "side_dash_rate", "back_dash_rate", "effort_init", "effort_min", "effort_max",
        "effort_dec_thr", "effort_inc_thr", "recover_init", "recover_min",
        "recover_dec_thr")},
    **{f: (0.0, _INF, True, False) for f in (
        "ball_size", "ball_speed_max", "ball_accel_max", "player_size",
        "player_speed_max", "player_accel_max", "dash_power_rate", "kick_power_rate",
        "kickable_margin", "stamina_max", "tackle_dist", "tackle_width",
        "tackle_exponent", "pitch_length", "pitch_width", "goal_width",
        "reward_scale", "feature_max_dist")},
    **{f: (0.0, _INF, False, False) for f in (
        "inertia_moment", "stamina_inc_max", "extra_stamina", "effort_dec", "effort_inc",
        "recover_dec", "tackle_back_dist", "tackle_power_rate", "max_tackle_power",
        "max_back_tackle_power", "pitch_margin", "goal_post_radius", "dash_angle_step",
        "library_kickable_margin")},
    "stamina_capacity": (-_INF, _INF, True, True),
    "ball_x_min": (-1.0, 1.0, False, False),
    "ball_x_max": (-1.0, 1.0, False, False),
    "ball_y_max": (0.0, 1.0, False, False),
    "untouched_time": (1, 1_000_000, False, False),
    "frames_per_trial": (1, 1_000_000, False, False),
    "tackle_cycles": (0, 1_000_000, False, False),
    "reward_kind": (REWARD_BINARY, REWARD_SCORE_GOAL, False, False),
    "min_moment": (-360.0, 0.0, False, False),
    "max_moment": (0.0, 360.0, False, False),
    "min_dash_power": (-_INF, 0.0, False, False),
    "max_dash_power": (0.0, _INF, True, False),
    "min_dash_angle": (-180.0, 0.0, False, False),
    "max_dash_angle": (0.0, 180.0, False, False),
    "min_kick_power": (-_INF, 0.0, False, False),
    "max_kick_power": (0.0, _INF, True, False),
}
_INT_FIELDS = ("untouched_time", "frames_per_trial", "tackle_cycles", "reward_kind")
_BOOL_FIELDS = ("noise", "agent_library")


def _is_concrete(value: Any) -> bool:
    return not isinstance(value, jax.core.Tracer)


def validate(params: EnvParams) -> EnvParams:
    """Raise an `InputError` naming the first field outside its allowed range.

    Works on a single parameter set or a batch (every element is checked).
    """
    for name, (lo, hi, lo_open, hi_open) in _RANGES.items():
        value = getattr(params, name)
        if not _is_concrete(value):
            continue
        arr = np.asarray(value, dtype=np.float64)
        bad = ~np.isfinite(arr)
        below = arr <= lo if lo_open else arr < lo
        above = arr >= hi if hi_open else arr > hi
        if np.any(bad | below | above):
            left, right = "(" if lo_open else "[", ")" if hi_open else "]"
            raise InputError(
                f"EnvParams.{name} = {value!r} is outside its allowed range {left}{lo}, {hi}{right}")
    if _is_concrete(params.ball_x_min) and np.any(
            np.asarray(params.ball_x_min) >= np.asarray(params.ball_x_max)):
        raise InputError(
            f"EnvParams.ball_x_min = {params.ball_x_min!r} must be < ball_x_max = "
            f"{params.ball_x_max!r}: the ball start region is empty")
    if _is_concrete(params.effort_min) and np.any(
            np.asarray(params.effort_min) > np.asarray(params.effort_max)):
        raise InputError("EnvParams.effort_min must be <= effort_max")
    for name in _INT_FIELDS:
        value = getattr(params, name)
        if _is_concrete(value) and np.any(np.asarray(value) != np.round(np.asarray(value))):
            raise InputError(f"EnvParams.{name} = {value!r} must be an integer")
    for name in _BOOL_FIELDS:
        value = getattr(params, name)
        if _is_concrete(value) and np.asarray(value).dtype != np.bool_:
            raise InputError(f"EnvParams.{name} = {value!r} must be True or False")
    return params


_FIELDS = {f.name for f in dataclasses.fields(EnvParams)}


def make_params(**overrides: Any) -> EnvParams:
    """HFO's defaults with `overrides`, validated; unknown names raise `InputError`."""
    unknown = sorted(set(overrides) - _FIELDS)
    if unknown:
        raise InputError(f"unknown EnvParams field(s): {', '.join(unknown)}")
    return validate(EnvParams(**overrides))


# server_param name -> EnvParams field, where the names differ.
_SERVER_NAMES = {
    "minmoment": "min_moment",
    "maxmoment": "max_moment",
    "minpower": "min_kick_power",
    "maxpower": "max_kick_power",
}


def from_server_param(server_param: Mapping[str, Any], **overrides: Any) -> EnvParams:
    """EnvParams from a golden file header's `server_param` (player type 0).

    Noise follows the server's rand values (off when all are 0); the agent
    library rewrite is off, since the recordings sent raw commands.
    """
    values: dict[str, Any] = {}
    for key, value in server_param.items():
        name = _SERVER_NAMES.get(key, key)
        if name in _FIELDS and isinstance(value, (int, float)):
            values[name] = type(getattr(EnvParams(), name))(value)
    rands = [float(server_param.get(k, 0.0)) for k in ("player_rand", "ball_rand", "kick_rand")]
    values["noise"] = any(r > 0 for r in rands)
    values["agent_library"] = False
    values.update(overrides)
    return make_params(**values)
