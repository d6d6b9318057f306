"""hfojax: Half Field Offense in pure JAX, with the paper's learning system."""

__version__ = "0.1.0"

from hfojax.env.actions import Action
from hfojax.env.environment import EnvState, HFOEnv
from hfojax.errors import InputError
from hfojax.env.params import EnvParams, from_server_param, make_params
from hfojax.env.referee import GOAL, IN_GAME, OUT_OF_BOUNDS, OUT_OF_TIME, OUTCOME_NAMES

try:  # gym-soccer's ids through Gymnasium (hfojax.env.wrappers.gymnasium)
    import gymnasium  # noqa: F401
except ImportError:
    pass
else:
    from hfojax.env.wrappers import gymnasium as soccer

    soccer.register()

__all__ = ["Action", "EnvParams", "EnvState", "HFOEnv", "InputError", "from_server_param",
           "make_params", "GOAL", "IN_GAME", "OUT_OF_BOUNDS", "OUT_OF_TIME", "OUTCOME_NAMES"]
