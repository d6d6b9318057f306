"""Fully connected networks for the actor, the critic and the CE predictor.

The paper (following Hausknecht & Stone 2016, "Deep reinforcement learning in
parameterized action space") uses 1024-512-256-128 hidden layers, leaky ReLU
(slope 0.01), weights drawn from N(0, 0.01) and zero biases, and linear
outputs (no squashing: bounds are enforced by inverting gradients, see
``hfojax.learner.ddpg.invert_gradients``).

All modules take batched inputs of rank 2, ``[B, features]``.
"""

from __future__ import annotations

import functools

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp
import optax

from hfojax.env import actions
from hfojax.errors import InputError

PAPER_HIDDEN: tuple[int, ...] = (1024, 512, 256, 128)
PAPER_ACTIVATION = "leaky_relu"
PAPER_INIT_STD = 0.01

ACTIVATIONS = {
    "leaky_relu": functools.partial(nn.leaky_relu, negative_slope=0.01),
    "relu": nn.relu,
    "tanh": nn.tanh,
}


class MLP(nn.Module):
    """Dense layers with a hidden activation and a linear output layer.

    Attributes:
      hidden: widths of the hidden layers.
      out_dim: width of the linear output layer.
      activation: one of ``ACTIVATIONS`` ("leaky_relu" has slope 0.01).
      init_std: if > 0, every kernel (output layer included) is drawn from
        N(0, init_std) (the paper: 0.01); if <= 0, flax's default
        LeCun-normal kernel init. Biases are always 0.
    """

    hidden: tuple[int, ...]
    out_dim: int
    activation: str = PAPER_ACTIVATION
    init_std: float = PAPER_INIT_STD

    @nn.compact
    def __call__(self, x: chex.Array) -> chex.Array:
        if self.activation not in ACTIVATIONS:
            raise InputError(
                f"activation {self.activation!r} not in {sorted(ACTIVATIONS)}"
            )
        act = ACTIVATIONS[self.activation]
        kernel_init = (
            nn.initializers.normal(self.init_std)
            if self.init_std > 0
            else nn.initializers.lecun_normal()
        )
        dense = functools.partial(
            nn.Dense, kernel_init=kernel_init, bias_init=nn.initializers.zeros
        )
        for width in self.hidden:
            x = act(dense(width)(x))
        return dense(self.out_dim)(x)


class Actor(nn.Module):
    """mu(s): [B, state_dim] -> [B, action_dim] flat outputs.

    The flat output is ``n_kinds`` discrete-action scores followed by all the
    continuous parameters (Hausknecht & Stone 2016), unbounded.
    """

    action_dim: int
    hidden: tuple[int, ...] = PAPER_HIDDEN
    activation: str = PAPER_ACTIVATION
    init_std: float = PAPER_INIT_STD

    @nn.compact
    def __call__(self, obs: chex.Array) -> chex.Array:
        chex.assert_rank(obs, 2)
        out = MLP(self.hidden, self.action_dim, self.activation, self.init_std)(obs)
        chex.assert_shape(out, (obs.shape[0], self.action_dim))
        return out


class Critic(nn.Module):
    """Q(s, a): ([B, state_dim], [B, action_dim]) -> [B]."""

    hidden: tuple[int, ...] = PAPER_HIDDEN
    activation: str = PAPER_ACTIVATION
    init_std: float = PAPER_INIT_STD

    @nn.compact
    def __call__(self, obs: chex.Array, action: chex.Array) -> chex.Array:
        chex.assert_rank([obs, action], 2)
        chex.assert_equal_shape_prefix([obs, action], 1)
        x = jnp.concatenate([obs, action], axis=-1)
        q = MLP(self.hidden, 1, self.activation, self.init_std)(x)[:, 0]
        chex.assert_shape(q, (obs.shape[0],))
        return q


class MultiPassCritic(nn.Module):
    """Q per discrete action (Bester, Cloete & Sodhi 2019, "Multi-Pass Deep Q-Networks").

    One MLP with ``n_kinds`` outputs. Pass k sees the state and only kind k's
    parameters (the rest zeroed, ``actions.param_mask``) and yields
    Q_k(s, x_k), its k-th output, so no kind's value leans on another's
    parameters. ``per_kind(obs, params)`` -> [B, n_kinds], every pass;
    ``__call__(obs, flat)`` -> [B], the value of the flat action's kind (the
    argmax of its scores) with its parameters, one pass: the ``Critic``
    interface, so the DDPG update serves both.
    """

    n_kinds: int
    hidden: tuple[int, ...] = PAPER_HIDDEN
    activation: str = PAPER_ACTIVATION
    init_std: float = PAPER_INIT_STD

    def setup(self):
        self.mlp = MLP(self.hidden, self.n_kinds, self.activation, self.init_std)
        self.mask = jnp.asarray(actions.param_mask(self.n_kinds))

    def _pass(self, obs, params, kind):
        """Q_kind(s, x masked to kind) for an int kind [B]."""
        x = jnp.concatenate([obs, params * self.mask[kind]], axis=-1)
        return jnp.take_along_axis(self.mlp(x), kind[:, None], axis=1)[:, 0]

    def per_kind(self, obs: chex.Array, params: chex.Array) -> chex.Array:
        chex.assert_rank([obs, params], 2)
        chex.assert_axis_dimension(params, 1, self.mask.shape[1])
        n, k = obs.shape[0], self.n_kinds
        kinds = jnp.repeat(jnp.arange(k, dtype=jnp.int32), n)
        q = self._pass(jnp.tile(obs, (k, 1)), jnp.tile(params, (k, 1)), kinds)
        return q.reshape(k, n).T

    def __call__(self, obs: chex.Array, action: chex.Array) -> chex.Array:
        chex.assert_rank([obs, action], 2)
        chex.assert_equal_shape_prefix([obs, action], 1)
        kind = actions.greedy_kind(action, self.n_kinds)
        q = self._pass(obs, action[:, self.n_kinds:], kind)
        chex.assert_shape(q, (obs.shape[0],))
        return q


