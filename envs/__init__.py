"""TorchRL environments (installed as ``eyerl.envs``): EyeGym (search and demo modes), its
factories, and the real-robot env.

Importing this package registers ``"eyerl/EyeGym-v0"`` with gymnasium.
"""

from .actions import ACTION_SETS, DIRECTIONS, EyeActionSet
from .demo_env import make_demo_env
from .demo_mode import DemoModeConfig, DemoPlayback
from .eyegym import EyeDynamics, EyeGym, EyeGymConfig
from .factory import make_search_env
from .gym import EyeGymEnv, register
from .real import RealEnvConfig, RealEyeRobotEnv

register()

__all__ = [
    "ACTION_SETS",
    "DIRECTIONS",
    "DemoModeConfig",
    "DemoPlayback",
    "EyeActionSet",
    "EyeDynamics",
    "EyeGym",
    "EyeGymConfig",
    "EyeGymEnv",
    "RealEnvConfig",
    "RealEyeRobotEnv",
    "make_demo_env",
    "make_search_env",
]
