"""jaxdex.polish: gradients of the smooth energy against finite differences (float64),
projection onto the parameter boxes, and a polished plan that stays feasible by an
independent exact force solve (Clarabel) and is not worse in exact total force.

Scene: box_3f_rotate shortened to 4 phases and a 12 deg turn (fewer compiles, small
motion); V rolls the thumb and slides the index, so both speeds and start contacts
matter."""

from __future__ import annotations

import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jaxdex.kernels import energy as ken

from jaxdex import polish
from jaxdex.force import solve_exact
from jaxdex.problem import build_problem
from jaxdex.scene import load_scene

ROOT = Path(__file__).resolve().parents[1]
ITERS = 20  # force-solver iterations of the smooth energy (one compile shared by all tests)


@pytest.fixture(scope="module")
def problem(tmp_path_factory):
    text = (ROOT / "configs" / "scenes" / "box_3f_rotate.toml").read_text()
    half = math.radians(12.0) / 2
    text = text.replace("phases = 16", "phases = 4").replace(
        "quaternion = [0.9063077870366499, 0.0, 0.0, 0.42261826174069944]",
        f"quaternion = [{math.cos(half)!r}, 0.0, 0.0, {math.sin(half)!r}]")
    path = tmp_path_factory.mktemp("scene") / "box4.toml"
    path.write_text(text)
    return build_problem(load_scene(path), dtype=jnp.float64)


@pytest.fixture(scope="module")
def V(problem):
    sym = list(problem.static.symbols)
    V = np.zeros((problem.static.n, problem.static.k), np.int32)
    V[1:3, 0] = sym.index("+wy")
    V[2, 1] = sym.index("+vy")  # the test passes whether or not this V is feasible
    return V


@pytest.fixture(scope="module")
def polished(problem, V):
    plan = polish.plan_for(problem, V)
    return plan, polish.polish_plan(plan, problem=problem, steps=25, lr=0.05, iters=ITERS)


def test_smooth_energy_value_and_gradient(problem, V):
    st, arr = problem.static, problem.arrays
    rng = np.random.default_rng(0)
    p = polish.PolishParams(jnp.asarray(rng.uniform(0.6, 0.9, (st.n, st.k))),
                            jnp.asarray(rng.uniform(-1e-3, 1e-3, (st.k, 2))))
    Vj = jnp.asarray(V)
    vg = polish.value_and_grad_fn(st, ITERS)
    e, g = vg(p, arr, Vj)
    ref = jax.jit(lambda p: ken.energy_smooth(st, polish.apply_params(st, arr, p), Vj,
                                              speed=p.speed, iters=ITERS))(p)
    assert float(e) == pytest.approx(float(ref), rel=1e-12)
    assert all(np.all(np.isfinite(x)) for x in jax.tree.leaves(g))

    def fj(q):
        return vg(q, arr, Vj)[0]

    for field, idx, h in (("speed", (1, 0), 1e-6), ("speed", (2, 1), 1e-6),
                          ("duv", (0, 1), 1e-7), ("duv", (2, 0), 1e-7)):
        x = getattr(p, field)
        up = p._replace(**{field: x.at[idx].add(h)})
        dn = p._replace(**{field: x.at[idx].add(-h)})
        fd = (float(fj(up)) - float(fj(dn))) / (2 * h)
        an = float(getattr(g, field)[idx])
        assert an == pytest.approx(fd, rel=2e-3, abs=1e-4 * max(1.0, abs(fd))), (field, idx)


def test_projection_bounds(polished):
    _, res = polished
    assert res.speed.min() >= 0.0 and res.speed.max() <= 1.0
    assert res.report["start_shift_max"] <= 0.004 + 1e-12
    assert res.trace.shape == (26,) and np.all(np.isfinite(res.trace))
    # the best iterate is never worse than the start (smooth energy)
    assert res.report["after"]["energy_smooth"] <= res.report["before"]["energy_smooth"] + 1e-9


def test_polished_plan_exact_check_and_acceptance(problem, polished):
    """The candidate's per-phase feasibility agrees with a fresh Clarabel solve of its
    contacts; acceptance follows the rule (feasible, exact force not larger)."""
    plan, res = polished
    b, a = res.report["before"], res.report["after"]
    assert a["energy_smooth"] <= b["energy_smooth"]
    cand = res.candidate
    arr = problem.arrays
    margin = float(getattr(arr, "mu_margin", 1.0))
    m = float(arr.mass)
    flags, total = [], 0.0
    for j in range(problem.static.n + 1):
        slip = np.zeros((problem.static.k, 3)) if j == 0 else _slip(cand, j)
        sliding = np.any(slip != 0, axis=1)
        mu = np.asarray(arr.mu) * np.where(sliding, 1.0, margin)
        r = solve_exact(cand.contact_point[j], cand.normal[j], mu, np.concatenate(
            [m * np.asarray(arr.gravity), np.zeros(3)]), com=cand.object_position[j],
            cone="soc", f_min=np.asarray(arr.f_min), slip=slip if sliding.any() else None)
        flags.append(bool(r.feasible))
        total += float(r.total) if j > 0 else 0.0
    assert flags == list(cand.terms["exact_feasible"])
    if all(flags):
        assert total == pytest.approx(a["force_exact"], rel=1e-4)
    rule = a["feasible"] and (a["force_exact"] <= b["force_exact"] + 1e-9 or not b["feasible"])
    assert res.accepted == rule
    assert (res.plan is cand) == res.accepted and (res.plan is plan) != res.accepted
    # the polished start contacts stay on the box faces (one coordinate = half extent)
    pb = cand.contact_point[0] - cand.object_position[0]
    assert np.allclose(np.max(np.abs(pb), axis=1), 0.03, atol=1e-9)


def _slip(plan, j):
    """World slip directions of phase j's sliding agents from the rollout (the same
    convention as the energy: object slip relative to the tip = -tip motion)."""
    from jaxdex.scene import quat_to_matrix

    R0 = quat_to_matrix(plan.object_quaternion[j - 1])
    R1 = quat_to_matrix(plan.object_quaternion[j])
    b0 = (plan.contact_point[j - 1] - plan.object_position[j - 1]) @ R0
    b1 = (plan.contact_point[j] - plan.object_position[j]) @ R1
    s = -(b1 - b0) @ R1.T
    slide = np.array(["v" in str(mode) for mode in plan.modes[j - 1]])
    n = np.linalg.norm(s, axis=1, keepdims=True)
    return np.where(slide[:, None] & (n > 1e-12), s / np.maximum(n, 1e-300), 0.0)
