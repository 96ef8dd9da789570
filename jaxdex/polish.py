"""Gradient polishing of an annealed plan with optax (issue 8, DESIGN.md 2.5).

Annealing fixes the discrete structure V (n, k); polishing keeps V and optimises the
continuous parameters through the smooth energy ``kernels.energy.energy_smooth``:

- ``speed`` (n, k) in [0, 1]: the velocity magnitude of agent i in phase j as a fraction
  of the symbol's maximum (1 = the annealed plan);
- the initial contacts: the object chart coordinates of ``arr.eta0`` (3D: eta[..., 2:4],
  2D: eta[..., 1:2]), moved by at most ``max_shift`` chart units per coordinate (a box
  trust region: the polished start grasp stays near the scene's).

Adam steps (optax) on the smooth energy, each followed by the projection onto these boxes; the
best iterate (lowest smooth energy) is re-rolled out (``energy.breakdown``) and its forces
re-solved EXACTLY with Clarabel (``local_plan.exact_phases``, SOC cones) like the
planner's own final check. The polished plan is ``accepted`` when every phase is still
ok (no collision, inside the workspaces, exact equilibrium; goal contacts reached) and
its exact total contact force is not larger than the annealed plan's (an infeasible
annealed plan is replaced by any feasible polished one).

Reported (``PolishResult.report``, JSON-ready), before and after: smooth energy; exact
and relaxed total contact force (sum over phases 1..n); relaxed equilibrium residual
(sum over phases of the relative residual); the friction margin 1 - max |f_t| / (mu f_n)
of the exact forces; feasibility.
"""

from __future__ import annotations

import dataclasses
import time
from functools import cache
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxdex.kernels import energy as ken


class PolishConfig(NamedTuple):
    """Optimiser settings: Adam learning rate and steps, trust box of the start contacts
    (chart units), force-solver iterations of the smooth energy (None = problem's)."""

    steps: int = 60
    lr: float = 0.02
    max_shift: float = 0.004
    iters: int | None = None


DEFAULT_CONFIG = PolishConfig()


class PolishParams(NamedTuple):
    """The optimised pytree: speed (n, k) in [0, 1], duv (k, d) start-contact shift."""

    speed: Any
    duv: Any


@dataclasses.dataclass
class PolishResult:
    """plan: the polished plan (jaxdex.local_plan.Plan) when accepted, else the input;
    candidate: the polished plan whether accepted or not; accepted; speed (n, k); eta0
    (k, E); trace (steps + 1,) smooth energy per iterate; report: before/after numbers
    (see the module docstring)."""

    plan: Any
    candidate: Any
    accepted: bool
    speed: np.ndarray
    eta0: np.ndarray
    trace: np.ndarray
    report: dict


def _uv_slice(dim: int) -> slice:
    return slice(2, 4) if dim == 3 else slice(1, 2)


def smooth_energy(static: Any, arr: Any, V: Any, speed: Any, iters: int | None = None) -> Any:
    """``kernels.energy.energy_smooth`` with the slip directions held constant in the
    gradient (stop_gradient). Reason: energy._slip_world normalises the slip vector with a
    plain norm, whose gradient is NaN where the slip is zero (every rolling or resting
    agent), and that NaN reaches every parameter; the forward value is the same. Drop
    this when the kernel's norm is NaN-safe. Likewise the workspace distance is recomputed
    here with NaN-safe norms (the kernel's box distance has a NaN gradient inside the box,
    which reaches the gradient through the unselected branch for sphere workspaces)."""
    cache = ken.full_cache(static, arr, V, speed)
    cache = cache._replace(slip=jax.lax.stop_gradient(cache.slip),
                           ws=workspace_distance(arr, cache.tip_center))
    fres = ken.solve_phases(static, arr, cache.point[1:], cache.normal[1:], cache.slip[1:],
                            ken.PHASES, iters or static.cold_iters, method="admm")
    r = jnp.min(arr.radius)
    gap = ken.pair_gap(arr, cache.tip_center[1:], arr.active[1:])
    gap = jnp.where(jnp.isinf(gap), arr.margin, gap)
    c = 0.5 * jnp.sum(jax.nn.relu(arr.margin - gap), axis=(-1, -2)) / arr.margin
    c = c + jnp.sum(jax.nn.relu(-cache.obst[1:]), axis=-1) / r
    c = c + jnp.sum(1.0 - cache.valid[1:].astype(c.dtype), axis=-1)
    g = jnp.sum(V[1:] != V[:-1], axis=0).astype(c.dtype)
    w = jnp.sum(cache.ws[1:], axis=-1) / r
    fk = jnp.sum(jnp.sqrt(jnp.sum(fres.forces[..., : static.k, :] ** 2, -1) + 1e-12))
    wt = arr.weights
    E = (wt.Kc * jnp.sum(c) + wt.Ke * jnp.sum(fres.rel_residual) + wt.Kf * fk
         + wt.Kg * jnp.sum(g) + wt.Kw * jnp.sum(w)
         + wt.Kgoal * jnp.sum(ken.goal_distance(static, arr, cache)))
    return jnp.where(jnp.isnan(E), jnp.inf, E)


