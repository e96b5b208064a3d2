"""TorchRL environments (installed as ``eyerl.envs``): EyeGym and its factory.

Importing this package registers ``"eyerl/EyeGym-v0"`` with gymnasium.
"""

from .actions import ACTION_SETS, DIRECTIONS, EyeActionSet
from .eyegym import EyeDynamics, EyeGym, EyeGymConfig
from .factory import make_search_env
from .gym import EyeGymEnv, register
from .real import RealEnvConfig, RealEyeRobotEnv

register()

__all__ = [
    "ACTION_SETS",
    "DIRECTIONS",
    "EyeActionSet",
    "EyeDynamics",
    "EyeGym",
    "EyeGymConfig",
    "EyeGymEnv",
    "RealEnvConfig",
    "RealEyeRobotEnv",
    "make_search_env",
]
