"""Importing this module registers every task's gymnasium id (`gym_env.register_all()`): that is
its one purpose, so that `gym.make("dreaming_cli.envs.gym_register:dreaming/cup-catch-v1")`
imports and registers in one call (gymnasium ≥ 1.0 has no plugin entry points). Registering
lists the DMC tasks, which imports dm_control and so fixes its GL backend: the headless one the
CLI picks, unless you set `MUJOCO_GL` yourself.
"""
from dreaming_cli.envs.gym_env import register_all

register_all()
