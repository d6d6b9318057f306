"""Policies in the two calling conventions the tests use."""

import inspect


def two_arg(policy):
    """`policy(key, obs)` from a (key, obs) or a (policy_params, key, obs) policy."""
    if len(inspect.signature(policy).parameters) == 3:
        return lambda key, obs: policy(None, key, obs)
    return policy