def mean_squared_norm(err: chex.Array) -> chex.Array:
    """The mean over the batch of ||err||^2, the squares summed over the outputs [B, K]."""
    return jnp.mean(jnp.sum(jnp.square(err), -1))


class SquaredError:
    """The loss of a novelty model trained on its own error (the paper's forward model,
    RND): ``mean_squared_norm`` of ``error``."""

    def loss(self, obs, action, next_obs, reward) -> chex.Array:
        return mean_squared_norm(self.error(obs, action, next_obs, reward))


class Predictor(SquaredError, nn.Module):
    """CE forward model P(s, a) -> (s', r) (the paper, Curious Exploration).

    Returns ``[B, state_dim + 1]``: the predicted next state, then the
    predicted reward, always in the space of the target ``concat(s', r)``.
    With ``predict_delta`` the network's first ``state_dim`` outputs are
    s' - s and ``s`` is added back before returning (the prototype's target).
    The features listed in ``unscored`` (not in the paper) count nothing: their
    error is zero, so they neither train the network nor pay the explorer.
    """

    state_dim: int
    predict_delta: bool = True
    hidden: tuple[int, ...] = PAPER_HIDDEN
    activation: str = PAPER_ACTIVATION
    init_std: float = PAPER_INIT_STD
    unscored: tuple[int, ...] = ()

    @nn.compact
    def __call__(self, obs: chex.Array, action: chex.Array) -> chex.Array:
        chex.assert_rank([obs, action], 2)
        chex.assert_axis_dimension(obs, 1, self.state_dim)
        chex.assert_equal_shape_prefix([obs, action], 1)
        x = jnp.concatenate([obs, action], axis=-1)
        out = MLP(self.hidden, self.state_dim + 1, self.activation, self.init_std)(x)
        if self.predict_delta:
            out = out.at[:, : self.state_dim].add(obs)
        chex.assert_shape(out, (obs.shape[0], self.state_dim + 1))
        return out

    def error(self, obs, action, next_obs, reward) -> chex.Array:
        """P(s, a) - concat(s', r): [B, state_dim + 1], zero at ``unscored``."""
        chex.assert_rank([next_obs, reward], [2, 1])
        err = self(obs, action) - jnp.concatenate([next_obs, reward[:, None]], axis=-1)
        if self.unscored:
            err = err.at[:, jnp.asarray(self.unscored)].set(0.0)
        return err


class RandomNetworkDistillation(SquaredError, nn.Module):
    """RND novelty (Burda et al. 2018; ALGORITHM.md, "swappable novelty"): a
    trained network f_hat(s') regresses a fixed, randomly initialised f(s').

    ``error`` is f_hat(s') - f(s'), [B, out_dim]: large on next states unlike
    those trained on, whatever the action that led there. f has LeCun-normal
    weights (an N(0, 0.01) target would be near zero everywhere) and sits
    behind ``stop_gradient``, so its gradients are zero and Adam leaves it as
    it is.
    """

    state_dim: int
    out_dim: int = 64
    hidden: tuple[int, ...] = PAPER_HIDDEN
    activation: str = PAPER_ACTIVATION
    init_std: float = PAPER_INIT_STD

    @nn.compact
    def error(self, obs, action, next_obs, reward) -> chex.Array:
        del obs, action, reward
        chex.assert_rank(next_obs, 2)
        chex.assert_axis_dimension(next_obs, 1, self.state_dim)
        target = MLP(self.hidden, self.out_dim, self.activation, 0.0, name="target")
        f_hat = MLP(self.hidden, self.out_dim, self.activation, self.init_std, name="predictor")
        return f_hat(next_obs) - jax.lax.stop_gradient(target(next_obs))


