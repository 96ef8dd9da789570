"""Gradient polishing of an annealed plan with optax (issue 8, DESIGN.md 2.5).

Annealing fixes the discrete structure V (n, k); polishing keeps V and optimises the
continuous parameters:

- ``speed`` (n, k) in [0, 1]: the velocity magnitude of agent i in phase j as a fraction
  of the symbol's maximum (1 = the annealed plan);
- the initial contacts: the object chart coordinates of ``arr.eta0`` (3D: eta[..., 2:4],
  2D: eta[..., 1:2]), moved by at most ``max_shift`` chart units per coordinate (a box
  trust region: the polished start grasp stays near the scene's).

Objective (:func:`objective`): the total contact force of the smooth IPM relaxed solve
(normalised by the annealed plan's exact force), a friction-margin term (the equilibrium
residual with the rolling / resting cones shrunk below what the annealed plan needs) and
feasibility penalties (collision, workspace, goal surrogates; squared relative
equilibrium residual). ``kernels.energy.energy_smooth`` is not used: with its weights
(Kf = 0.01 on force, Ke = 10 on the ADMM residual after 20 iterations) the residual of the
unconverged ADMM solve is 7x the force term on a plan Clarabel finds feasible (sphere_3f_roll
seed 0: 1.69 vs 0.24), so its minimiser chases the solver's convergence, not the exact force.

Projected Adam steps (optax) from the annealed plan, then exact re-checks with
backtracking: for the best iterate and the iterates 1, 2, 4, ... (``checks`` of them),
with and without their start-contact shift, the largest step t in 1, 1/2, 1/4, ...
from the annealed parameters towards them whose rollout (``energy.breakdown``) is
exactly feasible in every phase (Clarabel, ``local_plan.exact_phases``; no collision,
inside the workspaces; goal contacts reached), with a lower exact total force and a
friction margin (:func:`friction_margin`) not lower. The polished plan is the best of
those (lowest force / force0 - margin gain) and is ``accepted``; when none qualifies
the annealed plan is kept.

Reported (``PolishResult.report``, JSON-ready), before and after: objective; exact and
relaxed total contact force (sum over phases 1..n); relaxed equilibrium residual (sum of
relative residuals); the friction margin; the cone margin 1 - max |f_t| / (mu f_n) of the
planned forces (1 - mu_margin by construction); feasibility; every exact re-check.
"""

from __future__ import annotations

import dataclasses
import json
import time
from functools import cache
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxdex.kernels import energy as ken
from jaxdex.kernels import force as kforce


class PolishConfig(NamedTuple):
    """Optimiser settings: Adam learning rate and steps; trust box of the start contacts
    (chart units); force-solver (IPM) iterations of the objective (None = problem's cold
    iterations); weight of the friction-margin term and the margin gain it aims for (the
    tight cone is mu * (s0 - margin_gain), s0 the annealed plan's least cone scale);
    weights of the geometric feasibility penalties and of the squared equilibrium
    residual (in units of the relaxed solve's feasibility tolerance); number of Adam
    iterates re-checked exactly (1, 2, 4, ...) and step halvings (backtracking towards the annealed
    plan) per checked iterate."""

    steps: int = 40
    lr: float = 0.01
    max_shift: float = 0.004
    iters: int | None = None
    w_margin: float = 1.0
    margin_gain: float = 0.1
    w_penalty: float = 10.0
    w_residual: float = 1.0
    checks: int = 6
    backtracks: int = 3


DEFAULT_CONFIG = PolishConfig()


class PolishParams(NamedTuple):
    """The optimised pytree: speed (n, k) in [0, 1], duv (k, d) start-contact shift."""

    speed: Any
    duv: Any


class ObjectiveRefs(NamedTuple):
    """Dynamic references of the objective: f_ref () total force that normalises the force
    term (the annealed plan's exact force); mu_tight () cone scale of the margin term."""

    f_ref: Any
    mu_tight: Any