def _safe_norm(x: Any) -> Any:
    sq = jnp.sum(x * x, axis=-1)
    pos = sq > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)


def workspace_distance(arr: Any, centre: Any) -> Any:
    """Workspace violation distance (n+1, k) of fingertip centres (n+1, k, 3) (sphere, box,
    shell; 0 for released agents), with gradients that are finite everywhere."""
    dc = centre - arr.ws_center[None]
    dist = _safe_norm(dc)
    d_sphere = jax.nn.relu(dist - arr.ws_radius[None])
    d_box = _safe_norm(jax.nn.relu(jnp.abs(dc) - arr.ws_half[None]))
    d_shell = d_sphere + jax.nn.relu(arr.ws_rmin[None] - dist)
    kind = arr.ws_kind[None]
    ws = jnp.where(kind == 1, d_sphere, jnp.where(kind == 2, d_box,
                                                 jnp.where(kind == 3, d_shell, 0.0)))
    return jnp.where(arr.active > 0, ws, 0.0)


def apply_params(static: Any, arr: Any, p: PolishParams) -> Any:
    """Problem arrays with the start contacts moved by p.duv (k, d)."""
    sl = _uv_slice(static.dim)
    return arr._replace(eta0=arr.eta0.at[:, sl].add(p.duv.astype(arr.eta0.dtype)))


@cache
def value_and_grad_fn(static: Any, iters: int | None = None) -> Any:
    """Jitted ``(p, arr, V) -> (smooth energy, gradient pytree)`` for one static problem."""

    def loss(p: PolishParams, arr: Any, V: Any) -> Any:
        return smooth_energy(static, apply_params(static, arr, p), V, p.speed, iters)

    return jax.jit(jax.value_and_grad(loss))


@cache
def _breakdown_fn(static: Any) -> Any:
    def breakdown(p: PolishParams, arr: Any, V: Any) -> dict:
        return ken.breakdown(static, apply_params(static, arr, p), V, speed=p.speed)

    return jax.jit(breakdown)


def optimise(static: Any, arr: Any, V: Any, p0: PolishParams, cfg: PolishConfig
             ) -> tuple[PolishParams, np.ndarray]:
    """Projected Adam on the smooth energy from p0: (best iterate, energies (steps + 1,)).

    One compiled function (the jitted value and gradient); the Adam update and the
    projection are a few small eager operations per step."""
    vg = value_and_grad_fn(static, cfg.iters)
    opt = optax.adam(cfg.lr)
    state = opt.init(p0)
    p, best_p, best_e, trace = p0, p0, np.inf, []
    for it in range(int(cfg.steps) + 1):
        e, g = vg(p, arr, V)
        e = float(e)
        trace.append(e)
        if e < best_e:
            best_p, best_e = p, e
        if it == cfg.steps:
            break
        g = jax.tree.map(lambda x: jnp.where(jnp.isfinite(x), x, 0.0), g)
        upd, state = opt.update(g, state, p)
        p = optax.apply_updates(p, upd)
        p = PolishParams(jnp.clip(p.speed, 0.0, 1.0),
                         jnp.clip(p.duv, -cfg.max_shift, cfg.max_shift))
    return best_p, np.asarray(trace, np.float64)


