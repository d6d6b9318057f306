"""Parametrised-action DDPG for one agent (Hausknecht & Stone 2016).

The actor outputs ``n_kinds`` discrete-action scores followed by all the
continuous parameters, unbounded; the critic scores the whole flat output.
Bounds are kept by inverting the critic's action gradients (Hausknecht &
Stone 2016, "Deep reinforcement learning in parameterized action space"),
and the critic regresses the mixed Monte Carlo / TD target (Hausknecht &
Stone 2016b, "On-policy vs. off-policy updates for deep reinforcement
learning").

With a multi-pass critic (``networks.MultiPassCritic``; Bester, Cloete &
Sodhi 2019, MP-DQN, an option beside the paper's learner) the actor outputs
only the parameters x(s), the critic one Q_k(s, x_k) per kind, and the greedy
kind is argmax_k Q_k(s, x(s)) (``policy``): the discrete choice follows the
critic at once instead of through the actor's scores.

Everything here is pure: the agent is an ``AgentState`` pytree, the networks
(flax modules) and ``DDPGHyper`` are static, so ``update`` can be jitted
with them bound by ``functools.partial`` (or as static arguments) and vmapped
over a leading seed axis of the state.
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

from hfojax.learner import networks


@dataclasses.dataclass(frozen=True)
class DDPGHyper:
    """Static hyperparameters of one DDPG agent (defaults: the paper's).

    lr_actor, lr_critic: Adam learning rates (paper: 1e-3 both).
    adam_b1, adam_b2: Adam betas (paper: beta1 0.95).
    clip_norm: global gradient-norm clip of each network's gradient (10).
    tau: soft target-update rate (Hausknecht 1e-3; reference code 1e-4).
    gamma: discount (0.99).
    beta: Monte Carlo weight of the mixed target (0.2).
    advantage_alpha: not in the paper: advantage learning (Bellemare et al. 2016, "Increasing
      the action gap", eq. 5), y - alpha (V'(s) - Q'(s, a)) with V'(s) = Q'(s, mu'(s)); it
      widens the gap between the greedy action and the others by 1 / (1 - alpha). 0: off.
    """

    lr_actor: float = 1e-3
    lr_critic: float = 1e-3
    adam_b1: float = 0.95
    adam_b2: float = 0.999
    clip_norm: float = 10.0
    tau: float = 1e-3
    gamma: float = 0.99
    beta: float = 0.2
    advantage_alpha: float = 0.0


@flax.struct.dataclass
class AgentState:
    """Online and target networks, their optimiser states, update count."""

    actor_params: Any
    critic_params: Any
    target_actor_params: Any
    target_critic_params: Any
    actor_opt_state: Any
    critic_opt_state: Any
    step: jax.Array  # int32 scalar: number of completed ``update`` calls


def make_optimizers(
    hyper: DDPGHyper,
) -> tuple[optax.GradientTransformation, optax.GradientTransformation]:
    """(actor, critic) optimisers: global-norm clipping, then Adam."""

    def make(lr: float) -> optax.GradientTransformation:
        return optax.chain(
            optax.clip_by_global_norm(hyper.clip_norm),
            optax.adam(lr, b1=hyper.adam_b1, b2=hyper.adam_b2),
        )

    return make(hyper.lr_actor), make(hyper.lr_critic)


def init(
    key: chex.PRNGKey,
    *,
    actor: nn.Module,
    critic: nn.Module,
    hyper: DDPGHyper,
    state_dim: int,
    action_dim: int,
) -> AgentState:
    """Fresh agent; the target networks start as copies of the online ones."""
    k_actor, k_critic = jax.random.split(key)
    obs = jnp.zeros((1, state_dim), jnp.float32)
    action = jnp.zeros((1, action_dim), jnp.float32)
    actor_params = actor.init(k_actor, obs)
    critic_params = critic.init(k_critic, obs, action)
    actor_tx, critic_tx = make_optimizers(hyper)
    return AgentState(
        actor_params=actor_params,
        critic_params=critic_params,
        target_actor_params=jax.tree.map(jnp.copy, actor_params),
        target_critic_params=jax.tree.map(jnp.copy, critic_params),
        actor_opt_state=actor_tx.init(actor_params),
        critic_opt_state=critic_tx.init(critic_params),
        step=jnp.zeros((), jnp.int32),
    )


def invert_gradients(
    grad: chex.Array, action: chex.Array, lo: chex.Array, hi: chex.Array
) -> chex.Array:
    """Inverting gradients (Hausknecht & Stone 2016, "Inverting Gradients").

    For each output p in [lo, hi] with g = dQ/dp (ascent direction):
    g * (hi - p) / (hi - lo) if g > 0, else g * (p - lo) / (hi - lo). Outside
    the bounds the factor is negative, so the gradient points back inside.
    ``grad``, ``action``: [B, A]; ``lo``, ``hi``: [A].
    """
    chex.assert_rank([grad, action, lo, hi], [2, 2, 1, 1])
    chex.assert_equal_shape([grad, action])
    chex.assert_equal_shape([lo, hi])
    chex.assert_axis_dimension(action, 1, lo.shape[0])
    width = hi - lo
    return jnp.where(grad > 0, grad * (hi - action) / width, grad * (action - lo) / width)


def mixed_target(
    reward: chex.Array,
    mc_return: chex.Array,
    terminal: chex.Array,
    next_q: chex.Array,
    gamma: float,
    beta: float,
) -> chex.Array:
    """Mixed MC/TD target (Hausknecht & Stone 2016b), all inputs [B].

    y = beta * R_mc + (1 - beta) * (r + gamma * (1 - terminal) * Q'(s', mu'(s'))).
    """
    chex.assert_rank(reward, 1)
    chex.assert_equal_shape([reward, mc_return, terminal, next_q])
    td = reward + gamma * (1.0 - terminal) * next_q
    return beta * mc_return + (1.0 - beta) * td


def multi_pass(critic: nn.Module) -> bool:
    """Whether ``critic`` is MP-DQN's (a Q per kind) rather than P-DDPG's."""
    return isinstance(critic, networks.MultiPassCritic)


def policy_params(state: AgentState, *, critic: nn.Module) -> Any:
    """What the greedy policy reads: the actor's parameters; with MP-DQN also the
    critic's, which picks the kind."""
    if multi_pass(critic):
        return {"actor": state.actor_params, "critic": state.critic_params}
    return state.actor_params