@dataclasses.dataclass
class PolishResult:
    """plan: the polished plan (jaxdex.local_plan.Plan) when accepted, else the input;
    candidate: the best exactly checked polished plan (the last Adam iterate when none
    was feasible); accepted; speed (n, k); eta0 (k, E); trace (steps + 1,) objective per
    iterate; report: before/after numbers (see the module docstring)."""

    plan: Any
    candidate: Any
    accepted: bool
    speed: np.ndarray
    eta0: np.ndarray
    trace: np.ndarray
    report: dict


def _uv_slice(dim: int) -> slice:
    return slice(2, 4) if dim == 3 else slice(1, 2)


def _two_cone_solve(static: Any, arr: Any, cache: Any, mu_tight: Any,
                    iters: int | None) -> tuple[Any, Any]:
    """Smooth IPM relaxed solves of phases 1..n with the problem's cones and with the
    rolling / resting cones at mu * mu_tight, as one batch of 2n problems (one solver in
    the compiled graph): (result, tight result), each over n phases."""
    args = (cache.point[1:], cache.normal[1:], cache.slip[1:], ken.PHASES)
    fi = ken.force_inputs(static, arr, *args)
    ft = ken.force_inputs(static, arr._replace(mu_margin=jnp.asarray(
        mu_tight, arr.mu_margin.dtype)), *args)
    keys = ("points", "normals", "mu", "wrench", "com", "f_min", "slip", "active")
    both = [jnp.concatenate([fi[k], ft[k]]) for k in keys]
    res = kforce.solve_relaxed(*both, arr.force_params, iters=iters or static.cold_iters,
                               cone=static.cone, planar=static.dim == 2, smooth=True)
    n = static.n
    return jax.tree.map(lambda x: x[:n], res), jax.tree.map(lambda x: x[n:], res)


def objective(static: Any, arr: Any, V: Any, speed: Any, refs: ObjectiveRefs,
              cfg: PolishConfig = DEFAULT_CONFIG) -> Any:
    """Polishing objective (scalar), close to the exact one:

        sum_j F_j / f_ref + w_margin * sum_j r_j(mu_tight)
        + w_penalty * (collision + workspace + goal surrogates)
        + w_residual * sum_j (r_j / tol)^2

    F_j: total agent force of phase j = 1..n from the smooth IPM relaxed solve (implicit
    gradients, converged like the planner's breakdown; r_j its relative equilibrium
    residual, ~0 where feasible); r_j(mu_tight): residual of the same solve with the
    rolling / resting cones shrunk to mu * mu_tight (positive on the phases whose grasp
    needs more friction than that: the margin term); surrogates as
    ``kernels.energy.energy_smooth`` (pair overlap / margin, obstacle penetration / r,
    contacts off their chart, workspace violation / r, goal distance / r). Slip
    directions are held constant in the gradient (stop_gradient: energy._slip_world's
    plain norm has a NaN gradient at zero slip) and the workspace distance uses NaN-safe
    norms (workspace_distance)."""
    cache = ken.full_cache(static, arr, V, speed)
    cache = cache._replace(slip=jax.lax.stop_gradient(cache.slip),
                           ws=workspace_distance(arr, cache.tip_center))
    fres, tight = _two_cone_solve(static, arr, cache, refs.mu_tight, cfg.iters)
    r = jnp.min(arr.radius)
    gap = ken.pair_gap(arr, cache.tip_center[1:], arr.active[1:])
    gap = jnp.where(jnp.isinf(gap), arr.margin, gap)
    pen = 0.5 * jnp.sum(jax.nn.relu(arr.margin - gap)) / arr.margin
    pen = pen + jnp.sum(jax.nn.relu(-cache.obst[1:])) / r
    pen = pen + jnp.sum(1.0 - cache.valid[1:].astype(pen.dtype))
    pen = pen + jnp.sum(cache.ws[1:]) / r
    pen = pen + jnp.sum(ken.goal_distance(static, arr, cache)) / r
    fk = jnp.sum(jnp.sqrt(jnp.sum(fres.forces[..., : static.k, :] ** 2, -1) + 1e-12))
    res = jnp.sum((fres.rel_residual / arr.force_params.tol) ** 2)
    E = (fk / refs.f_ref + cfg.w_margin * jnp.sum(tight.rel_residual) + cfg.w_penalty * pen
         + cfg.w_residual * res)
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


