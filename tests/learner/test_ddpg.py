"""Inverted gradients, mixed target and the DDPG update (hfojax.learner.ddpg)."""

import dataclasses
import functools

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hfojax.env import actions
from hfojax.learner import ddpg, networks

S, A, B, N_KINDS = 59, 8, 16, 3
# Bounds of the flat action: 3 scores, dash (power, dir), turn dir, kick (power, dir).
LO = jnp.array([-1, -1, -1, 0, -180, -180, 0, -180], jnp.float32)
HI = jnp.array([1, 1, 1, 100, 180, 180, 100, 180], jnp.float32)
SMALL = (32, 32)
ACTOR = networks.make_actor(A, hidden=SMALL)
CRITIC = networks.make_critic(hidden=SMALL)
HYPER = ddpg.DDPGHyper(lr_actor=1e-3, lr_critic=1e-3, tau=0.01)


@functools.partial(jax.jit, static_argnames=("hyper", "critic"))
def _init(key, hyper=HYPER, critic=CRITIC):
    return ddpg.init(key, actor=ACTOR, critic=critic, hyper=hyper, state_dim=S, action_dim=A)


@jax.jit
def _batch(key):
    ks = jax.random.split(key, 6)
    batch = {
        "obs": jax.random.normal(ks[0], (B, S)),
        "action": jax.random.uniform(ks[1], (B, A), minval=LO, maxval=HI) / HI.max(),
        "next_obs": jax.random.normal(ks[2], (B, S)),
        "terminal": (jax.random.uniform(ks[3], (B,)) < 0.3).astype(jnp.float32),
    }
    return batch, jax.random.normal(ks[4], (B,)), jax.random.normal(ks[5], (B,))


_update = jax.jit(functools.partial(ddpg.update, actor=ACTOR, critic=CRITIC, hyper=HYPER))


def test_invert_gradients_hand_computed():
    lo = jnp.array([-1.0, 0.0])
    hi = jnp.array([1.0, 100.0])
    cases = [  # (g, a) for the output on [-1, 1], (g, a) for [0, 100], expected
        ((2.0, 0.0), (-3.0, 25.0), (2.0 * 1.0 / 2.0, -3.0 * 25.0 / 100.0)),  # inside
        ((2.0, 1.0), (-3.0, 0.0), (0.0, 0.0)),  # at the bound it pushes toward
        ((-2.0, 1.0), (3.0, 0.0), (-2.0, 3.0)),  # at the bound, pushing away: full
        ((-2.0, -1.0), (3.0, 100.0), (0.0, 0.0)),
        ((2.0, 1.5), (-1.0, -20.0), (2.0 * (1 - 1.5) / 2, -1.0 * (-20.0) / 100)),  # outside
        ((0.0, 0.3), (0.0, 50.0), (0.0, 0.0)),
    ]
    grad = jnp.array([[c[0][0], c[1][0]] for c in cases])
    action = jnp.array([[c[0][1], c[1][1]] for c in cases])
    expected = np.array([c[2] for c in cases])
    out = ddpg.invert_gradients(grad, action, lo, hi)
    np.testing.assert_allclose(out, expected, rtol=1e-6, atol=1e-7)
    # Outside the bounds the sign flips: back inside.
    assert out[4, 0] < 0 and out[4, 1] > 0


def test_mixed_target_hand_computed():
    reward = jnp.array([0.0, 1.0, 0.5])
    mc = jnp.array([0.3, 1.0, 2.0])
    terminal = jnp.array([0.0, 1.0, 0.0])
    next_q = jnp.array([2.0, 5.0, -1.0])
    y = ddpg.mixed_target(reward, mc, terminal, next_q, gamma=0.99, beta=0.2)
    expected = [
        0.2 * 0.3 + 0.8 * (0.0 + 0.99 * 2.0),  # 1.644
        0.2 * 1.0 + 0.8 * 1.0,  # terminal: no bootstrap
        0.2 * 2.0 + 0.8 * (0.5 - 0.99),  # 0.008
    ]
    np.testing.assert_allclose(y, expected, rtol=1e-5)
    np.testing.assert_allclose(y, [1.644, 1.0, 0.008], rtol=1e-4)


