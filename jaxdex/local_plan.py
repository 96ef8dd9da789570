"""Local planner (thesis 1.2, Fig. 2; DESIGN.md 2.6): annealing over V, then an exact check.

``plan(scene, *, chains, seed, ...)`` compiles the scene (:mod:`jaxdex.problem`), runs the
annealing engine (:mod:`jaxdex.kernels.anneal`) on the energy of
:mod:`jaxdex.kernels.energy` with thousands of chains, then takes the ``top`` best chains
(distinct best V, lowest energy first), recomputes their contacts per phase and solves the
contact forces of every phase EXACTLY with Clarabel (``jaxdex.force.solve_exact``, SOC
cones, the same slip and f_min as the energy). A phase is ok when it has no collision
(fingertip overlap, obstacle penetration, contact off its chart), every fingertip is inside
its workspace and the exact solve finds equilibrium; the plan is feasible when every phase
0..n is ok (and, with goal contacts, every final contact is within ``goal_tol``). The first
feasible candidate is returned, else the lowest-energy one.

Phase 0 of every per-phase array is the start state, then one entry per phase end (the
layout of plan.json, DESIGN.md section 5). ``modes[j-1, i]`` is the symbol of agent i in
phase j.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxdex.kernels import anneal
from jaxdex.kernels import energy as ken
from jaxdex.kernels import schedules as sch
from jaxdex.problem import Problem, build_problem

DEFAULT_STEPS = 1000
DEFAULT_T0 = 3.0
DEFAULT_T_END = 1e-2


@dataclass(frozen=True)
class Plan:
    """Result of :func:`plan` (numpy arrays; n phases, k agents; phase 0 = start).

    V (n, k) int symbol indices; modes (n, k) symbol strings; times (n+1,);
    object_position (n+1, 3); object_quaternion (n+1, 4) [w, x, y, z];
    contact_point, normal (into the object), tip_center (n+1, k, 3); tip_quaternion
    (n+1, k, 4); in_contact (n+1, k) bool; forces (n+1, k, 3) exact (Clarabel), world, on
    the object; phase_ok (n+1,) bool; terms: energy terms (floats and per-phase lists);
    stats: chains, steps, energy_evaluations, compile_s, run_s, device, traces (name ->
    per-step array: step, best, q10, q50, q90, acceptance, temperature).
    """

    scene: Any
    seed: int
    feasible: bool
    energy: float
    V: np.ndarray
    modes: np.ndarray
    times: np.ndarray
    object_position: np.ndarray
    object_quaternion: np.ndarray
    contact_point: np.ndarray
    normal: np.ndarray
    tip_center: np.ndarray
    tip_quaternion: np.ndarray
    in_contact: np.ndarray
    forces: np.ndarray
    phase_ok: np.ndarray
    terms: dict
    stats: dict
    goal_reached: bool = True
    exact_status: tuple = ()
    relaxed_forces: np.ndarray | None = None
    uv: np.ndarray | None = None
    face: np.ndarray | None = None
    config: dict = field(default_factory=dict)


@cache
def _breakdown_fn(static: Any) -> Callable:
    return jax.jit(jax.vmap(lambda arr, V: ken.breakdown(static, arr, V), in_axes=(None, 0)))


def default_schedule(steps: int, T0: float = DEFAULT_T0, T_end: float = DEFAULT_T_END) -> Any:
    """Geometric cooling from T0 to T_end in ``steps`` steps (the default schedule)."""
    return sch.geometric(T0, T_end=T_end, n_steps=steps)


def _wrench(problem: Problem, q: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = problem.arrays
    w_, x, y, z = np.asarray(q, np.float64) / np.linalg.norm(q)
    R = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w_ * z), 2 * (x * z + w_ * y)],
            [2 * (x * y + w_ * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w_ * x)],
            [2 * (x * z - w_ * y), 2 * (y * z + w_ * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    com = np.asarray(p, np.float64) + R @ np.asarray(a.com, np.float64)
    ext = np.asarray(a.ext_wrench, np.float64)
    wf = float(a.mass) * np.asarray(a.gravity, np.float64) + ext[:3]
    return np.concatenate([wf, ext[3:]]), com


def exact_phases(problem: Problem, bd: dict[str, np.ndarray]) -> tuple[np.ndarray, ...]:
    """Exact (Clarabel) force solve of every phase 0..n of one breakdown.

    Rolling/resting contacts use mu * mu_margin (the energy's friction margin: the
    returned forces lie strictly inside the true cones), sliding ones mu; released agents
    carry no force; pseudo-agent (obstacle) contacts take part with their own mu.
    Returns (feasible (n+1,) bool, forces (n+1, k, 3) of the agents, total (n+1,), status
    tuple); with pseudo-agents the bd gains "pseudo_forces_exact" (n+1, Q, 3).
    """
    from jaxdex.force import solve_exact

    a = problem.arrays
    k, q = problem.static.k, problem.static.n_pseudo
    mu = np.asarray(a.mu, np.float64)
    margin = float(a.mu_margin)
    f_min = np.asarray(a.f_min, np.float64)
    active = np.asarray(a.active) > 0
    feas, forces, total, status, pforces = [], [], [], [], []
    for j in range(problem.static.n + 1):
        w, com = _wrench(problem, np.asarray(a.obj_quat)[j], np.asarray(a.obj_pos)[j])
        slip = np.asarray(bd["slip"][j], np.float64)
        mu_j = mu * np.where(np.any(slip != 0, axis=1), 1.0, margin)
        pts, nrm = np.asarray(bd["point"][j], np.float64), np.asarray(bd["normal"][j])
        act = active[j]
        fm = f_min
        if q:
            on = np.asarray(a.pseudo_on)[j] > 0
            pts = np.concatenate([pts, np.asarray(a.pseudo_point)[j]])
            nrm = np.concatenate([nrm, np.asarray(a.pseudo_normal)[j]])
            mu_j = np.concatenate([mu_j, np.asarray(a.pseudo_mu, np.float64)])
            slip = np.concatenate([slip, np.asarray(a.pseudo_slip)[j]])
            act = np.concatenate([act, on])
            fm = np.concatenate([f_min, np.zeros(q)])
        r = solve_exact(
            pts, np.asarray(nrm, np.float64), mu_j, w, com=com, cone="soc", f_min=fm,
            slip=slip if np.any(slip) else None, active=act,
        )
        feas.append(bool(r.feasible))
        fr = np.asarray(r.forces, np.float64)
        forces.append(fr[:k])
        pforces.append(fr[k:])
        total.append(float(np.linalg.norm(fr[:k], axis=1).sum()))
        status.append(str(r.status))
    if q:
        bd["pseudo_forces_exact"] = np.stack(pforces)
    return np.asarray(feas), np.stack(forces), np.asarray(total), tuple(status)


def geometry_fields(arr: Any, bd: dict[str, Any]) -> dict[str, np.ndarray]:
    """The Plan fields that come from the problem's object path and a breakdown: times,
    object pose, contacts, fingertip poses, in_contact, relaxed forces (numpy float64)."""
    f = lambda x: np.asarray(x, np.float64)  # noqa: E731
    return dict(
        times=f(arr.times), object_position=f(arr.obj_pos), object_quaternion=f(arr.obj_quat),
        contact_point=f(bd["point"]), normal=f(bd["normal"]), tip_center=f(bd["tip_center"]),
        tip_quaternion=f(bd["tip_quat"]), in_contact=np.asarray(arr.active) > 0,
        relaxed_forces=f(bd["forces"]),
    )


def _traces(stats: Any) -> dict[str, np.ndarray]:
    if stats is None:
        return {k: np.zeros(0) for k in
                ("step", "best", "q10", "q50", "q90", "acceptance", "temperature")}
    q = np.asarray(stats.quantiles)
    return {
        "step": np.asarray(stats.step),
        "best": np.asarray(stats.best),
        "q0": q[:, 0],
        "q10": q[:, 1],
        "q50": q[:, 2],
        "q90": q[:, 3],
        "q100": q[:, 4],
        "acceptance": np.asarray(stats.accept_rate),
        "temperature": np.asarray(stats.temperature),
        "active": np.asarray(stats.active),
    }


def _candidates(state: Any, top: int) -> list[tuple[float, np.ndarray]]:
    best_E = np.asarray(state.best_energy, np.float64)
    best_V = np.asarray(state.best_V)
    order = np.argsort(best_E, kind="stable")
    out, seen = [], set()
    for c in order:
        key = best_V[c].tobytes()
        if key in seen:
            continue
        seen.add(key)
        out.append((float(best_E[c]), best_V[c].astype(np.int32)))
        if len(out) >= top:
            break
    return out


def select_candidate(problem: Problem, state: Any, top: int) -> tuple[list, tuple]:
    """The exact re-check of the final chain state: the ``top`` best distinct V in energy
    order, the first whose every phase has no collision, no workspace excess and exact
    (Clarabel) equilibrium (and goal contacts within tolerance), else the best one.

    Returns (the candidates [(best energy, V (n, k))], (ci, breakdown dict, feasible,
    forces, total, status, phase_ok, goal_ok) of the chosen one; see
    :func:`exact_phases`)."""
    st, arr = problem.static, problem.arrays
    cands = _candidates(state, top)
    Vs = np.stack([v for _, v in cands])
    bds = jax.tree.map(np.asarray, _breakdown_fn(st)(arr, jnp.asarray(Vs)))
    chosen = None
    for ci in range(len(cands)):
        bd = {k: v[ci] for k, v in bds.items()}
        ok_geom = ~bd["collision"] & (bd["workspace"] == 0)
        if not ok_geom[1:].all() and chosen is not None:
            continue
        feas, forces, total, status = exact_phases(problem, bd)
        phase_ok = ok_geom & feas
        goal_ok = bool(np.all(bd["goal"] <= float(arr.goal_tol)))
        item = (ci, bd, feas, forces, total, status, phase_ok, goal_ok)
        if chosen is None:
            chosen = item
        if phase_ok.all() and goal_ok:
            chosen = item
            break
    return cands, chosen


def plan(
    scene: Any,
    *,
    chains: int = 1024,
    seed: int = 0,
    steps: int | None = None,
    schedule: Any = None,
    mode: str = "chains",
    chunk: int = 100,
    callback: Callable[[dict], Any] | None = None,
    dtype: Any = None,
    replicas: int = 8,
    top: int = 16,
    problem: Problem | None = None,
    problem_options: dict | None = None,
) -> Plan:
    """Plan a local motion for a scene (a Scene or a path to a scene TOML).

    chains: number of annealing chains; seed: PRNG seed (same seed, same plan); steps:
    annealing steps per chain (default ``DEFAULT_STEPS``, or the schedule's T_end step
    count when a schedule is given); schedule: a ``kernels.schedules.Schedule`` (default
    geometric DEFAULT_T0 -> DEFAULT_T_END over ``steps``); mode: "chains", "single",
    "tempering" (``replicas`` per group), "random", "greedy"; chunk: steps per compiled
    chunk; callback(dict) after each chunk with floats: chunk, step, n_steps, best, q10,
    q50, q90, acceptance, temperature, evaluations, elapsed_s (return True to stop);
    dtype: float dtype of the kernels (default float32; float64 for 2D scenes when
    jax_enable_x64 is on: the relaxed force solve is unreliable in float32 on planar
    problems); top: candidates re-checked exactly;
    problem_options: keyword arguments of ``build_problem``.
    """
    if isinstance(scene, str | Path):
        from jaxdex.scene import load_scene

        scene = load_scene(scene)
    if dtype is None:
        x64 = bool(jax.config.jax_enable_x64)
        dtype = jnp.float64 if (int(scene.dim) == 2 and x64) else jnp.float32
    if problem is None:
        problem = build_problem(scene, dtype=dtype, **(problem_options or {}))
    st, arr = problem.static, problem.arrays
    if mode == "single":
        chains = 1
    if mode == "tempering" and chains % replicas:
        raise ValueError(f"tempering: chains = {chains} must be a multiple of {replicas}")
    if schedule is None:
        steps = DEFAULT_STEPS if steps is None else int(steps)
        schedule = default_schedule(steps)
    elif steps is None:
        steps = schedule.n_steps()
        if steps is None:
            raise ValueError("plan: this schedule needs an explicit number of steps")
    params = anneal.AnnealParams(schedule, 10.0)
    energy_fn = ken.make_energy_fn(st, arr)
    aprob = anneal.Problem(energy_fn, st.n, st.k, st.n_symbols, ken.empty_cache(st, arr))

    def cb(p: anneal.Progress) -> Any:
        if callback is None:
            return None
        s = p.stats
        q = np.asarray(s.quantiles)[-1]
        return callback(
            dict(
                chunk=float(p.chunk),
                step=float(p.step),
                n_steps=float(p.n_steps),
                best=float(p.best_energy),
                q10=float(q[1]),
                q50=float(q[2]),
                q90=float(q[3]),
                acceptance=float(np.asarray(s.accept_rate)[-1]),
                temperature=float(np.asarray(s.temperature)[-1]),
                evaluations=float(p.evaluations),
                elapsed_s=float(p.elapsed_s),
            )
        )

    key = jax.random.PRNGKey(seed)
    t0 = time.perf_counter()
    res = anneal.run(
        key, aprob, chains, n_steps=steps, chunk=min(chunk, steps), params=params, mode=mode,
        callback=cb, replicas=replicas if mode == "tempering" else 1, shard=True,
    )
    anneal_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    cands, (ci, bd, feas, forces, total, status, phase_ok, goal_ok) = select_candidate(
        problem, res.state, top)
    check_s = time.perf_counter() - t1
    V = cands[ci][1]
    symbols = np.asarray(st.symbols, dtype=object)
    terms = {
        "energy_relaxed": float(bd["energy"]),
        "collision": int(np.sum(bd["collision"][1:])),
        "equilibrium_relaxed": int(np.sum(bd["equilibrium"][1:])),
        "equilibrium_exact": int(np.sum(~feas[1:])),
        "force_relaxed": float(np.sum(bd["force"][1:])),
        "force_exact": float(np.sum(total[1:])),
        "changes": int(np.sum(bd["changes"])),
        "workspace": int(np.sum(bd["workspace"][1:])),
        "goal_distance": [float(x) for x in bd["goal"]],
        "agent_pair": bd["agent_pair"].tolist(),
        "obstacle": bd["obstacle"].tolist(),
        "chart": bd["chart"].tolist(),
        "residual": bd["rel_residual"].tolist(),
        "exact_feasible": feas.tolist(),
        "min_pair_gap": bd["min_pair_gap"].tolist(),
    }
    dev = jax.devices()[0]
    stats = {
        "chains": int(chains),
        "steps": int(res.steps),
        "energy_evaluations": int(res.evaluations),
        "compile_s": float(res.compile_s),
        "run_s": float(res.run_s),
        "anneal_s": float(anneal_s),
        "check_s": float(check_s),
        "device": f"{dev.platform}:{dev.device_kind}",
        "devices": anneal.shard_devices(chains, mode),  # the chains run split over these
        "mode": mode,
        "best_chain": int(res.best_chain),
        "candidate": int(ci),
        "traces": _traces(res.stats),
    }
    config = {
        "chains": int(chains),
        "seed": int(seed),
        "steps": int(steps),
        "mode": mode,
        "chunk": int(chunk),
        "replicas": int(replicas),
        "top": int(top),
        "dtype": str(jnp.dtype(dtype)),
        "schedule": {"kind": schedule.kind,
                     **{k: float(v) for k, v in schedule.params._asdict().items()}}
        if hasattr(schedule, "params") else str(schedule),
        "problem": {
            "cone": st.cone, "cold_iters": st.cold_iters, "warm_iters": st.warm_iters,
            "margin": float(arr.margin), "goal_tol": float(arr.goal_tol),
            "weights": {k: float(v) for k, v in arr.weights._asdict().items()},
        },
    }
    return Plan(
        scene=scene,
        seed=int(seed),
        feasible=bool(phase_ok.all() and goal_ok),
        energy=float(cands[ci][0]),
        V=V,
        modes=symbols[V],
        **geometry_fields(arr, bd),
        forces=forces,
        phase_ok=phase_ok,
        terms=terms,
        stats=stats,
        goal_reached=goal_ok,
        exact_status=status,
        uv=np.asarray(bd["uv"], np.float64),
        face=np.asarray(arr.face),
        config=config,
    )