def objective_config(cfg: PolishConfig) -> PolishConfig:
    """``cfg`` with the fields the objective does not read set to their defaults (one
    compiled objective per static problem and objective weights)."""
    keep = ("iters", "w_margin", "w_penalty", "w_residual")
    return DEFAULT_CONFIG._replace(**{k: getattr(cfg, k) for k in keep})


@cache
def value_and_grad_fn(static: Any, cfg: PolishConfig = DEFAULT_CONFIG) -> Any:
    """Jitted ``(p, arr, V, refs) -> (objective, gradient pytree)`` for one static problem."""

    def loss(p: PolishParams, arr: Any, V: Any, refs: ObjectiveRefs) -> Any:
        return objective(static, apply_params(static, arr, p), V, p.speed, refs, cfg)

    return jax.jit(jax.value_and_grad(loss))


@cache
def _breakdown_fn(static: Any) -> Any:
    def breakdown(p: PolishParams, arr: Any, V: Any) -> dict:
        return ken.breakdown(static, apply_params(static, arr, p), V, speed=p.speed)

    return jax.jit(breakdown)


def optimise(static: Any, arr: Any, V: Any, p0: PolishParams, refs: ObjectiveRefs,
             cfg: PolishConfig) -> tuple[list[tuple[float, PolishParams]], np.ndarray]:
    """Projected Adam on the objective from p0: (checkpoints, objective per iterate
    (steps + 1,)). The checkpoints (objective, iterate) are the best iterate, then the
    iterates 1, 2, 4, 8, ... (at most ``cfg.checks`` of them, geometric: the early ones
    stay close to the annealed plan, where a feasible improvement is likeliest).

    One compiled function (the jitted value and gradient); the Adam update and the
    projection are a few small eager operations per step."""
    vg = value_and_grad_fn(static, objective_config(cfg))
    opt = optax.adam(cfg.lr)
    state = opt.init(p0)
    p, best_p, best_e, trace, iterates = p0, p0, np.inf, [], []
    marks = {2 ** i for i in range(int(cfg.checks))}
    for it in range(int(cfg.steps) + 1):
        e, g = vg(p, arr, V, refs)
        e = float(e)
        trace.append(e)
        if e < best_e:
            best_p, best_e = p, e
        if it in marks:
            iterates.append((e, p))
        if it == cfg.steps:
            break
        g = jax.tree.map(lambda x: jnp.where(jnp.isfinite(x), x, 0.0), g)
        upd, state = opt.update(g, state, p)
        # Adam's steps are ~lr per coordinate whatever the gradient's scale: the start
        # contacts move in units of the trust box (lr * max_shift), the speeds by lr
        p = PolishParams(jnp.clip(p.speed + upd.speed, 0.0, 1.0),
                         jnp.clip(p.duv + upd.duv * cfg.max_shift, -cfg.max_shift,
                                  cfg.max_shift))
    cps = [(best_e, best_p)] + [c for c in iterates if c[1] is not best_p]
    return cps, np.asarray(trace, np.float64)


