"""finstab's Gymnasium ids in RLlib's env registry, so that
``PPOConfig().environment("finstab/FinStab-v0", env_config={...})`` works in every EnvRunner.

RLlib's EnvRunners are other processes: a plain Gymnasium id there is looked up in a
Gymnasium registry that finstab, never imported in that process, has not filled (RLlib then
fails in the EnvRunner with ``NamespaceNotFound``, and the driver shows only an
``IndexError``). An id in RLlib's own registry (:func:`ray.tune.registry.register_env`)
reaches every process of the cluster with its creator, which imports finstab where it runs.
:func:`register` puts finstab's ids there when the driver imports finstab after Ray's
registry, or, through ``wrapt``'s post-import hook, as soon as it imports Ray's registry
after finstab. Without ``wrapt`` (a dependency of the ``rllib`` extra) only the first order
works; the ``finstab:finstab/FinStab-v0`` id (Gymnasium's ``module:id`` form) always does.
"""

from __future__ import annotations

import functools
import sys
from collections.abc import Mapping
from typing import Any, cast

#: The module whose import makes RLlib's registry available.
REGISTRY_MODULE = "ray.tune.registry"


def creator(base: Mapping[str, Any], ctx: Mapping[str, Any] | None = None) -> Any:
    """RLlib's env creator for one of finstab's ids: ``base`` is the id's registered keyword
    arguments, ``ctx`` RLlib's ``env_config`` (an ``EnvContext``). Both together are one
    configuration mapping, read exactly as :class:`finstab.FinStabEnv` reads its ``config``
    when RLlib hands it the env_config on the env-class path: flat configuration keys, the
    front ends' keyword arguments, and ``config`` (the configuration they override). With
    ``num_envs`` in ``ctx`` (RLlib's vector entry point) it returns a
    :class:`finstab.FinStabVectorEnv`, else a :class:`finstab.FinStabEnv`."""
    mapping = {**base, **dict(ctx or {})}
    num_envs = mapping.pop("num_envs", None)
    if num_envs is None:
        from finstab.env import FinStabEnv

        return FinStabEnv(mapping)
    from finstab.vector import FinStabVectorEnv

    return FinStabVectorEnv(int(num_envs), mapping)


def register(_module: Any = None) -> None:
    """Registers every ``finstab/`` Gymnasium id with RLlib's env registry (once each)."""
    import gymnasium
    from ray.tune.registry import ENV_CREATOR, _global_registry, register_env

    for env_id, spec in list(gymnasium.registry.items()):
        if env_id.startswith("finstab/") and not cast(Any, _global_registry).contains(ENV_CREATOR, env_id):
            register_env(env_id, functools.partial(creator, dict(spec.kwargs)))


def install() -> None:
    """Registers now if Ray's registry is imported, else when it is (``wrapt``'s hook)."""
    if REGISTRY_MODULE in sys.modules:
        register()
        return
    try:
        import wrapt
    except ImportError:
        return
    wrapt.register_post_import_hook(register, REGISTRY_MODULE)