def test_act_and_greedy_kind():
    flat = jnp.array([[0.1, 0.9, -0.2, 5.0, 0, 0, 0, 0], [0.3, -1.0, 0.2, -9.0, 0, 0, 0, 0]])
    np.testing.assert_array_equal(actions.greedy_kind(flat, N_KINDS), [1, 0])
    assert actions.greedy_kind(flat, N_KINDS).dtype == jnp.int32
    state = _init(jax.random.PRNGKey(0))
    assert ddpg.policy(state.actor_params, jnp.zeros((4, S)), actor=ACTOR, critic=CRITIC).shape == (4, A)


def test_update_finite_changes_params_and_soft_target():
    state = _init(jax.random.PRNGKey(0))
    batch, reward, mc = _batch(jax.random.PRNGKey(1))
    new, metrics = _update(state, batch, reward, mc, LO, HI)
    assert bool(metrics["finite"])
    for k in ("critic_loss", "actor_loss", "q"):
        assert np.isfinite(float(metrics[k]))
    assert int(new.step) == 1 and new.step.dtype == jnp.int32
    for old_p, new_p in ((state.actor_params, new.actor_params), (state.critic_params, new.critic_params)):
        diffs = jax.tree.map(lambda a, b: float(jnp.max(jnp.abs(a - b))), old_p, new_p)
        assert max(jax.tree.leaves(diffs)) > 0
    tau = HYPER.tau
    for online, old_t, new_t in (
        (new.actor_params, state.target_actor_params, new.target_actor_params),
        (new.critic_params, state.target_critic_params, new.target_critic_params),
    ):
        expected = jax.tree.map(lambda o, t: tau * o + (1 - tau) * t, online, old_t)
        jax.tree.map(lambda e, t: np.testing.assert_allclose(t, e, rtol=1e-6, atol=1e-8), expected, new_t)
    # Same structure and dtypes (no recompiles when carried).
    assert jax.tree.structure(new) == jax.tree.structure(state)
    jax.tree.map(lambda a, b: np.testing.assert_equal(a.dtype, b.dtype), state, new)


def test_nan_sets_finite_flag_false():
    state = _init(jax.random.PRNGKey(0))
    batch, reward, mc = _batch(jax.random.PRNGKey(1))
    _, metrics = _update(state, batch, reward.at[0].set(jnp.nan), mc, LO, HI)
    assert not bool(metrics["finite"])


def test_repeated_updates_reduce_critic_loss():
    state = _init(jax.random.PRNGKey(0))
    batch, reward, mc = _batch(jax.random.PRNGKey(2))
    step = _update

    def body(s, _):
        s, m = step(s, batch, reward, mc, LO, HI)
        return s, m["critic_loss"]

    _, losses = jax.lax.scan(body, state, None, length=300)
    assert float(losses[-1]) < 0.2 * float(losses[0])


class QuadCritic(nn.Module):
    """Fixed Q(s, a) = -sum(((a - c) / (hi - lo))^2), no parameters."""

    c: tuple[float, ...]

    def __call__(self, obs, action):
        return -jnp.sum(jnp.square((action - jnp.asarray(self.c)) / (HI - LO)), axis=-1)


def test_actor_moves_toward_c_within_bounds():
    # c inside the bounds for outputs 0, 1, 3, 5, 6; beyond them for 2 (> 1),
    # 4 (< -180) and 7 (> 180).
    c = (0.5, -0.3, 3.0, 40.0, -400.0, 90.0, 70.0, 500.0)
    critic = QuadCritic(c)
    hyper = ddpg.DDPGHyper(lr_actor=1e-2)
    state = _init(jax.random.PRNGKey(0), hyper=hyper, critic=critic)
    obs = jax.random.normal(jax.random.PRNGKey(1), (B, S))
    step = jax.jit(functools.partial(ddpg.actor_step, actor=ACTOR, critic=critic, hyper=hyper))

    def body(s, _):
        s, m = step(s, obs, LO, HI)
        return s, m["actor_loss"]

    act = jax.jit(functools.partial(ddpg.policy, actor=ACTOR, critic=CRITIC))
    a0 = act(state.actor_params, obs)
    state, losses = jax.lax.scan(body, state, None, length=1500)
    a = act(state.actor_params, obs)
    target = jnp.clip(jnp.asarray(c), LO, HI)
    width = HI - LO
    err0 = jnp.abs(a0 - target) / width
    err = jnp.abs(a - target) / width
    assert float(losses[-1]) < float(losses[0])
    assert bool(jnp.all(err < 0.02)), err
    assert bool(jnp.all(err < err0))
    # Bounds respected, up to the overshoot the inverted gradient corrects: Adam at lr
    # 1e-2 dithers about the bound (output 2 reached 1.027, 1.3% of its width, on one
    # 2-core AMD EPYC), so the same 2% of the width as the tolerance above.
    slack = 0.02 * width
    assert bool(jnp.all(a >= LO - slack)) and bool(jnp.all(a <= HI + slack))


