"""jaxdex.polish: gradients of the polishing objective against finite differences
(float64), projection onto the parameter boxes, the friction margin's bisection, and a
polished plan that stays feasible by an independent exact force solve (Clarabel) and is
not worse in exact total force nor in friction margin.

Scene: box_3f_rotate shortened to 4 phases and a 12 deg turn (fewer compiles, small
motion); V rolls the thumb (phases 1-2) and the index (phase 2), so both speeds and
start contacts matter."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdex import polish
from jaxdex.force import solve_exact
from jaxdex.problem import build_problem
from jaxdex.scene import load_scene

ROOT = Path(__file__).resolve().parents[1]


def _scene_text() -> str:
    text = (ROOT / "configs" / "scenes" / "box_3f_rotate.toml").read_text()
    half = math.radians(12.0) / 2
    return text.replace("phases = 16", "phases = 4").replace(
        "quaternion = [0.9063077870366499, 0.0, 0.0, 0.42261826174069944]",
        f"quaternion = [{math.cos(half)!r}, 0.0, 0.0, {math.sin(half)!r}]")


@pytest.fixture(scope="module")
def problem(tmp_path_factory):
    path = tmp_path_factory.mktemp("scene") / "box4.toml"
    path.write_text(_scene_text())
    return build_problem(load_scene(path), dtype=jnp.float64)


@pytest.fixture(scope="module")
def V(problem):
    sym = list(problem.static.symbols)
    V = np.zeros((problem.static.n, problem.static.k), np.int32)
    V[1:3, 0] = sym.index("+wy")
    V[2, 1] = sym.index("-wy")  # feasible (Clarabel, every phase): polishing must keep it
    return V


@pytest.fixture(scope="module")
def polished(problem, V):
    plan = polish.plan_for(problem, V)
    return plan, polish.polish_plan(plan, problem=problem, steps=12, lr=0.05, checks=3,
                                    backtracks=2)


def test_objective_value_and_gradient(problem, V):
    st, arr = problem.static, problem.arrays
    rng = np.random.default_rng(0)
    p = polish.PolishParams(jnp.asarray(rng.uniform(0.6, 0.9, (st.n, st.k))),
                            jnp.asarray(rng.uniform(-1e-3, 1e-3, (st.k, 2))))
    Vj = jnp.asarray(V)
    refs = polish.ObjectiveRefs(jnp.asarray(5.0), jnp.asarray(0.5))
    vg = polish.value_and_grad_fn(st)
    e, g = vg(p, arr, Vj, refs)
    assert np.isfinite(float(e))
    assert all(np.all(np.isfinite(x)) for x in jax.tree.leaves(g))

    def fj(q):
        return vg(q, arr, Vj, refs)[0]

    for field, idx, h in (("speed", (1, 0), 1e-5), ("speed", (2, 1), 1e-5),
                          ("duv", (0, 1), 1e-6), ("duv", (2, 0), 1e-6)):
        x = getattr(p, field)
        up = p._replace(**{field: x.at[idx].add(h)})
        dn = p._replace(**{field: x.at[idx].add(-h)})
        fd = (float(fj(up)) - float(fj(dn))) / (2 * h)
        an = float(getattr(g, field)[idx])
        assert an == pytest.approx(fd, rel=2e-2, abs=1e-3 * max(1.0, abs(fd))), (field, idx)


def test_projection_bounds(polished):
    _, res = polished
    assert res.speed.min() >= 0.0 and res.speed.max() <= 1.0
    assert res.report["start_shift_max"] <= 0.004 + 1e-12
    assert res.trace.shape == (13,) and np.all(np.isfinite(res.trace))


def test_friction_margin_bisection(problem, polished):
    """The margin m: every phase exactly feasible with the rolling / resting friction at
    (1 - m) mu, some phase infeasible a little below; a feasible plan planned at 0.9 mu
    has m >= 0.1."""
    from jaxdex.local_plan import exact_phases

    plan, _ = polished
    st, arr = problem.static, problem.arrays
    p0 = polish.PolishParams(jnp.ones((st.n, st.k)), jnp.zeros((st.k, 2)))
    bd = jax.tree.map(np.asarray, polish._breakdown_fn(st)(p0, arr, jnp.asarray(plan.V)))
    m = polish.friction_margin(problem, bd)
    assert plan.feasible and m >= 1.0 - float(arr.mu_margin) - 1e-3

    def feasible(s):
        pr = dataclasses.replace(problem, arrays=arr._replace(mu_margin=jnp.asarray(s)))
        return bool(np.all(exact_phases(pr, dict(bd))[0]))

    assert feasible(1.0 - m) and not feasible(1.0 - m - 0.01)


def test_polished_plan_feasible_and_not_worse(problem, polished):
    """The polished plan is accepted only when an independent Clarabel solve of its
    contacts is feasible in every phase, its exact total force is lower and its friction
    margin not lower; otherwise the annealed plan is kept. On this plan (feasible, a
    rolling thumb) polishing must find such a plan."""
    plan, res = polished
    b, a = res.report["before"], res.report["after"]
    assert b["feasible"] and res.accepted, res.report
    cand = res.candidate
    assert res.plan is cand
    flags, total = _exact(problem, cand)
    assert all(flags) and flags == list(cand.terms["exact_feasible"])
    assert cand.feasible and cand.goal_reached and bool(np.all(cand.phase_ok))
    assert total == pytest.approx(a["force_exact"], rel=1e-4)
    assert total < b["force_exact"] * (1 - 1e-6)
    assert a["friction_margin"] >= b["friction_margin"] - 2.0 ** -10
    # the same independent solve on the annealed plan gives the "before" force
    assert _exact(problem, plan)[1] == pytest.approx(b["force_exact"], rel=1e-4)
    # the polished start contacts stay on the box faces (one coordinate = half extent)
    pb = cand.contact_point[0] - cand.object_position[0]
    assert np.allclose(np.max(np.abs(pb), axis=1), 0.03, atol=1e-9)


def test_rejected_polish_keeps_the_plan(problem, polished):
    """Zero steps and a zero trust box: no candidate improves, the input plan is kept."""
    plan, _ = polished
    res = polish.polish_plan(plan, problem=problem, steps=0, max_shift=0.0, checks=1,
                             backtracks=0)
    assert not res.accepted and res.plan is plan
    assert res.report["after"]["force_exact"] == pytest.approx(
        res.report["before"]["force_exact"], rel=1e-9)


def test_load_run_rebuilds_the_plan(problem, polished, tmp_path):
    """A run directory (scene.toml, plan.json, config.json) gives back the plan's V and
    its exact forces; a directory without plan.json is a clear ValueError."""
    import json

    from jaxdex.planjson import plan_to_dict, write_plan

    plan, _ = polished
    (tmp_path / "scene.toml").write_text(_scene_text())
    write_plan(tmp_path / "plan.json", plan_to_dict(plan))
    (tmp_path / "config.json").write_text(json.dumps(
        {"settings": {"mu_margin": None}, "planner": {"dtype": "float64"}}))
    prob2, plan2 = polish.load_run(tmp_path)
    assert prob2.static == problem.static
    assert np.array_equal(plan2.V, plan.V)
    assert plan2.terms["force_exact"] == pytest.approx(plan.terms["force_exact"], rel=1e-12)
    (tmp_path / "plan.json").unlink()
    with pytest.raises(ValueError, match="no plan.json"):
        polish.load_run(tmp_path)


def _exact(problem, plan):
    """Per-phase feasibility and the total force of phases 1..n: Clarabel on the plan's
    contacts, slip directions from its rollout."""
    arr = problem.arrays
    margin = float(getattr(arr, "mu_margin", 1.0))
    m = float(arr.mass)
    flags, total = [], 0.0
    for j in range(problem.static.n + 1):
        slip = np.zeros((problem.static.k, 3)) if j == 0 else _slip(plan, j)
        sliding = np.any(slip != 0, axis=1)
        mu = np.asarray(arr.mu) * np.where(sliding, 1.0, margin)
        r = solve_exact(plan.contact_point[j], plan.normal[j], mu, np.concatenate(
            [m * np.asarray(arr.gravity), np.zeros(3)]), com=plan.object_position[j],
            cone="soc", f_min=np.asarray(arr.f_min), slip=slip if sliding.any() else None)
        flags.append(bool(r.feasible))
        total += float(r.total) if j > 0 else 0.0
    return flags, total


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
