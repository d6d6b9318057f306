"""Epsilon schedules (hfojax.learner.schedules), hand-computed."""

import jax
import jax.numpy as jnp
import numpy as np

from hfojax.learner import schedules as sch


def test_paper_epsilon_factor_floor_and_closed_form():
    np.testing.assert_allclose(sch.paper_epsilon(1.0, 0, factor=0.9), 1.0)
    np.testing.assert_allclose(sch.paper_epsilon(1.0, 1, factor=0.9), 0.9, rtol=1e-6)
    np.testing.assert_allclose(sch.paper_epsilon(1.0, 3, factor=0.9), 0.729, rtol=1e-6)
    np.testing.assert_allclose(sch.paper_epsilon(0.12, 5, factor=0.9), 0.1, rtol=1e-6)
    np.testing.assert_allclose(sch.paper_epsilon(0.5, 2, factor=0.5, floor=0.05), 0.125, rtol=1e-6)
    # Closed form == applying the one-step rule n times.
    eps = jnp.float32(0.8)
    for _ in range(7):
        eps = sch.paper_epsilon(eps, 1, factor=0.7)
    np.testing.assert_allclose(sch.paper_epsilon(0.8, 7, factor=0.7), eps, rtol=1e-5)


def test_reference_epsilon_decrement_floor_and_closed_form():
    np.testing.assert_allclose(sch.reference_epsilon(1.0, 0), 1.0)
    np.testing.assert_allclose(sch.reference_epsilon(1.0, 1), 0.999, rtol=1e-6)
    np.testing.assert_allclose(sch.reference_epsilon(1.0, 250), 0.75, rtol=1e-6)
    np.testing.assert_allclose(sch.reference_epsilon(0.1005, 1), 0.1, rtol=1e-6)
    np.testing.assert_allclose(sch.reference_epsilon(1.0, 5000), 0.1, rtol=1e-6)
    eps = jnp.float32(1.0)
    for _ in range(4):
        eps = sch.reference_epsilon(eps, 1)
    np.testing.assert_allclose(sch.reference_epsilon(1.0, 4), eps, rtol=1e-6)


def test_warmup_epsilon():
    np.testing.assert_allclose(sch.warmup_epsilon(0.3, 0), 1.0)
    np.testing.assert_allclose(sch.warmup_epsilon(0.3, 999), 1.0)
    np.testing.assert_allclose(sch.warmup_epsilon(0.3, 1000), 0.3, rtol=1e-6)
    np.testing.assert_allclose(sch.warmup_epsilon(0.3, 10, warmup_steps=5), 0.3, rtol=1e-6)


def test_linear_epsilon():
    np.testing.assert_allclose(sch.linear_epsilon(0), 1.0)
    np.testing.assert_allclose(sch.linear_epsilon(5000), 0.55, rtol=1e-6)
    np.testing.assert_allclose(sch.linear_epsilon(10_000), 0.1, rtol=1e-6)
    np.testing.assert_allclose(sch.linear_epsilon(20_000), 0.1, rtol=1e-6)


def test_explorer_random_prob():
    np.testing.assert_allclose(sch.explorer_random_prob(0), 1.0)
    np.testing.assert_allclose(sch.explorer_random_prob(10_000), 0.7, rtol=1e-5)
    np.testing.assert_allclose(sch.explorer_random_prob(30_000), 0.1, rtol=1e-5)
    np.testing.assert_allclose(sch.explorer_random_prob(1_000_000), 0.1, rtol=1e-6)


def test_fixed_dtype_jit_and_vmap():
    eps = jnp.array([1.0, 0.5, 0.1005], jnp.float32)
    n = jnp.array([0, 2, 3], jnp.int32)
    out = jax.jit(jax.vmap(sch.reference_epsilon))(eps, n)
    np.testing.assert_allclose(out, [1.0, 0.498, 0.1], rtol=1e-6)
    out = jax.jit(sch.paper_epsilon, static_argnames="factor")(eps, n, factor=0.5)
    np.testing.assert_allclose(out, [1.0, 0.125, 0.1], rtol=1e-6)
    for value in (
        sch.paper_epsilon(1, 1, factor=0.9),
        sch.reference_epsilon(1, 1),
        sch.warmup_epsilon(1, 1),
        sch.linear_epsilon(3),
        sch.explorer_random_prob(3),
    ):
        assert value.dtype == jnp.float32 and not value.weak_type