def friction_margin(problem: Any, bd: dict, *, bisections: int = 10) -> float:
    """Equilibrium (friction) margin of one rollout: 1 - s*, s* the least scale of the
    rolling / resting agents' friction coefficients (sliding ones keep mu) for which
    every phase 0..n is still exactly feasible (Clarabel, ``local_plan.exact_phases``),
    found by bisection on [0, 1] to 2**-bisections. NaN when infeasible at s = 1."""
    from jaxdex.local_plan import exact_phases

    arr = problem.arrays

    def ok(s: float) -> bool:
        pr = dataclasses.replace(problem, arrays=arr._replace(
            mu_margin=jnp.asarray(s, arr.mu_margin.dtype)))
        return bool(np.all(exact_phases(pr, dict(bd))[0]))

    if not ok(1.0):
        return float("nan")
    lo, hi = 0.0, 1.0
    for _ in range(int(bisections)):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if ok(mid) else (mid, hi)
    return 1.0 - hi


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


def _numbers(ev: dict, objective_value: float) -> dict:
    keys = ("feasible", "force_exact", "force_relaxed", "residual_relaxed", "cone_margin",
            "friction_margin", "phases_ok")
    out = {k: ev.get(k, float("nan")) for k in keys}
    out["objective"] = float(objective_value)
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


def load_run(run: str | Path) -> tuple[Any, Any]:
    """(problem, plan) of a run directory written by ``jaxdex plan`` (scene.toml,
    plan.json, config.json): the problem rebuilt with the run's dtype and friction margin,
    V read from plan.json's modes, the plan re-rolled out with exact forces
    (:func:`plan_for`). ValueError when a file is missing or a mode is not a symbol."""
    from jaxdex.planjson import read_plan
    from jaxdex.problem import build_problem
    from jaxdex.scene import load_scene

    run = Path(run)
    for name in ("scene.toml", "plan.json", "config.json"):
        if not (run / name).is_file():
            raise ValueError(f"{run}: no {name} (not a jaxdex plan run directory)")
    cfg = json.loads((run / "config.json").read_text())
    mm = (cfg.get("settings") or {}).get("mu_margin")
    dtype = jnp.dtype((cfg.get("planner") or {}).get("dtype", "float32"))
    problem = build_problem(load_scene(run / "scene.toml"), dtype=dtype,
                            **({} if mm is None else {"mu_margin": mm}))
    d = read_plan(run / "plan.json")
    sym = [str(s) for s in problem.static.symbols]
    try:
        V = [[sym.index(a["mode"]) for a in ph["agents"]] for ph in d["phases"][1:]]
    except ValueError as exc:
        raise ValueError(f"{run}/plan.json: mode not a symbol of the scene ({exc})") from None
    return problem, plan_for(problem, np.asarray(V, np.int32), seed=int(d.get("seed", 0)))


def _blend(p0: PolishParams, p1: PolishParams, t: float) -> PolishParams:
    return jax.tree.map(lambda a, b: a + t * (b - a), p0, p1)