class IntrinsicCuriosityModule(nn.Module):
    """ICM novelty (Pathak, Agrawal, Efros and Darrell 2017; ALGORITHM.md, "swappable
    novelty"): features phi(s), an inverse model that predicts the action from (phi(s),
    phi(s')) and a forward model that predicts phi(s') from (phi(s), a).

    ``error`` is phi_hat(s') - phi(s'), [B, feature_dim], the forward model's error in
    feature space. phi is trained to tell the actions apart, so it has no cause to encode
    a part of s' that no action changes (Pathak et al.'s answer to the "noisy TV" that
    the paper's discussion warns of). ``loss`` is Pathak et al.'s (1 - beta) L_I +
    beta L_F (their beta 0.2), both terms training phi as in their code:
    L_F = ||phi_hat(s') - phi(s')||^2 / 2, and L_I the cross-entropy of the kind played
    (the argmax of the flat action's scores) plus the squared error of that kind's
    parameters in [-1, 1] units (``actions.normalize`` unless the actions already are),
    each a mean over the batch.
    """

    n_kinds: int
    normalized_actions: bool
    dash_power_min: float = 0.0
    feature_dim: int = 64
    beta: float = 0.2
    hidden: tuple[int, ...] = PAPER_HIDDEN
    activation: str = PAPER_ACTIVATION
    init_std: float = PAPER_INIT_STD

    def setup(self):
        mlp = functools.partial(MLP, self.hidden, activation=self.activation,
                                init_std=self.init_std)
        self.phi = mlp(self.feature_dim)
        self.forward_model = mlp(self.feature_dim)
        self.inverse_model = mlp(actions.flat_dim(self.n_kinds))

    def _forward_error(self, phi, action, phi_next):
        return self.forward_model(jnp.concatenate([phi, action], axis=-1)) - phi_next

    def error(self, obs, action, next_obs, reward) -> chex.Array:
        del reward
        chex.assert_rank([obs, action, next_obs], 2)
        chex.assert_equal_shape([obs, next_obs])
        return self._forward_error(self.phi(obs), action, self.phi(next_obs))

    def loss(self, obs, action, next_obs, reward) -> chex.Array:
        del reward
        phi, phi_next = self.phi(obs), self.phi(next_obs)
        forward = 0.5 * mean_squared_norm(self._forward_error(phi, action, phi_next))
        unit = action if self.normalized_actions else actions.normalize(
            action, self.n_kinds, self.dash_power_min)
        guess = self.inverse_model(jnp.concatenate([phi, phi_next], axis=-1))
        k = self.n_kinds
        kind = actions.greedy_kind(action, k)
        mask = jnp.asarray(actions.param_mask(k))[kind]
        inverse = jnp.mean(
            optax.softmax_cross_entropy_with_integer_labels(guess[:, :k], kind)
            + jnp.sum(mask * jnp.square(guess[:, k:] - unit[:, k:]), -1))
        return (1.0 - self.beta) * inverse + self.beta * forward


def make_actor(
    action_dim: int,
    hidden: tuple[int, ...] = PAPER_HIDDEN,
    activation: str = PAPER_ACTIVATION,
    init_std: float = PAPER_INIT_STD,
) -> Actor:
    """The actor with the paper's architecture unless overridden."""
    return Actor(action_dim, tuple(hidden), activation, init_std)


def make_critic(
    hidden: tuple[int, ...] = PAPER_HIDDEN,
    activation: str = PAPER_ACTIVATION,
    init_std: float = PAPER_INIT_STD,
    multi_pass_kinds: int = 0,
) -> nn.Module:
    """The critic with the paper's architecture unless overridden: P-DDPG's Q(s, a), or
    with ``multi_pass_kinds`` = n_kinds > 0 the MP-DQN critic of that many kinds."""
    if multi_pass_kinds:
        return MultiPassCritic(multi_pass_kinds, tuple(hidden), activation, init_std)
    return Critic(tuple(hidden), activation, init_std)


def make_predictor(
    state_dim: int,
    predict_delta: bool = True,
    hidden: tuple[int, ...] = PAPER_HIDDEN,
    activation: str = PAPER_ACTIVATION,
    init_std: float = PAPER_INIT_STD,
    novelty: str = "forward",
    n_kinds: int = 3,
    normalized_actions: bool = False,
    dash_power_min: float = 0.0,
    unscored: tuple[int, ...] = (),
) -> nn.Module:
    """The CE novelty model: the paper's forward model (``novelty="forward"``, whose
    error skips the features ``unscored``), RND (``"rnd"``) or ICM (``"icm"``, which
    reads the flat action's layout: ``n_kinds``, ``normalized_actions``,
    ``dash_power_min``), with the paper's architecture unless overridden. Each has
    ``error`` and ``loss`` of (obs, action, next_obs, reward)."""
    if novelty == "icm":
        return IntrinsicCuriosityModule(n_kinds, normalized_actions, dash_power_min,
                                        hidden=tuple(hidden), activation=activation,
                                        init_std=init_std)
    if novelty == "rnd":
        return RandomNetworkDistillation(state_dim, hidden=tuple(hidden), activation=activation,
                                         init_std=init_std)
    return Predictor(state_dim, predict_delta, tuple(hidden), activation, init_std,
                     tuple(unscored))
