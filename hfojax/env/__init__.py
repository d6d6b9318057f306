"""The environment: Half Field Offense 1v0 as pure JAX functions, in gymnax's interface.

It imports no other layer of hfojax (only `hfojax.errors`). Modules, in the order a
step runs them: `params` (EnvParams: the server's constants and HFO's rules),
`actions` (parametrised actions and the agent library's rewrite), `physics` (one
server cycle), `referee` (goals, outs, time limits), `rewards`, `features` (HFO's 59
low-level features), `environment` (HFOEnv: reset and step); beside them `rng` (the
step's draws), `xla_barrier` (a fusion barrier for XLA's CPU compiler), `spaces`,
`rollout` (batched episodes of a fixed policy), `scripted` (the scripted agent),
`render` (pictures), `golden` (the replay of the real server's recordings) and
`wrappers.gymnasium` (gym-soccer's tasks through Gymnasium).
"""

from hfojax.env.actions import Action
from hfojax.env.environment import EnvState, HFOEnv
from hfojax.env.params import EnvParams, from_server_param, make_params
from hfojax.env.referee import GOAL, IN_GAME, OUT_OF_BOUNDS, OUT_OF_TIME, OUTCOME_NAMES

__all__ = ["Action", "EnvParams", "EnvState", "HFOEnv", "from_server_param", "make_params",
           "GOAL", "IN_GAME", "OUT_OF_BOUNDS", "OUT_OF_TIME", "OUTCOME_NAMES"]
