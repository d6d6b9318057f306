"""Curious Exploration's novelty model (the paper, section "Curious
Exploration"): the forward model P(s, a) -> (s', r), trained on
||P(s, a) - (s', r)||^2, its prediction error being the explorer's intrinsic
reward. The same functions serve RND (``novelty="rnd"``: f_hat(s') against a
fixed random f(s')) and ICM (``novelty="icm"``: the forward model's error in the
features of an inverse model), ALGORITHM.md's "swappable novelty".

Pure functions of a ``PredictorState`` pytree; the novelty module
(``hfojax.learner.networks.Predictor``, ``RandomNetworkDistillation`` or
``IntrinsicCuriosityModule``, each with ``error`` and ``loss`` methods of (obs, action,
next_obs, reward)) and ``PredictorHyper`` are
static arguments.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import chex
import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp
import optax


@dataclasses.dataclass(frozen=True)
class PredictorHyper:
    """Static optimiser settings of the predictor.

    Defaults are the authors' code: torch Adam defaults (lr 1e-3, betas
    0.9 / 0.999) after clipping the gradient's global norm at 10.
    """

    lr: float = 1e-3
    adam_b1: float = 0.9
    adam_b2: float = 0.999
    clip_norm: float = 10.0


@flax.struct.dataclass
class PredictorState:
    """Predictor parameters, Adam state and update count."""

    params: Any
    opt_state: Any
    step: jax.Array  # int32 scalar: number of completed updates


def make_predictor_optimizer(hyper: PredictorHyper) -> optax.GradientTransformation:
    """Global-norm clipping, then Adam, with the static settings of ``hyper``."""
    return optax.chain(
        optax.clip_by_global_norm(hyper.clip_norm),
        optax.adam(hyper.lr, b1=hyper.adam_b1, b2=hyper.adam_b2),
    )


def init_predictor(
    key: chex.PRNGKey,
    *,
    predictor: nn.Module,
    hyper: PredictorHyper,
    state_dim: int,
    action_dim: int,
) -> PredictorState:
    """Fresh predictor state."""
    obs = jnp.zeros((1, state_dim), jnp.float32)
    params = predictor.init(key, obs, jnp.zeros((1, action_dim), jnp.float32), obs,
                            jnp.zeros((1,), jnp.float32), method="loss")
    return PredictorState(
        params=params,
        opt_state=make_predictor_optimizer(hyper).init(params),
        step=jnp.zeros((), jnp.int32),
    )


def prediction_error(
    params: Any,
    obs: chex.Array,
    action: chex.Array,
    next_obs: chex.Array,
    reward: chex.Array,
    *,
    predictor: nn.Module,
) -> chex.Array:
    """The novelty model's error [B, K]: P(s, a) - concat(s', r) for the
    paper's forward model (K = state_dim + 1), f_hat(s') - f(s') for RND."""
    chex.assert_rank([obs, action, next_obs, reward], [2, 2, 2, 1])
    chex.assert_equal_shape([obs, next_obs])
    chex.assert_equal_shape_prefix([obs, action, reward], 1)
    return predictor.apply(params, obs, action, next_obs, reward, method="error")


def predictor_loss(
    params: Any,
    obs: chex.Array,
    action: chex.Array,
    next_obs: chex.Array,
    reward: chex.Array,
    *,
    predictor: nn.Module,
) -> chex.Array:
    """The novelty model's ``loss``: for the paper's forward model L_P = mean over the
    batch of ||P(s, a) - (s', r)||^2, the same of f_hat(s') - f(s') for RND
    (``networks.SquaredError``), ICM's own for ICM.

    The squared error is summed over the state_dim + 1 outputs; the authors'
    code (torch ``mse_loss``) averages over them instead, a constant factor
    state_dim + 1 smaller.
    """
    chex.assert_rank([obs, action, next_obs, reward], [2, 2, 2, 1])
    chex.assert_equal_shape_prefix([obs, action, next_obs, reward], 1)
    return predictor.apply(params, obs, action, next_obs, reward, method="loss")


def intrinsic_reward(
    params: Any,
    obs: chex.Array,
    action: chex.Array,
    next_obs: chex.Array,
    reward: chex.Array,
    *,
    predictor: nn.Module,
) -> chex.Array:
    """Intrinsic reward [B]: ||P(s, a) - (s', r)||_2, the un-squared L2 norm
    over the state_dim + 1 outputs, unnormalised (the authors' code; they
    compute it once, when the transition is collected)."""
    err = prediction_error(params, obs, action, next_obs, reward, predictor=predictor)
    return jnp.linalg.norm(err, axis=-1)


def predictor_update(
    state: PredictorState,
    batch: dict[str, chex.Array],
    reward: chex.Array,
    *,
    predictor: nn.Module,
    hyper: PredictorHyper,
) -> tuple[PredictorState, chex.Array]:
    """One Adam step on ``predictor_loss``; returns the loss before the step.

    ``batch`` has ``obs``, ``action``, ``next_obs`` (the DDPG batch layout);
    ``reward`` [B] is the extrinsic reward the predictor must forecast.
    """
    loss, grads = jax.value_and_grad(predictor_loss)(
        state.params, batch["obs"], batch["action"], batch["next_obs"], reward,
        predictor=predictor,
    )
    updates, opt_state = make_predictor_optimizer(hyper).update(
        grads, state.opt_state, state.params
    )
    return (
        PredictorState(
            params=optax.apply_updates(state.params, updates),
            opt_state=opt_state,
            step=state.step + 1,
        ),
        loss,
    )