def _cone_margin(forces: np.ndarray, normals: np.ndarray, mu: np.ndarray,
                 slip: np.ndarray) -> float:
    """1 - max |f_t| / (mu f_n) over phases 1..n and non-sliding agents with a force."""
    f, nrm, sl = forces[1:], normals[1:], slip[1:]
    fn = np.sum(f * nrm, axis=-1)
    ft = np.linalg.norm(f - fn[..., None] * nrm, axis=-1)
    use = (np.linalg.norm(f, axis=-1) > 1e-9) & (np.linalg.norm(sl, axis=-1) < 1e-12)
    if not use.any():
        return float("nan")
    ratio = ft / np.maximum(mu[None, :] * fn, 1e-300)
    return float(1.0 - np.max(ratio[use]))


def _evaluate(problem: Any, bd: dict) -> dict:
    """Exact check of one breakdown (as local_plan.plan): numbers and arrays."""
    from jaxdex.local_plan import exact_phases

    arr = problem.arrays
    feas, forces, total, status = exact_phases(problem, bd)
    ok_geom = ~bd["collision"] & (bd["workspace"] == 0)
    phase_ok = ok_geom & feas
    goal_ok = bool(np.all(bd["goal"] <= float(arr.goal_tol)))
    mu = np.asarray(arr.mu, np.float64)
    return {
        "feasible": bool(phase_ok.all() and goal_ok), "phase_ok": phase_ok, "goal_ok": goal_ok,
        "feas": feas, "forces": forces, "total": total, "status": status,
        "force_exact": float(np.sum(total[1:])),
        "force_relaxed": float(np.sum(bd["force"][1:])),
        "residual_relaxed": float(np.sum(bd["rel_residual"][1:])),
        "cone_margin": _cone_margin(forces, np.asarray(bd["normal"]), mu,
                                    np.asarray(bd["slip"])),
        "phases_ok": int(np.sum(phase_ok)),
    }


def _numbers(ev: dict, e_smooth: float) -> dict:
    keys = ("feasible", "force_exact", "force_relaxed", "residual_relaxed", "cone_margin",
            "phases_ok")
    out = {k: ev[k] for k in keys}
    out["energy_smooth"] = float(e_smooth)
    return {k: (None if isinstance(v, float) and not np.isfinite(v) else v)
            for k, v in out.items()}


def plan_for(problem: Any, V: Any, *, seed: int = 0, energy: float = float("nan")) -> Any:
    """A jaxdex.local_plan.Plan for a given symbol matrix V (n, k) (no annealing): the
    rollout of ``energy.breakdown`` and exact (Clarabel) forces, as the planner's check."""
    from jaxdex.local_plan import Plan, geometry_fields

    st, arr = problem.static, problem.arrays
    V = np.asarray(V, np.int32)
    p0 = PolishParams(jnp.ones((st.n, st.k), arr.eta0.dtype),
                      jnp.zeros((st.k, _uv_slice(st.dim).stop - _uv_slice(st.dim).start),
                                arr.eta0.dtype))
    bd = jax.tree.map(np.asarray, _breakdown_fn(st)(p0, arr, jnp.asarray(V)))
    ev = _evaluate(problem, bd)
    symbols = np.asarray(st.symbols, dtype=object)
    terms = {"force_exact": ev["force_exact"], "force_relaxed": ev["force_relaxed"],
             "exact_feasible": ev["feas"].tolist(), "residual": bd["rel_residual"].tolist()}
    return Plan(
        scene=problem.scene, seed=int(seed), feasible=ev["feasible"],
        energy=float(bd["energy"]) if np.isnan(energy) else float(energy), V=V,
        modes=symbols[V], **geometry_fields(arr, bd), forces=ev["forces"],
        phase_ok=ev["phase_ok"], terms=terms, stats={}, goal_reached=ev["goal_ok"],
        exact_status=ev["status"], config={"dtype": str(jnp.dtype(arr.eta0.dtype))})