def test_vmapped_update_over_seeds():
    n = 3
    states = jax.vmap(_init)(jax.random.split(jax.random.PRNGKey(0), n))
    batches = jax.vmap(_batch)(jax.random.split(jax.random.PRNGKey(1), n))
    step = jax.jit(jax.vmap(
        functools.partial(ddpg.update, actor=ACTOR, critic=CRITIC, hyper=HYPER),
        in_axes=(0, 0, 0, 0, None, None),
    ))
    new, metrics = step(states, *batches, LO, HI)
    assert metrics["critic_loss"].shape == (n,) and bool(jnp.all(metrics["finite"]))
    np.testing.assert_array_equal(new.step, [1, 1, 1])
    # Seed 1 of the vmapped update equals the unbatched update of seed 1.
    pick = lambda t: jax.tree.map(lambda x: x[1], t)  # noqa: E731
    single, single_m = _update(pick(states), *pick(batches), LO, HI)
    np.testing.assert_allclose(metrics["critic_loss"][1], single_m["critic_loss"], rtol=1e-5)
    jax.tree.map(
        lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6),
        pick(new.actor_params), single.actor_params,
    )


def test_jit_with_static_hyper_arguments():
    step = jax.jit(ddpg.update, static_argnames=("actor", "critic", "hyper"))
    state = _init(jax.random.PRNGKey(0))
    batch, reward, mc = _batch(jax.random.PRNGKey(1))
    new, _ = step(state, batch, reward, mc, LO, HI, actor=ACTOR, critic=CRITIC, hyper=HYPER)
    new, m = step(new, batch, reward, mc, LO, HI, actor=ACTOR, critic=CRITIC, hyper=HYPER)
    assert int(new.step) == 2 and bool(m["finite"])
    assert step._cache_size() == 1


# --- MP-DQN (Bester et al. 2019): a Q per kind, the kind picked by the critic ---------
MP_ACTOR = networks.make_actor(A - N_KINDS, hidden=SMALL)
MP_CRITIC = networks.make_critic(hidden=SMALL, multi_pass_kinds=N_KINDS)


def _mp_init(key):
    return ddpg.init(key, actor=MP_ACTOR, critic=MP_CRITIC, hyper=HYPER, state_dim=S,
                     action_dim=A)


def test_multi_pass_critic_passes_are_apart():
    state = _mp_init(jax.random.PRNGKey(0))
    obs = jax.random.normal(jax.random.PRNGKey(1), (B, S))
    x = jax.random.normal(jax.random.PRNGKey(2), (B, A - N_KINDS))
    per_kind = functools.partial(MP_CRITIC.apply, state.critic_params, method="per_kind")
    q = per_kind(obs, x)
    assert q.shape == (B, N_KINDS)
    # Q_k reads only kind k's parameters: dash (0, 1), turn (2), kick (3, 4).
    grads = jax.vmap(jax.jacobian(lambda xi, oi: per_kind(oi[None], xi[None])[0]))(x, obs)
    mask = np.asarray([[1, 1, 0, 0, 0], [0, 0, 1, 0, 0], [0, 0, 0, 1, 1]], bool)
    assert np.all(np.asarray(grads)[:, ~mask] == 0) and np.all(np.asarray(grads)[:, mask] != 0)
    # The flat action's value is its kind's pass.
    for k in range(N_KINDS):
        flat = jnp.concatenate([jnp.broadcast_to(jax.nn.one_hot(k, N_KINDS), (B, N_KINDS)), x], 1)
        np.testing.assert_allclose(MP_CRITIC.apply(state.critic_params, obs, flat), q[:, k],
                                   rtol=1e-5, atol=1e-7)


