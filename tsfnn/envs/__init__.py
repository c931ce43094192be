"""Gymnasium environments of tsfnn (extra ``gym``): ``gymnasium.make("tsfnn/Suspension-v0", experiment=PATH)``.

The environment is registered when this module is imported; without the import,
``gymnasium.make("tsfnn.envs:tsfnn/Suspension-v0", ...)`` (Gymnasium's ``module:id`` form) imports it. Gymnasium
>= 1.0 loads no environments from package entry points (its ``gymnasium.envs`` plugin group was removed in 1.0:
``make("tsfnn/Suspension-v0")`` alone raises ``NamespaceNotFound``), so these two are the ways in
(tests/test_envs.py runs each in a fresh interpreter). The registration's ``entry_point`` string
``"tsfnn.envs.suspension:SuspensionEnv"`` loads the class only when an environment is made, and its
``vector_entry_point`` ``"tsfnn.envs.vector:SuspensionVectorEnv"`` the vector environment's, which
``gymnasium.make_vec("tsfnn/Suspension-v0", num_envs=N, ...)`` makes (:mod:`tsfnn.envs.vector`).
"""

from gymnasium.envs.registration import register, registry

__all__ = ["SuspensionEnv", "SuspensionVectorEnv", "ENV_ID", "register_envs"]

ENV_ID = "tsfnn/Suspension-v0"
"""The environment's Gymnasium id: ``gymnasium.make(ENV_ID, experiment=PATH)`` after ``import tsfnn.envs``."""


def register_envs() -> None:
    """Register ``tsfnn/Suspension-v0`` (once: calling it again changes nothing)."""
    if ENV_ID not in registry:
        register(
            id=ENV_ID,
            entry_point="tsfnn.envs.suspension:SuspensionEnv",
            vector_entry_point="tsfnn.envs.vector:SuspensionVectorEnv",
        )


register_envs()


def __getattr__(name: str):
    if name == "SuspensionEnv":
        from .suspension import SuspensionEnv

        return SuspensionEnv
    if name == "SuspensionVectorEnv":
        from .vector import SuspensionVectorEnv

        return SuspensionVectorEnv
    raise AttributeError(f"module 'tsfnn.envs' has no attribute {name!r}")
