"""Chains sharded over 4 fake CPU devices give the same plans as on one device."""

import textwrap

import pytest
from fake_devices import run_with_devices

SCRIPT = textwrap.dedent(
    """
    import json, sys
    import jax
    jax.config.update("jax_enable_x64", True)
    from jaxdex.jaxsetup import enable_compilation_cache
    enable_compilation_cache()
    import jax.numpy as jnp
    import numpy as np
    from jaxdex import sharding
    from jaxdex.kernels import anneal
    from jaxdex.kernels import schedules as sch

    W = jnp.asarray(np.random.default_rng(1).normal(size=(4, 3, 5)))
    P2 = jnp.asarray(np.random.default_rng(2).normal(size=(5, 5)))

    def energy(V, aux):
        e = jnp.take_along_axis(W, V[..., None], -1).sum() + P2[V[:-1], V[1:]].sum()
        return e, aux + 1.0  # aux: a per-chain counter (carried only when accepted)

    prob = anneal.Problem(energy, 4, 3, 5, jnp.zeros(()))
    params = anneal.AnnealParams(sch.geometric(2.0, T_end=1e-2, n_steps=300), 5.0)
    out = {"devices": len(jax.devices())}
    for mode, R in (("chains", 1), ("tempering", 4)):
        res = {}
        for shard in (False, True):
            r = anneal.run(jax.random.key(42), prob, 32, chunk=64, params=params, mode=mode,
                           replicas=R, shard=shard)
            res[shard] = r
        a, b = res[False], res[True]
        out[mode] = {
            "n_dev_sharded": len(b.state.V.sharding.device_set),
            "n_dev_plain": len(a.state.V.sharding.device_set),
            "best_V_equal": bool(np.array_equal(a.state.best_V, b.state.best_V)),
            "V_equal": bool(np.array_equal(a.state.V, b.state.V)),
            "aux_equal": bool(np.array_equal(a.state.aux, b.state.aux)),
            "best_E_maxdiff": float(np.max(np.abs(np.asarray(a.state.best_energy)
                                                  - np.asarray(b.state.best_energy)))),
            "best_energy": [a.best_energy, b.best_energy],
            "swaps": [int(a.stats.swap_accepted.sum()), int(b.stats.swap_accepted.sum())],
        }
    mesh = sharding.chain_mesh(6)
    out["mesh_for_6"] = int(mesh.devices.size)
    # the relaxed force solve split over the 4 devices (50 problems, padded) = 1 device
    from jaxdex.force import random_problems
    from jaxdex.kernels.force import solve_relaxed
    pr = random_problems(3, 50, 3)
    fa = [pr[x] for x in ("points", "normals", "mu", "wrench", "com", "f_min")]
    one = solve_relaxed(*fa, iters=12)
    four = solve_relaxed(*fa, iters=12, devices=4, tile=16)
    out["force_total_maxrel"] = float(np.max(np.abs(np.asarray(four.total)
                                                    / np.asarray(one.total) - 1)))
    out["force_feasible_equal"] = bool(np.array_equal(one.feasible, four.feasible))
    json.dump(out, sys.stdout)
    """
)


@pytest.mark.slow
def test_four_fake_devices_match_one_device():
    out = run_with_devices(SCRIPT, 4)
    assert out["devices"] == 4
    assert out["mesh_for_6"] == 3  # largest device count dividing 6 chains
    for mode in ("chains", "tempering"):
        o = out[mode]
        assert o["n_dev_sharded"] == 4 and o["n_dev_plain"] == 1
        assert o["best_V_equal"] and o["V_equal"] and o["aux_equal"], o
        assert o["best_E_maxdiff"] <= 1e-12, o
    assert out["tempering"]["swaps"][0] == out["tempering"]["swaps"][1] > 0
    assert out["force_feasible_equal"] and out["force_total_maxrel"] <= 1e-9, out
