"""The governed pack as a registered environment: ``battery_env/GovernedPack-v0``.

``gym.make("battery_env/GovernedPack-v0", governor="lmrg", n_series=2, n_parallel=2)`` is
``GovernedPackEnv(PackEnv(n_series=2, n_parallel=2), "lmrg")`` under Gymnasium's usual
wrappers (the env checker, order enforcing and ``TimeLimit`` of 3600 steps, which here
counts the governed steps), and ``gym.make_vec("battery_env/GovernedPack-v0", num_envs=N,
governor="lmrg", ...)`` is ``GovernedPackVectorEnv(PackVectorEnv(N, ...), "lmrg")``, the
native vector env of the id (its trajectories equal ``SyncVectorEnv`` of N ``gym.make``
envs of the id bit for bit, as :class:`~governors.batch_pack.GovernedPackVectorEnv`'s
equal ``GovernedPackEnv``'s). The ungoverned ``battery_env/Pack-v0`` is unchanged.

Arguments of both: ``governor`` (``"mrg"``, the default: :class:`~governors.batch.PackMRG`
and :class:`~governors.batch_pack.BatchPackMRG`; ``"lmrg"``:
:class:`~governors.pack_lmrg.PackLMRG` and :class:`~governors.pack_lmrg.BatchPackLMRG`),
``governor_kwargs`` (the governor's options, e.g. ``{"horizon": 2.0}``), and everything
:class:`~battery_env.envs.PackEnv` takes (``n_series``, ``n_parallel``, ``spread``,
``control``, ...). A name, not an object, selects the governor, so that the spec
(``env.spec.kwargs``) can rebuild the env.
"""

from __future__ import annotations

from typing import Any

from battery_env._checks import ArgumentTypeError, choice
from battery_env.envs.pack import PackEnv
from battery_env.envs.pack_vector import PackVectorEnv

from .batch import GovernedPackEnv, PackMRG
from .batch_pack import BatchPackMRG, GovernedPackVectorEnv
from .pack_lmrg import BatchPackLMRG, PackLMRG

__all__ = ["GOVERNORS", "make_governed_pack", "make_governed_pack_vector"]

#: The governor names of the id: (single pack's class, batched class).
GOVERNORS: dict[str, tuple[type, type]] = {
    "mrg": (PackMRG, BatchPackMRG),
    "lmrg": (PackLMRG, BatchPackLMRG),
}


def _governor_args(governor: Any, governor_kwargs: Any) -> tuple[str, dict[str, Any]]:
    """``governor`` as a known name and ``governor_kwargs`` as a dict; errors name them."""
    if not isinstance(governor, str):
        raise ArgumentTypeError(
            f"governor: a name, one of {sorted(GOVERNORS)}, got {type(governor).__name__} "
            "(for an instance or a factory, wrap the env with GovernedPackEnv yourself)"
        )
    name = choice("governor", governor, tuple(GOVERNORS))
    if governor_kwargs is None:
        return name, {}
    if not isinstance(governor_kwargs, dict):
        raise ArgumentTypeError(
            f"governor_kwargs: a dict of the governor's options, got "
            f"{type(governor_kwargs).__name__}"
        )
    return name, dict(governor_kwargs)


def make_governed_pack(
    governor: str = "mrg", governor_kwargs: dict[str, Any] | None = None, **kwargs: Any
) -> GovernedPackEnv:
    """The entry point of ``battery_env/GovernedPack-v0``: a pack under its governor.

    Parameters
    ----------
    governor : {"mrg", "lmrg"}
        The pack governor: :class:`~governors.batch.PackMRG` or
        :class:`~governors.pack_lmrg.PackLMRG`.
    governor_kwargs : dict, optional
        Its options (``horizon``, ``tol``, ``relinearize``, ...).
    **kwargs
        :class:`~battery_env.envs.PackEnv` arguments.

    Returns
    -------
    GovernedPackEnv
        Its ``unwrapped`` is the :class:`~battery_env.envs.PackEnv`.
    """
    name, gkw = _governor_args(governor, governor_kwargs)
    env = PackEnv(**kwargs)
    return GovernedPackEnv(env, GOVERNORS[name][0](env, **gkw))


def make_governed_pack_vector(
    num_envs: int,
    governor: str = "mrg",
    governor_kwargs: dict[str, Any] | None = None,
    **kwargs: Any,
) -> GovernedPackVectorEnv:
    """The ``vector_entry_point`` of ``battery_env/GovernedPack-v0``: N governed packs on
    one batched model (:class:`~governors.batch_pack.GovernedPackVectorEnv` of a
    :class:`~battery_env.envs.PackVectorEnv`).

    Parameters
    ----------
    num_envs : int
        Packs.
    governor, governor_kwargs
        As for :func:`make_governed_pack` (the batched classes
        :class:`~governors.batch_pack.BatchPackMRG`,
        :class:`~governors.pack_lmrg.BatchPackLMRG`).
    **kwargs
        :class:`~battery_env.envs.PackVectorEnv` arguments (those of the pack, and
        ``max_episode_steps``, ``batch_threads``).
    """
    name, gkw = _governor_args(governor, governor_kwargs)
    venv = PackVectorEnv(num_envs=num_envs, **kwargs)
    return GovernedPackVectorEnv(venv, GOVERNORS[name][1](venv, **gkw))