def kind_values(params: Any, obs: chex.Array, *, actor: nn.Module,
                critic: nn.Module) -> tuple[chex.Array, chex.Array]:
    """MP-DQN's greedy passes: the actor's parameters x(s) [B, P] and every kind's
    Q_k(s, x(s)) [B, n_kinds] (Bester et al. 2019), from ``policy_params``."""
    x = actor.apply(params["actor"], obs)
    return x, critic.apply(params["critic"], obs, x, method="per_kind")


def policy(params: Any, obs: chex.Array, *, actor: nn.Module, critic: nn.Module) -> chex.Array:
    """The greedy flat action [B, action_dim] for obs [B, state_dim] (unclipped).

    P-DDPG: the actor's output. MP-DQN: the one-hot of argmax_k Q_k(s, x(s))
    (Bester et al. 2019), then the actor's parameters x(s).
    """
    if not multi_pass(critic):
        return actor.apply(params, obs)
    x, q = kind_values(params, obs, actor=actor, critic=critic)
    return jnp.concatenate([jax.nn.one_hot(jnp.argmax(q, axis=-1), critic.n_kinds), x], axis=-1)


def critic_step(
    state: AgentState,
    batch: dict[str, chex.Array],
    reward: chex.Array,
    mc_return: chex.Array,
    *,
    actor: nn.Module,
    critic: nn.Module,
    hyper: DDPGHyper,
) -> tuple[AgentState, dict[str, chex.Array]]:
    """One Adam step of the critic on mean_B (Q(s, a) - y)^2.

    y is the mixed target (Hausknecht & Stone 2016b) with Q'(s', mu'(s'))
    from the target actor and target critic (MP-DQN: max_k Q'_k(s', x'(s')),
    Bester et al. 2019), less alpha (V'(s) - Q'(s, a)) with
    ``hyper.advantage_alpha`` (Bellemare et al. 2016).
    ``batch``: ``obs`` [B, S], ``action`` [B, A], ``next_obs`` [B, S],
    ``terminal`` [B] float (1 = do not bootstrap); ``reward`` and
    ``mc_return`` [B].
    """
    obs, action, next_obs, terminal = (
        batch["obs"], batch["action"], batch["next_obs"], batch["terminal"]
    )
    chex.assert_rank([obs, action, next_obs, terminal], [2, 2, 2, 1])
    chex.assert_equal_shape([obs, next_obs])
    chex.assert_equal_shape_prefix([obs, action, terminal, reward, mc_return], 1)
    chex.assert_equal_shape([terminal, reward, mc_return])
    chex.assert_type([terminal, reward, mc_return], float)

    target = state.replace(actor_params=state.target_actor_params,
                           critic_params=state.target_critic_params)
    target_policy = policy_params(target, critic=critic)

    def target_q(o, a):  # Q'(o, a)
        return critic.apply(state.target_critic_params, o, a)

    alpha = hyper.advantage_alpha
    # V'(s') for the bootstrap; with advantage learning V'(s) too, in the same pass.
    at = jnp.concatenate([next_obs, obs]) if alpha > 0.0 else next_obs
    if multi_pass(critic):
        # max_k Q'_k: the passes that pick the greedy kind give its value.
        value = jnp.max(kind_values(target_policy, at, actor=actor, critic=critic)[1], axis=-1)
    else:
        value = target_q(at, policy(target_policy, at, actor=actor, critic=critic))
    y = mixed_target(reward, mc_return, terminal, value[:obs.shape[0]], hyper.gamma, hyper.beta)
    if alpha > 0.0:
        y = y - alpha * (value[obs.shape[0]:] - target_q(obs, action))
    y = jax.lax.stop_gradient(y)

    def loss_fn(params):
        q = critic.apply(params, obs, action)
        return jnp.mean(jnp.square(q - y)), q

    (loss, q), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.critic_params)
    _, critic_tx = make_optimizers(hyper)
    updates, opt_state = critic_tx.update(grads, state.critic_opt_state, state.critic_params)
    state = state.replace(
        critic_params=optax.apply_updates(state.critic_params, updates),
        critic_opt_state=opt_state,
    )
    metrics = {
        "critic_loss": loss,
        "q": jnp.mean(q),
        "critic_grad_norm": optax.tree.norm(grads),
    }
    return state, metrics


