"""One env wrapper for collection and evaluation: robot + two cameras + clock + safety + recording."""
from diffusion_framework.env.env import RobotEnv, TaskInfo
from diffusion_framework.env.factory import make_env, make_teleop

__all__ = ["RobotEnv", "TaskInfo", "make_env", "make_teleop"]
