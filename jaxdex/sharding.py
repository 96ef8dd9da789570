"""Put the chain axis of annealing state on a 1-D device mesh named "chains".

``shard_chains(tree)`` places every array leaf whose leading axis has length C (the
number of chains) as ``NamedSharding(mesh, P("chains"))`` and replicates the rest.
Jitted engine functions then run data-parallel over devices (GSPMD); per-chain results
are identical to a single-device run because every chain's random numbers come from
``split(key, C)`` independently of the layout.

The mesh uses the largest number of local devices (1..D, in order) that divides C.
Multi-host: call ``jax.distributed.initialize`` first and fold ``jax.process_index()``
into the key; this module only uses local devices.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import jax
import numpy as np
from jax.sharding import AxisType, Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from jaxdex.kernels.devices import dividing_devices

AXIS = "chains"


def chain_mesh(n_chains: int | None = None, devices: Sequence[Any] | None = None) -> Mesh:
    """1-D mesh ("chains",) over ``devices`` (default: all local devices).

    With ``n_chains``, uses the first d devices for the largest d dividing n_chains.
    """
    devs = list(jax.local_devices() if devices is None else devices)
    d = len(devs) if n_chains is None else dividing_devices(n_chains, len(devs))
    # Auto axis: shardings propagate through the engine's jit (GSPMD) instead of being
    # part of array types, so the engine code needs no sharding annotations.
    return jax.make_mesh((d,), (AXIS,), axis_types=(AxisType.Auto,), devices=devs[:d])


def shard_chains(tree: Any, mesh: Mesh | None = None, n_chains: int | None = None) -> Any:
    """Copy of ``tree`` with leading-axis-C leaves sharded over "chains", others replicated.

    ``n_chains`` defaults to the leading length of the first leaf with ndim >= 1.
    """
    leaves = jax.tree_util.tree_leaves(tree)
    if n_chains is None:
        n_chains = next((np.shape(x)[0] for x in leaves if np.ndim(x) >= 1), 1)
    mesh = chain_mesh(n_chains) if mesh is None else mesh
    split = NamedSharding(mesh, P(AXIS))
    repl = NamedSharding(mesh, P())

    def put(x):
        if np.ndim(x) >= 1 and np.shape(x)[0] == n_chains:
            return jax.device_put(x, split)
        return jax.device_put(x, repl)

    return jax.tree_util.tree_map(put, tree)


def gather(tree: Any) -> Any:
    """Host numpy copy of a (possibly sharded) pytree."""
    return jax.tree_util.tree_map(np.asarray, tree)
