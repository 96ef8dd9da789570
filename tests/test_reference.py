"""The JAX energy agrees with the sequential NumPy + Clarabel reference on random V."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jaxdex.kernels import energy as ken

from jaxdex import reference
from jaxdex.problem import build_problem
from jaxdex.scene import load_scene

# the energy as the planner runs it: build_problem's default cold iterations (20). (With
# 300 iterations the session-3 IPM's total force on box_3f_rotate came out 28 % above
# Clarabel's: a solver quirk noted in the force issue, not the energy's.)
SCENES = ["planar_disk_2f", "planar_box_3f", "box_3f_rotate", "sphere_3f_roll"]
CHAINS = 12


@pytest.mark.slow
@pytest.mark.parametrize("name", SCENES)
def test_jax_energy_agrees_with_reference(name):
    pr = build_problem(load_scene(f"configs/scenes/{name}.toml"), dtype=jnp.float64)
    st = pr.static
    V = jax.random.randint(jax.random.PRNGKey(7), (CHAINS, st.n, st.k), 0, st.n_symbols)
    bd = jax.jit(jax.vmap(lambda a, v: ken.breakdown(st, a, v), in_axes=(None, 0)))(
        pr.arrays, V
    )
    bd = jax.tree.map(np.asarray, bd)
    ref = reference.ReferenceEnergy(pr)
    same_c = same_e = total = 0
    f_jax = f_ref = 0.0
    for c in range(CHAINS):
        t = ref.terms(np.asarray(V[c]))
        same_c += np.sum(t.collision == bd["collision"][c])
        same_e += np.sum(t.equilibrium == bd["equilibrium"][c])
        total += st.n + 1
        both = ~t.equilibrium & ~bd["equilibrium"][c]
        f_ref += t.force[both].sum()
        f_jax += bd["force"][c][both].sum()
        np.testing.assert_array_equal(t.changes, bd["changes"][c])
        np.testing.assert_array_equal(t.workspace, bd["workspace"][c])
    assert same_c / total >= 0.99
    assert same_e / total >= 0.99
    if f_ref > 0:
        assert abs(f_jax - f_ref) <= 0.02 * f_ref


def test_reference_anneal_keeps_its_best():
    pr = build_problem(load_scene("configs/scenes/planar_disk_2f.toml"), dtype=jnp.float64)
    res = reference.anneal(pr, steps=12, seed=0, incremental=True)
    assert res.evaluations == 13
    assert res.best_energy <= res.energies[0]
    assert res.best_energy == pytest.approx(reference.ReferenceEnergy(pr).energy(res.best_V))
    full = reference.anneal(pr, steps=12, seed=0, incremental=False)
    np.testing.assert_array_equal(full.best_V, res.best_V)
    np.testing.assert_allclose(full.energies, res.energies, rtol=1e-9)