def test_multi_pass_policy_takes_the_critics_argmax():
    state = _mp_init(jax.random.PRNGKey(0))
    obs = jax.random.normal(jax.random.PRNGKey(1), (B, S))
    params = ddpg.policy_params(state, critic=MP_CRITIC)
    flat = ddpg.policy(params, obs, actor=MP_ACTOR, critic=MP_CRITIC)
    x = MP_ACTOR.apply(state.actor_params, obs)
    q = MP_CRITIC.apply(state.critic_params, obs, x, method="per_kind")
    np.testing.assert_array_equal(actions.greedy_kind(flat, N_KINDS), jnp.argmax(q, -1))
    np.testing.assert_array_equal(flat[:, N_KINDS:], x)
    # Its value is max_k Q_k: the target's bootstrap.
    np.testing.assert_allclose(MP_CRITIC.apply(state.critic_params, obs, flat), q.max(-1),
                               rtol=1e-5, atol=1e-7)


def test_multi_pass_update_learns_and_moves_every_kinds_parameters():
    state = _mp_init(jax.random.PRNGKey(0))
    batch, reward, mc = _batch(jax.random.PRNGKey(2))
    step = jax.jit(functools.partial(ddpg.update, actor=MP_ACTOR, critic=MP_CRITIC, hyper=HYPER))
    new, metrics = step(state, batch, reward, mc, LO, HI)
    assert bool(metrics["finite"])
    assert jax.tree.structure(new) == jax.tree.structure(state)
    # The actor's last layer moves for every kind's parameters (sum_k Q_k), not only the
    # greedy kind's.
    out = lambda s: s.actor_params["params"]["MLP_0"]["Dense_2"]["kernel"]  # noqa: E731
    assert bool(jnp.all(jnp.max(jnp.abs(out(new) - out(state)), axis=0) > 0))

    def body(s, _):
        s, m = step(s, batch, reward, mc, LO, HI)
        return s, m["critic_loss"]

    _, losses = jax.lax.scan(body, state, None, length=300)
    assert float(losses[-1]) < 0.2 * float(losses[0])


@pytest.mark.parametrize("actor,critic", [(ACTOR, CRITIC), (MP_ACTOR, MP_CRITIC)],
                         ids=["p-ddpg", "mp-dqn"])
def test_advantage_learning_target_hand_computed(actor, critic):
    # y_AL = y - alpha (Q'(s, mu'(s)) - Q'(s, a)) (Bellemare et al. 2016), with the target
    # networks drawn apart from the online ones so that each term is the target's, and
    # scaled up (leaky ReLU, zero biases: Q x 1000) so that the correction shows.
    hyper = dataclasses.replace(HYPER, advantage_alpha=0.9)
    init = functools.partial(ddpg.init, actor=actor, critic=critic, hyper=hyper, state_dim=S,
                             action_dim=A)
    state, other = init(jax.random.PRNGKey(0)), init(jax.random.PRNGKey(7))
    other = other.replace(critic_params=jax.tree.map(lambda p: 10.0 * p, other.critic_params))
    state = state.replace(target_actor_params=other.actor_params,
                          target_critic_params=other.critic_params)
    batch, reward, mc = _batch(jax.random.PRNGKey(1))
    if critic is MP_CRITIC:  # the replay stores a one-hot kind as the scores
        kind = jax.nn.one_hot(jnp.argmax(batch["action"][:, :N_KINDS], -1), N_KINDS)
        batch = {**batch, "action": batch["action"].at[:, :N_KINDS].set(kind)}
    target = ddpg.policy_params(other, critic=critic)

    def v(obs):
        return critic.apply(other.critic_params, obs,
                            ddpg.policy(target, obs, actor=actor, critic=critic))

    y = ddpg.mixed_target(reward, mc, batch["terminal"], v(batch["next_obs"]), hyper.gamma,
                          hyper.beta)
    y = y - 0.9 * (v(batch["obs"]) - critic.apply(other.critic_params, batch["obs"],
                                                  batch["action"]))
    q = critic.apply(state.critic_params, batch["obs"], batch["action"])
    _, m = jax.jit(functools.partial(ddpg.critic_step, actor=actor, critic=critic, hyper=hyper))(
        state, batch, reward, mc)
    np.testing.assert_allclose(m["critic_loss"], jnp.mean(jnp.square(q - y)), rtol=1e-5)
    _, m0 = jax.jit(functools.partial(ddpg.critic_step, actor=actor, critic=critic,
                                      hyper=HYPER))(state, batch, reward, mc)
    assert not np.isclose(m0["critic_loss"], m["critic_loss"])