def actor_step(
    state: AgentState,
    obs: chex.Array,
    lo: chex.Array,
    hi: chex.Array,
    *,
    actor: nn.Module,
    critic: nn.Module,
    hyper: DDPGHyper,
) -> tuple[AgentState, dict[str, chex.Array]]:
    """One Adam step of the actor ascending Q(s, mu(s)) with inverted gradients.

    dQ/da is taken at a = mu(s) with the critic in ``state`` (inside
    ``update``: the freshly updated critic, as in Hausknecht's and the
    authors' code), inverted against [lo, hi] (Hausknecht & Stone 2016),
    averaged over the batch (the authors' code: dQ.mean()/da) and pulled back
    through the actor with ``jax.vjp``; the actor minimises -mean Q, so its
    parameter gradient is vjp(-inverted / B). MP-DQN ascends sum_k Q_k(s, x(s))
    (Bester et al. 2019), so every kind's parameters learn, and inverts against
    the parameters' bounds (``lo``, ``hi`` are the flat action's; the scores'
    are dropped).
    """
    chex.assert_rank(obs, 2)
    a, actor_pullback = jax.vjp(lambda p: actor.apply(p, obs), state.actor_params)
    critic_params = state.critic_params
    if multi_pass(critic):
        n_kinds = critic.n_kinds
        q, critic_pullback = jax.vjp(lambda x: jnp.sum(
            critic.apply(critic_params, obs, x, method="per_kind"), axis=-1), a)
        lo, hi = lo[n_kinds:], hi[n_kinds:]
    else:
        q, critic_pullback = jax.vjp(lambda x: critic.apply(critic_params, obs, x), a)
    (dq_da,) = critic_pullback(jnp.ones_like(q))
    inverted = invert_gradients(dq_da, a, lo, hi)
    (grads,) = actor_pullback(-inverted / obs.shape[0])
    actor_tx, _ = make_optimizers(hyper)
    updates, opt_state = actor_tx.update(grads, state.actor_opt_state, state.actor_params)
    state = state.replace(
        actor_params=optax.apply_updates(state.actor_params, updates),
        actor_opt_state=opt_state,
    )
    metrics = {"actor_loss": -jnp.mean(q), "actor_grad_norm": optax.tree.norm(grads)}
    return state, metrics


def soft_update(state: AgentState, tau: float) -> AgentState:
    """Targets <- tau * online + (1 - tau) * targets."""
    return state.replace(
        target_actor_params=optax.incremental_update(
            state.actor_params, state.target_actor_params, tau
        ),
        target_critic_params=optax.incremental_update(
            state.critic_params, state.target_critic_params, tau
        ),
    )


def update(
    state: AgentState,
    batch: dict[str, chex.Array],
    reward: chex.Array,
    mc_return: chex.Array,
    lo: chex.Array,
    hi: chex.Array,
    *,
    actor: nn.Module,
    critic: nn.Module,
    hyper: DDPGHyper,
) -> tuple[AgentState, dict[str, chex.Array]]:
    """Critic step, actor step (with the updated critic), soft target update.

    ``reward``/``mc_return`` are separate from ``batch`` so one update serves
    the exploiter (extrinsic reward) and the CE explorer (intrinsic reward).
    Metrics (scalars): critic_loss (before the step), q (mean Q(s, a) of the
    critic on the batch actions), actor_loss (-mean Q(s, mu(s)); MP-DQN:
    -mean sum_k Q_k; before the actor step), critic/actor_grad_norm (before
    clipping), finite (all of these finite).
    """
    state, critic_metrics = critic_step(
        state, batch, reward, mc_return, actor=actor, critic=critic, hyper=hyper
    )
    state, actor_metrics = actor_step(
        state, batch["obs"], lo, hi, actor=actor, critic=critic, hyper=hyper
    )
    state = soft_update(state, hyper.tau).replace(step=state.step + 1)
    metrics = {**critic_metrics, **actor_metrics}
    metrics["finite"] = jnp.all(jnp.isfinite(jnp.stack(list(metrics.values()))))
    return state, metrics
