"""CE predictor loss, intrinsic reward and update (hfojax.learner.curiosity)."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hfojax.learner import curiosity, networks

S, A, B = 59, 8, 32
HYPER = curiosity.PredictorHyper()


@jax.jit
def _batch(key):
    ks = jax.random.split(key, 4)
    batch = {
        "obs": jax.random.normal(ks[0], (B, S)),
        "action": jax.random.normal(ks[1], (B, A)),
        "next_obs": jax.random.normal(ks[2], (B, S)),
    }
    return batch, (jax.random.uniform(ks[3], (B,)) < 0.2).astype(jnp.float32)


@pytest.mark.parametrize("delta", [False, True])
def test_intrinsic_reward_matches_numpy_for_linear_predictor(delta):
    pred = networks.make_predictor(S, predict_delta=delta, hidden=(), init_std=0.1)
    state = curiosity.init_predictor(
        jax.random.PRNGKey(0), predictor=pred, hyper=HYPER, state_dim=S, action_dim=A
    )
    batch, reward = _batch(jax.random.PRNGKey(1))
    dense = state.params["params"]["MLP_0"]["Dense_0"]
    w, b = np.asarray(dense["kernel"], np.float64), np.asarray(dense["bias"], np.float64)
    obs, act, nxt = (np.asarray(batch[k], np.float64) for k in ("obs", "action", "next_obs"))
    out = np.concatenate([obs, act], 1) @ w + b
    if delta:
        out[:, :S] += obs
    err = out - np.concatenate([nxt, np.asarray(reward)[:, None]], 1)
    expected = np.sqrt((err ** 2).sum(1))
    args = (state.params, batch["obs"], batch["action"], batch["next_obs"], reward)
    ir = jax.jit(functools.partial(curiosity.intrinsic_reward, predictor=pred))(*args)
    assert ir.shape == (B,)
    np.testing.assert_allclose(ir, expected, rtol=1e-4)
    loss = jax.jit(functools.partial(curiosity.predictor_loss, predictor=pred))(*args)
    np.testing.assert_allclose(loss, np.mean(expected ** 2), rtol=1e-4)


def test_unscored_features_neither_pay_nor_train():
    unscored = (2, 3, 51)
    pred = networks.make_predictor(S, hidden=(16,), init_std=0.1, unscored=unscored)
    state = curiosity.init_predictor(
        jax.random.PRNGKey(0), predictor=pred, hyper=HYPER, state_dim=S, action_dim=A
    )
    batch, reward = _batch(jax.random.PRNGKey(1))
    moved = batch["next_obs"].at[:, jnp.asarray(unscored)].add(5.0)
    ir = functools.partial(curiosity.intrinsic_reward, predictor=pred)
    args = (state.params, batch["obs"], batch["action"])
    err = curiosity.prediction_error(*args, batch["next_obs"], reward, predictor=pred)
    assert not np.any(np.asarray(err)[:, unscored])
    assert np.all(np.asarray(err)[:, 0] != 0)
    np.testing.assert_array_equal(ir(*args, batch["next_obs"], reward), ir(*args, moved, reward))
    grads = jax.grad(functools.partial(curiosity.predictor_loss, predictor=pred))(
        *args, batch["next_obs"], reward)
    kernel = np.asarray(grads["params"]["MLP_0"]["Dense_1"]["kernel"])
    assert not np.any(kernel[:, unscored]) and np.all(np.any(kernel[:, :2] != 0, axis=0))


def test_predictor_loss_decreases_on_fixed_batch():
    pred = networks.make_predictor(S, hidden=(64, 64))
    state = curiosity.init_predictor(
        jax.random.PRNGKey(0), predictor=pred, hyper=HYPER, state_dim=S, action_dim=A
    )
    batch, reward = _batch(jax.random.PRNGKey(1))
    step = jax.jit(functools.partial(curiosity.predictor_update, predictor=pred, hyper=HYPER))

    def body(s, _):
        return step(s, batch, reward)

    state, losses = jax.lax.scan(body, state, None, length=200)
    assert bool(jnp.all(jnp.isfinite(losses)))
    assert float(losses[-1]) < 0.5 * float(losses[0])
    assert int(state.step) == 200 and state.step.dtype == jnp.int32


def test_vmapped_predictor_update_over_seeds():
    pred = networks.make_predictor(S, hidden=(16,))
    n = 3
    states = jax.jit(jax.vmap(
        lambda k: curiosity.init_predictor(k, predictor=pred, hyper=HYPER, state_dim=S, action_dim=A)
    ))(jax.random.split(jax.random.PRNGKey(0), n))
    batches, rewards = jax.vmap(_batch)(jax.random.split(jax.random.PRNGKey(1), n))
    step = jax.jit(jax.vmap(functools.partial(curiosity.predictor_update, predictor=pred, hyper=HYPER)))
    new, losses = step(states, batches, rewards)
    assert losses.shape == (n,) and bool(jnp.all(jnp.isfinite(losses)))
    pick = lambda t: jax.tree.map(lambda x: x[2], t)  # noqa: E731
    _, single = jax.jit(functools.partial(curiosity.predictor_update, predictor=pred, hyper=HYPER))(
        pick(states), pick(batches), rewards[2]
    )
    np.testing.assert_allclose(losses[2], single, rtol=1e-5)
    ir = jax.jit(jax.vmap(functools.partial(curiosity.intrinsic_reward, predictor=pred)))(
        new.params, batches["obs"], batches["action"], batches["next_obs"], rewards
    )
    assert ir.shape == (n, B) and bool(jnp.all(ir >= 0))


def test_rnd_novelty_trains_its_predictor_only_and_falls_on_seen_states():
    """RND: f_hat(s') learns the fixed random f(s') on the states it is trained
    on (their intrinsic reward falls), f never moves, and states unlike them
    keep a larger error."""
    rnd = networks.make_predictor(S, hidden=(64, 64), init_std=0.0, novelty="rnd")
    state = curiosity.init_predictor(
        jax.random.PRNGKey(0), predictor=rnd, hyper=HYPER, state_dim=S, action_dim=A
    )
    batch, reward = _batch(jax.random.PRNGKey(1))
    batch["next_obs"] = jnp.clip(batch["next_obs"], -1.0, 1.0) * 0.5
    ir = jax.jit(functools.partial(curiosity.intrinsic_reward, predictor=rnd))
    args = lambda s, nxt: (s.params, batch["obs"], batch["action"], nxt, reward)  # noqa: E731
    before = ir(*args(state, batch["next_obs"]))
    step = jax.jit(functools.partial(curiosity.predictor_update, predictor=rnd, hyper=HYPER))
    state, _ = jax.lax.scan(lambda s, _: step(s, batch, reward), state, None, length=300)
    after = ir(*args(state, batch["next_obs"]))
    assert float(after.mean()) < 0.3 * float(before.mean())
    unlike = -jnp.sign(batch["next_obs"])  # the corners opposite the trained states
    assert float(ir(*args(state, unlike)).mean()) > 3.0 * float(after.mean())
    fresh = curiosity.init_predictor(
        jax.random.PRNGKey(0), predictor=rnd, hyper=HYPER, state_dim=S, action_dim=A
    )
    jax.tree.map(np.testing.assert_array_equal,
                 fresh.params["params"]["target"], state.params["params"]["target"])


def test_icm_novelty_learns_the_kinds_and_trains_all_its_parts():
    """ICM (Pathak et al. 2017): on transitions where each kind moves its own block of the
    state by its parameter, and a block is noise that no action moves, the loss falls, the
    inverse model tells the kinds apart, and the features, forward and inverse models all
    train; the intrinsic reward is phi_hat(s')'s distance to phi(s')."""
    n_kinds, n = 3, 256
    icm = networks.make_predictor(S, hidden=(64, 64), init_std=0.0, novelty="icm",
                                  n_kinds=n_kinds, normalized_actions=True)
    k_obs, k_act, k_noise = jax.random.split(jax.random.PRNGKey(1), 3)
    obs = jax.random.normal(k_obs, (n, S))
    action = jax.random.uniform(k_act, (n, A), minval=-1.0, maxval=1.0)
    kind = jnp.argmax(action[:, :n_kinds], axis=-1)
    param = action[jnp.arange(n), n_kinds + jnp.array([0, 2, 3])[kind]]  # power or direction
    effect = jnp.zeros((n, S)).at[jnp.arange(n)[:, None], 5 * kind[:, None] + jnp.arange(5)].set(
        param[:, None])
    noise = jnp.zeros((n, S)).at[:, 50:].set(jax.random.normal(k_noise, (n, S - 50)))
    batch = {"obs": obs, "action": action, "next_obs": obs + effect + noise}
    reward = jnp.zeros(n)
    state = curiosity.init_predictor(jax.random.PRNGKey(0), predictor=icm, hyper=HYPER,
                                     state_dim=S, action_dim=A)
    step = jax.jit(functools.partial(curiosity.predictor_update, predictor=icm, hyper=HYPER))
    trained, losses = jax.lax.scan(lambda s, _: step(s, batch, reward), state, None, length=300)
    assert bool(jnp.all(jnp.isfinite(losses))) and float(losses[-1]) < 0.5 * float(losses[0])

    def guess_kind(module, o, nxt):
        return jnp.argmax(module.inverse_model(jnp.concatenate(
            [module.phi(o), module.phi(nxt)], -1))[:, :n_kinds], -1)

    guessed = icm.apply(trained.params, obs, batch["next_obs"], method=guess_kind)
    assert float(jnp.mean(guessed == kind)) > 0.9
    for part in ("phi", "forward_model", "inverse_model"):
        moved = jax.tree.map(lambda a, b: float(jnp.abs(a - b).max()),
                             state.params["params"][part], trained.params["params"][part])
        assert min(jax.tree.leaves(moved)) > 0.0, part
    args = (trained.params, obs, action, batch["next_obs"], reward)
    err = curiosity.prediction_error(*args, predictor=icm)
    assert err.shape == (n, 64)
    np.testing.assert_allclose(curiosity.intrinsic_reward(*args, predictor=icm),
                               jnp.linalg.norm(err, axis=-1), rtol=1e-5)
