"""Energy terms on hand-built planar situations, checked against closed forms and Clarabel.

All scenes here share one static shape (2D rectangle, k = 2, n = 4) so one compile of
``breakdown`` serves every test. Closed forms on a flat side: a disk fingertip sliding with
speed v moves its contact and its centre by v * t along the side (flat side: K_o = 0).
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jaxdex.kernels import energy as ken

from jaxdex.force import solve_exact
from jaxdex.problem import build_problem, object_path
from jaxdex.scene import parse_scene

HX, HY = 0.04, 0.025
R_TIP = 0.01
V_MAX = 0.02
PHASE_T = 0.5
N = 4
MASS = 0.15


def _scene(contacts, mu=0.8, workspace=None, goal_angle=0.0):
    agents = []
    for i, c in enumerate(contacts):
        a = {"name": f"a{i}", "radius": R_TIP, "mu": mu, "f_min": 0.1, "contact": list(c)}
        if workspace is not None and workspace[i] is not None:
            a["workspace"] = workspace[i]
        agents.append(a)
    data = {
        "name": "rect",
        "dim": 2,
        "gravity": [0.0, -9.81],
        "object": {"shape": "rectangle", "half_extents": [HX, HY], "mass": MASS},
        "agents": agents,
        "task": {
            "kind": "object_manipulation",
            "start": {"position": [0.0, 0.1], "angle": 0.0},
            "goal": {"position": [0.0, 0.1], "angle": goal_angle},
        },
        "planner": {"phases": N, "phase_time": PHASE_T, "v_max": V_MAX, "w_max": 2.0,
                    "substeps": 4},
    }
    return parse_scene(data, "test")


def _problem(scene):
    return build_problem(scene, dtype=jnp.float64, cold_iters=120)


_BD = {}


def _breakdown(pr, V):
    st = pr.static
    if st not in _BD:
        _BD[st] = jax.jit(lambda arr, V: ken.breakdown(st, arr, V))
    out = _BD[st](pr.arrays, jnp.asarray(V, jnp.int32))
    return jax.tree.map(np.asarray, out)


def _V(pr, rows):
    sy = list(pr.static.symbols)
    return np.asarray([[sy.index(s) for s in r] for r in rows], np.int32)


def test_fingertip_overlap_sets_collision():
    # both on the top side (+y face; its counter-clockwise tangent is -x)
    pr = _problem(_scene([(-0.01, HY), (0.015, HY)]))
    for sym, sign in (("+v", -1.0), ("-v", 1.0)):
        V = _V(pr, [[("0"), sym]] + [["0", "0"]] * (N - 1))
        bd = _breakdown(pr, V)
        x1 = 0.015 + sign * V_MAX * PHASE_T  # closed form after phase 1, then at rest
        gap = abs(x1 - (-0.01)) - 2 * R_TIP
        expect = gap < float(pr.arrays.margin)
        assert bool(bd["agent_pair"][1]) == expect
        assert np.all(bd["collision"][1:] == expect)
        np.testing.assert_allclose(bd["min_pair_gap"][1], gap, atol=1e-9)
        np.testing.assert_allclose(bd["tip_center"][1, 1, 0], x1, atol=1e-9)
    assert not bd["collision"][0]


def test_contact_leaving_its_side_is_a_collision():
    pr = _problem(_scene([(HX, 0.0), (-HX, 0.0)]))
    V = _V(pr, [["+v", "0"]] * N)
    bd = _breakdown(pr, V)
    s = V_MAX * PHASE_T * np.arange(N + 1)  # contact coordinate along the +x side
    expect = s > HY
    assert np.array_equal(bd["chart"], expect)
    assert np.array_equal(bd["collision"], expect)
    assert np.array_equal(~bd["valid"][:, 0], expect)


def test_gravity_not_held_by_pushing_from_above():
    pr = _problem(_scene([(-0.02, HY), (0.02, HY)], mu=0.3))
    V = np.zeros((N, 2), np.int32)
    bd = _breakdown(pr, V)
    assert np.all(bd["equilibrium"])
    # independent: Clarabel on the closed-form contacts
    pts = np.array([[-0.02, 0.1 + HY, 0.0], [0.02, 0.1 + HY, 0.0]])
    nrm = np.array([[0.0, -1.0, 0.0], [0.0, -1.0, 0.0]])
    w = np.array([0.0, -9.81 * MASS, 0.0, 0.0, 0.0, 0.0])
    r = solve_exact(pts, nrm, 0.3, w, com=np.array([0.0, 0.1, 0.0]), cone="soc", f_min=0.1)
    assert not r.feasible
    np.testing.assert_allclose(bd["point"][0], pts, atol=1e-12)
    np.testing.assert_allclose(bd["normal"][0], nrm, atol=1e-12)


def test_side_grasp_holds_and_force_sum_matches_clarabel():
    pr = _problem(_scene([(HX, 0.0), (-HX, 0.0)]))
    V = np.zeros((N, 2), np.int32)
    bd = _breakdown(pr, V)
    assert not np.any(bd["equilibrium"])
    pts = np.array([[HX, 0.1, 0.0], [-HX, 0.1, 0.0]])
    nrm = np.array([[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    w = np.array([0.0, -9.81 * MASS, 0.0, 0.0, 0.0, 0.0])
    mu = 0.8 * float(pr.arrays.mu_margin)  # resting contacts are planned with the margin
    r = solve_exact(pts, nrm, mu, w, com=np.array([0.0, 0.1, 0.0]), cone="soc", f_min=0.1)
    assert r.feasible
    np.testing.assert_allclose(bd["force"], r.total, rtol=0.02)
    E, terms = jax.jit(lambda a, V: ken.energy(pr.static, a, V))(pr.arrays, jnp.asarray(V))
    w8 = pr.arrays.weights
    np.testing.assert_allclose(float(E), float(w8.Kf) * N * r.total, rtol=0.02)


def test_sliding_contact_friction_opposes_slip():
    # left agent slides down (+v on the -x side runs along -y); kinetic friction on the
    # object then points down too (the tip drags the object along its motion)
    pr = _problem(_scene([(HX, 0.0), (-HX, 0.0)]))
    V = _V(pr, [["0", "+v"]] + [["0", "0"]] * (N - 1))
    bd = _breakdown(pr, V)
    np.testing.assert_allclose(bd["slip"][1, 1], [0.0, 1.0, 0.0], atol=1e-9)
    assert np.all(bd["slip"][2:] == 0) and np.all(bd["slip"][0] == 0)
    if not bd["equilibrium"][1]:
        f = bd["forces"][1, 1]
        mu = 0.8
        # on the ray lambda (n - mu s): tangential = -mu * normal component along s
        np.testing.assert_allclose(f[1], -mu * f[0], rtol=1e-6, atol=1e-9)


def test_symbol_changes_and_workspace_count():
    ws = [{"shape": "box", "center": [HX + R_TIP, 0.1], "half_extents": [0.005, 0.012]}, None]
    pr = _problem(_scene([(HX, 0.0), (-HX, 0.0)], workspace=ws))
    V = _V(pr, [["+v", "0"], ["+v", "+w"], ["0", "-w"], ["-v", "-w"]])
    bd = _breakdown(pr, V)
    np.testing.assert_array_equal(bd["changes"], [2, 2])
    # agent 0 centre y after each phase: +0.01 per sliding phase
    y = 0.1 + np.array([0.0, 0.01, 0.02, 0.02, 0.01])
    out = np.abs(y - 0.1) > 0.012
    np.testing.assert_array_equal(bd["workspace"], out.astype(int))
    np.testing.assert_allclose(bd["tip_center"][:, 0, 1], y, atol=1e-9)


def test_nan_energy_is_inf():
    pr = _problem(_scene([(HX, 0.0), (-HX, 0.0)]))
    a = pr.arrays._replace(weights=pr.arrays.weights._replace(Kf=jnp.nan))
    z = jnp.zeros(N)
    t = ken.Terms(z, z, z, jnp.zeros(2), z, jnp.zeros(()), z, z > 0, z > 0, z > 0, z)
    assert float(ken.combine(a, t)) == math.inf
    assert float(ken.combine(pr.arrays, t)) == 0.0


@pytest.mark.slow
def test_cached_energy_matches_from_scratch():
    pr = _problem(_scene([(HX, 0.0), (-HX, 0.0)]))
    st, arr = pr.static, pr.arrays
    fn = ken.make_energy_fn(st, arr)
    full = jax.jit(lambda V: fn(V, ken.empty_cache(st, arr)))
    inc = jax.jit(lambda V, c, j, i: fn(V, c, changed=(j, i)))
    rng = np.random.default_rng(0)
    V = rng.integers(0, st.n_symbols, (N, 2)).astype(np.int32)
    E, cache = full(jnp.asarray(V))
    Ke = float(arr.weights.Ke)
    off = 0
    for _ in range(6):
        j, i = int(rng.integers(N)), int(rng.integers(2))
        V[j, i] = (V[j, i] + rng.integers(1, st.n_symbols)) % st.n_symbols
        E, cache = inc(jnp.asarray(V), cache, j, i)
        ref = _breakdown(pr, V)
        np.testing.assert_allclose(np.asarray(cache.tip_center), ref["tip_center"], atol=1e-12)
        np.testing.assert_array_equal(np.asarray(cache.valid), ref["valid"])
        # warm-started relaxed forces depend on the chain's history: allow a marginal
        # phase to flip its equilibrium flag once, nothing else
        d = abs(float(E) - float(ref["energy"]))
        assert d <= 0.05 * float(ref["energy"]) + Ke + 1e-3
        off += d > 0.05 * float(ref["energy"]) + 1e-3
    assert off <= 1


def test_object_path_lerp_slerp():
    sc = _scene([(HX, 0.0), (-HX, 0.0)], goal_angle=1.0)
    pos, quat = object_path(sc, 4)
    ang = 2 * np.arctan2(quat[:, 3], quat[:, 0])
    np.testing.assert_allclose(ang, np.linspace(0.0, 1.0, 5), atol=1e-12)
    np.testing.assert_allclose(pos, np.tile([0.0, 0.1, 0.0], (5, 1)), atol=1e-12)


# float64 only: on planar problems the float32 relaxed force solve is unreliable (NaN
# gradients, wrong optima; see the report of issue 4), which is the solver's, not the
# energy's, business
@pytest.mark.parametrize("dtype", [jnp.float64])
def test_smooth_energy_gradient_is_finite(dtype):
    pr = build_problem(_scene([(HX, 0.0), (-HX, 0.0)]), dtype=dtype, cold_iters=60)
    st = pr.static
    V = jnp.asarray(_V(pr, [["+v", "0"], ["+w", "0"], ["0", "-v"], ["0", "0"]]))

    def f(mass):
        return ken.energy_smooth(st, pr.arrays._replace(mass=mass), V)

    g = jax.jit(jax.grad(f))(jnp.asarray(MASS, dtype))  # eager: 31 s
    assert g.dtype == dtype and np.isfinite(float(g)) and float(g) > 0.0


def test_block_size_covers_every_phase():
    assert ken.block_size(16, 4) == 4
    assert ken.block_size(5, 4) == 2
    assert ken.block_size(3, 8) == 1
    assert ken.block_size(7, 1) == 7


@pytest.mark.slow
def test_blocked_solve_keeps_earlier_phases_and_matches_full_solve():
    """A proposal in row j re-solves phase ends j+1..n exactly as a solve of every phase
    would (same warm start), and leaves phases 1..j as cached."""
    sc = _scene([(HX, 0.0), (-HX, 0.0)])
    pr_w = build_problem(sc, dtype=jnp.float64, force_blocks=4)
    pr_1 = build_problem(sc, dtype=jnp.float64, force_blocks=1)
    st, arr = pr_w.static, pr_w.arrays
    inc_w = jax.jit(lambda V, c, j, i: ken.energy_cached(st, arr, V, c, (j, i)))
    inc_1 = jax.jit(lambda V, c, j, i: ken.energy_cached(pr_1.static, arr, V, c, (j, i)))
    rng = np.random.default_rng(3)
    V = rng.integers(0, st.n_symbols, (N, 2)).astype(np.int32)
    _, cache = ken.energy_cached(st, arr, jnp.asarray(V), ken.empty_cache(st, arr))
    for j in range(N):
        i = j % 2
        W = V.copy()
        W[j, i] = (W[j, i] + 1) % st.n_symbols
        _, cw = inc_w(jnp.asarray(W), cache, j, i)
        _, c1 = inc_1(jnp.asarray(W), cache, j, i)
        np.testing.assert_array_equal(np.asarray(cw.forces[:j]), np.asarray(cache.forces[:j]))
        np.testing.assert_allclose(np.asarray(cw.forces[j:]), np.asarray(c1.forces[j:]),
                                   rtol=1e-9, atol=1e-12)
        np.testing.assert_array_equal(np.asarray(cw.feasible[j:]), np.asarray(c1.feasible[j:]))
        np.testing.assert_allclose(np.asarray(cw.point), np.asarray(c1.point), atol=1e-12)