def polish_plan(plan: Any, *, problem: Any = None, config: PolishConfig = DEFAULT_CONFIG,
                **overrides: Any) -> PolishResult:
    """Polish ``plan`` (jaxdex.local_plan.Plan); see the module docstring.

    problem: the jaxdex.problem.Problem it was planned on (default: rebuilt from
    plan.scene with the plan's dtype); keyword overrides of PolishConfig (steps, lr,
    max_shift, iters)."""
    from jaxdex.problem import build_problem

    cfg = config._replace(**overrides)
    if problem is None:
        dtype = jnp.dtype(plan.config.get("dtype", "float32")) if plan.config else jnp.float32
        problem = build_problem(plan.scene, dtype=dtype)
    st, arr = problem.static, problem.arrays
    dt = arr.eta0.dtype
    V = jnp.asarray(plan.V, jnp.int32)
    d = _uv_slice(st.dim).stop - _uv_slice(st.dim).start
    p0 = PolishParams(jnp.ones((st.n, st.k), dt), jnp.zeros((st.k, d), dt))
    breakdown = _breakdown_fn(st)
    t0 = time.perf_counter()
    p, trace = optimise(st, arr, V, p0, cfg)
    opt_s = time.perf_counter() - t0
    bd0 = jax.tree.map(np.asarray, breakdown(p0, arr, V))
    bd1 = jax.tree.map(np.asarray, breakdown(p, arr, V))
    ev0 = _evaluate(problem, bd0)
    prob1 = dataclasses.replace(problem, arrays=apply_params(st, arr, p))
    ev1 = _evaluate(prob1, bd1)
    better = ev1["force_exact"] <= ev0["force_exact"] * (1 + 1e-9) + 1e-12
    accepted = bool(ev1["feasible"] and (better or not ev0["feasible"]))
    speed = np.asarray(p.speed, np.float64)
    report = {
        "accepted": accepted, "steps": int(cfg.steps), "lr": float(cfg.lr),
        "max_shift": float(cfg.max_shift), "optimise_s": opt_s,
        "before": _numbers(ev0, trace[0]), "after": _numbers(ev1, float(np.min(trace))),
        "speed_min": float(speed.min()), "speed_mean": float(speed.mean()),
        "start_shift_max": float(np.max(np.abs(np.asarray(p.duv)))),
    }
    b, a = report["before"], report["after"]
    report["force_reduction"] = (None if not b["force_exact"] else
                                 1.0 - a["force_exact"] / b["force_exact"])
    report["residual_reduction"] = (None if not b["residual_relaxed"] else
                                    1.0 - a["residual_relaxed"] / b["residual_relaxed"])
    # the candidate plan (replaces the input only when accepted)
    terms = dict(plan.terms)
    terms.update(force_exact=ev1["force_exact"], force_relaxed=ev1["force_relaxed"],
                 residual=bd1["rel_residual"].tolist(), exact_feasible=ev1["feas"].tolist(),
                 polish={"speed": speed.tolist(),
                         "eta0": np.asarray(prob1.arrays.eta0, np.float64).tolist()})
    extra = {}
    if hasattr(plan, "uv") and "uv" in bd1:
        extra["uv"] = np.asarray(bd1["uv"], np.float64)
    new = dataclasses.replace(
        plan, feasible=ev1["feasible"], contact_point=np.asarray(bd1["point"], np.float64),
        normal=np.asarray(bd1["normal"], np.float64),
        tip_center=np.asarray(bd1["tip_center"], np.float64),
        tip_quaternion=np.asarray(bd1["tip_quat"], np.float64), forces=ev1["forces"],
        phase_ok=ev1["phase_ok"], goal_reached=ev1["goal_ok"], exact_status=ev1["status"],
        relaxed_forces=np.asarray(bd1["forces"], np.float64), terms=terms, **extra)
    return PolishResult(new if accepted else plan, new, accepted, speed,
                        np.asarray(prob1.arrays.eta0, np.float64), trace, report)


__all__ = ["DEFAULT_CONFIG", "PolishConfig", "PolishParams", "PolishResult", "apply_params",
           "optimise", "plan_for", "polish_plan", "smooth_energy", "value_and_grad_fn",
           "workspace_distance"]
