"""The env pipeline: task registry, dm_env wrappers, the factory, headless GL selection.

    from dreaming_cli.envs import select_gl_backend, make_env
    select_gl_backend()                       # first: dm_control fixes its GL backend on import
    env = make_env("cup-catch", seed=0)       # dm_env.Environment, obs {"image": uint8 64x64x3}

Importing this package imports neither dm_control nor mujoco.
"""
from dreaming_cli.envs.factory import make_env
from dreaming_cli.envs.gl import select_gl_backend
from dreaming_cli.envs.registry import TaskInfo, all_tasks, dmc_tasks, paper_tasks, resolve

__all__ = [
    "TaskInfo", "all_tasks", "dmc_tasks", "make_env", "paper_tasks", "resolve",
    "select_gl_backend",
]
