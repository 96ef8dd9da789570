"""Local device counts and 1-D meshes for batch-parallel kernels (``shard_map``).

A kernel that splits a batch axis over devices uses ``dividing_devices`` to choose how
many (the most that divide the batch) and ``local_mesh`` to lay them out.
"""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh


def dividing_devices(n: int, limit: int | None = None) -> int:
    """The largest d <= ``limit`` (default: the local device count) that divides n."""
    d = jax.local_device_count() if limit is None else limit
    while d > 1 and n % d:
        d -= 1
    return max(d, 1)


def local_mesh(devices: int, axis: str) -> Mesh:
    """1-D mesh ``(axis,)`` over the first ``devices`` local devices."""
    return Mesh(np.asarray(jax.local_devices()[:devices]), (axis,))
