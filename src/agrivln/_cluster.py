"""Joining a Ray cluster, shared by ``agrivln eval --ray`` and ``agrivln world generate --ray``.

Ray is an optional dependency (the ``ray`` extra); it loads only here, when asked for.
"""

from __future__ import annotations

import os
from typing import Any

RAY_HINT = "pip install 'agrivln[ray]'"
"""How to install what ``--ray`` needs."""


class RayMissingError(RuntimeError):
    """``--ray`` was asked for but Ray is not installed; the message says how to install it."""


def import_ray() -> Any:
    """The ``ray`` module.

    Raises:
        RayMissingError: Ray is not installed (the message names the extra).
    """
    try:
        import ray
    except ImportError:
        raise RayMissingError(f"--ray needs Ray, which is not installed: {RAY_HINT}") from None
    return ray


def join_cluster(address: str | None) -> Any:
    """Join the cluster at ``address`` (else ``RAY_ADDRESS``), or start a local one; a
    process already connected stays on its cluster.

    Returns:
        The ``ray`` module, initialised.
    """
    ray = import_ray()
    if not ray.is_initialized():
        address = address or os.environ.get("RAY_ADDRESS") or None
        # Ray's own warnings (a resource request no node can meet, a worker that died) reach
        # the user through the driver's output.
        kwargs: dict[str, Any] = {"address": address, "log_to_driver": True}
        if address is None:
            kwargs["include_dashboard"] = False
        ray.init(**kwargs)
    return ray


__all__ = ["RAY_HINT", "RayMissingError", "import_ray", "join_cluster"]