def polish_plan(plan: Any, *, problem: Any = None, config: PolishConfig = DEFAULT_CONFIG,
                **overrides: Any) -> PolishResult:
    """Polish ``plan`` (jaxdex.local_plan.Plan); see the module docstring.

    problem: the jaxdex.problem.Problem it was planned on (default: rebuilt from
    plan.scene with the plan's dtype); keyword overrides of PolishConfig."""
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
    bd0 = jax.tree.map(np.asarray, breakdown(p0, arr, V))
    ev0 = _evaluate(problem, bd0)
    ev0["friction_margin"] = friction_margin(problem, bd0)
    m0, f0 = ev0["friction_margin"], ev0["force_exact"]
    s0 = float(arr.mu_margin) if not np.isfinite(m0) else 1.0 - m0
    refs = ObjectiveRefs(jnp.asarray(max(f0, 1e-6) if ev0["feasible"] else
                                     max(ev0["force_relaxed"], 1e-6), dt),
                         jnp.asarray(min(max(s0 - cfg.margin_gain, 0.05), 1.0), dt))
    t1 = time.perf_counter()
    cps, trace = optimise(st, arr, V, p0, refs, cfg)
    opt_s = time.perf_counter() - t1
    # exact re-checks: per checkpoint, the largest step towards it (1, 1/2, 1/4, ...)
    # whose Clarabel re-solve is feasible, lower in force and not lower in margin
    tol_m = 2.0 ** -10
    best, checked = None, []
    # each checkpoint also without its start-contact shift (speeds only): a phase whose
    # exact equilibrium sits on its feasibility boundary breaks under any contact shift
    cps = [c for e, pc in cps for c in ((e, pc), (e, pc._replace(duv=p0.duv)))]
    for _, pc in cps:
        for b in range(int(cfg.backtracks) + 1):
            t = 0.5 ** b
            p = _blend(p0, pc, t)
            bd = jax.tree.map(np.asarray, breakdown(p, arr, V))
            prob = dataclasses.replace(problem, arrays=apply_params(st, arr, p))
            ev = _evaluate(prob, bd)
            better = ev["force_exact"] < f0 * (1 - 1e-6) or not ev0["feasible"]
            if ev["feasible"] and better:
                ev["friction_margin"] = friction_margin(prob, bd)
            m = ev.get("friction_margin", float("nan"))
            ok = bool(ev["feasible"] and better and (not np.isfinite(m0) or m >= m0 - tol_m))
            checked.append({"step": t, "speeds_only": pc.duv is p0.duv,
                            "feasible": ev["feasible"], "force_exact": ev["force_exact"],
                            "friction_margin": m if np.isfinite(m) else None,
                            "accepted": ok})
            score = ev["force_exact"] / max(f0, 1e-12) - (m - m0 if np.isfinite(m0) else 0.0)
            if ok and (best is None or score < best[0]):
                best = (score, p, bd, prob, ev, t)
            if ok or (best is None and b == 0 and pc is cps[0][1]):
                fallback = (score, p, bd, prob, ev, t)
            if ok:
                break
    check_s = time.perf_counter() - t1 - opt_s
    accepted = best is not None
    _, p, bd1, prob1, ev1, step = best if accepted else fallback
    speed = np.asarray(p.speed, np.float64)
    report = {
        "accepted": accepted, "steps": int(cfg.steps), "lr": float(cfg.lr),
        "max_shift": float(cfg.max_shift), "optimise_s": opt_s, "check_s": check_s,
        "polish_s": time.perf_counter() - t0, "mu_tight": float(refs.mu_tight),
        "before": _numbers(ev0, trace[0]), "after": _numbers(ev1, float(np.min(trace))),
        "line_step": step, "checked": checked,
        "speed_min": float(speed.min()), "speed_mean": float(speed.mean()),
        "start_shift_max": float(np.max(np.abs(np.asarray(p.duv)))),
    }
    b, a = report["before"], report["after"]
    report["force_reduction"] = (None if not b["force_exact"] else
                                 1.0 - a["force_exact"] / b["force_exact"])
    report["margin_gain"] = (None if a["friction_margin"] is None
                             or b["friction_margin"] is None
                             else a["friction_margin"] - b["friction_margin"])
    # the candidate plan (replaces the input only when accepted)
    terms = dict(plan.terms)
    terms.update(force_exact=ev1["force_exact"], force_relaxed=ev1["force_relaxed"],
                 residual=bd1["rel_residual"].tolist(), exact_feasible=ev1["feas"].tolist(),
                 polish={"speed": speed.tolist(),
                         "eta0": np.asarray(prob1.arrays.eta0, np.float64).tolist(),
                         "friction_margin": a["friction_margin"],
                         "friction_margin_unpolished": b["friction_margin"]})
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


__all__ = ["DEFAULT_CONFIG", "ObjectiveRefs", "PolishConfig", "PolishParams", "PolishResult",
           "apply_params", "friction_margin", "load_run", "objective", "objective_config",
           "optimise", "plan_for", "polish_plan", "value_and_grad_fn", "workspace_distance"]
