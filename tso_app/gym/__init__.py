"""The twin as Gymnasium environments: ``tso/Env1-v0``, ``tso/Env2-v0``, ``tso/Env3-v0``
(the paper's three scene generators, fingertip mode; ``tso_app.gym.env``).

Importing this module registers them (gymnasium must be installed: ``pip install
'tso-app[gym]'``). ``import tso_app`` registers them too, without importing gymnasium itself:
at once if gymnasium is already imported, else the moment it is (``tso_app._lazy``). In a
process that imported neither, such as a fresh Ray worker, name the module in the id and
gymnasium imports it first::

    gymnasium.make("tso_app.gym:tso/Env1-v0")

The entry points are strings, so registering imports none of the twin, torch or mujoco.
"""

from __future__ import annotations

import gymnasium

ENV_IDS = {"tso/Env1-v0": "env1", "tso/Env2-v0": "env2", "tso/Env3-v0": "env3"}
ENTRY_POINT = "tso_app.gym.env:SingulationGymEnv"


def register_envs() -> None:
    """Register the three environments (again: a no-op)."""
    for env_id, env in ENV_IDS.items():
        if env_id not in gymnasium.registry:
            # No max_episode_steps: the episode's time limit is the outcome rule's ([episode]
            # max_steps), reported as truncated by the environment itself.
            gymnasium.register(env_id, entry_point=ENTRY_POINT, kwargs={"env": env}, nondeterministic=False)


register_envs()
