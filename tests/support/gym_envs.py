"""Gymnasium environments of the test suite, registered on import: ``gymnasium.make("tests.support.gym_envs:<id>")``
imports this module first (Gymnasium's ``module:id`` form), in any process, the rounding probe's worker included.

- ``UnboundedPendulum-v0``: ``Pendulum-v1`` with an unbounded action space (``Box(-inf, inf)``) and no torque limit.
"""

from __future__ import annotations

import numpy as np

__all__ = ["UnboundedPendulum", "UNBOUNDED_PENDULUM"]

#: the id ``gymnasium.make`` takes (the module first, so that it registers the environment)
UNBOUNDED_PENDULUM = "tests.support.gym_envs:UnboundedPendulum-v0"


def _pendulum_class():
    from gymnasium.envs.classic_control.pendulum import PendulumEnv

    return PendulumEnv


class UnboundedPendulum(_pendulum_class()):  # type: ignore[misc]
    """``Pendulum-v1``'s equations with no torque limit: its action space is ``Box(-inf, inf, (1,))``."""

    def __init__(self, **kwargs):
        import gymnasium

        super().__init__(**kwargs)
        self.max_torque = np.inf  # the environment's own clip to ±max_torque is then none
        self.action_space = gymnasium.spaces.Box(low=-np.inf, high=np.inf, shape=(1,), dtype=np.float32)


def _register() -> None:
    import gymnasium

    if "UnboundedPendulum-v0" not in gymnasium.registry:
        gymnasium.register(id="UnboundedPendulum-v0", entry_point=UnboundedPendulum, max_episode_steps=200)


_register()
