"""Sequential reference of the local planner: one chain, as the thesis ran it (Fig. 2).

A plain Python / NumPy loop. The energy of a V is computed term by term in NumPy
(float64) with Clarabel (``jaxdex.force.solve_exact``, SOC cones) for the contact forces of
every phase, independently of ``jaxdex.kernels.energy`` except for the contact kinematics:
the per-agent contact rollout (``montana.rollout`` + ``contact_world`` and the slip
direction) reuses the jitted single-chain kernel ``energy.agent_data`` (one jitted call per
agent; the thesis integrated Montana's equations the same way, one chain at a time).
Collisions (fingertip pair distances, plane and box obstacle distances, chart exits),
workspace checks, symbol changes, goal distance and the weighted sum are re-implemented
here in NumPy.

``ReferenceEnergy(problem).energy(V)`` recomputes everything (Compute_energy(V) of Fig. 2);
``incremental=True`` re-rolls only the changed agent and re-solves only the phases from
the changed one on (a fair, faster sequential baseline). ``anneal(problem, ...)`` is the
thesis loop: random V, pick (i, j), random other symbol, Metropolis acceptance, geometric
cooling until T < T_end.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import cache
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxdex.force import solve_exact
from jaxdex.kernels import energy as ken
from jaxdex.problem import Problem


def _quat_mat(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


@cache
def _agent_fn(static: Any) -> Any:
    return jax.jit(lambda arr, a, v: ken.agent_data(static, arr, a, v))


@dataclass
class RefTerms:
    """Per-phase terms over phase ends 0..n (numpy); see ReferenceEnergy.terms."""

    collision: np.ndarray
    agent_pair: np.ndarray
    obstacle: np.ndarray
    chart: np.ndarray
    equilibrium: np.ndarray
    force: np.ndarray
    forces: np.ndarray
    workspace: np.ndarray
    changes: np.ndarray
    goal: np.ndarray
    energy: float


class ReferenceEnergy:
    """NumPy + Clarabel energy of one chain for a Problem (float64 copies of its arrays)."""

    def __init__(self, problem: Problem):
        self.problem = problem
        self.st = problem.static
        a = problem.arrays
        self.arr = a
        f = lambda x: np.asarray(x, np.float64)  # noqa: E731
        self.radius, self.mu, self.f_min = f(a.radius), f(a.mu), f(a.f_min)
        self.mu_margin = float(a.mu_margin)  # rolling/resting contacts: mu * margin
        self.pos, self.quat = f(a.obj_pos), f(a.obj_quat)
        self.Rs = np.stack([_quat_mat(q) for q in self.quat])
        self.com_w = self.pos + np.einsum("jab,b->ja", self.Rs, f(a.com))
        ext = f(a.ext_wrench)
        self.wrench = np.concatenate([float(a.mass) * f(a.gravity) + ext[:3], ext[3:]])
        self.ws_kind = np.asarray(a.ws_kind)
        self.ws_center, self.ws_radius, self.ws_half = f(a.ws_center), f(a.ws_radius), f(
            a.ws_half
        )
        self.planes = [
            (f(a.plane_point)[i], f(a.plane_normal)[i])
            for i in range(self.st.n_planes)
            if float(a.plane_on[i]) > 0
        ]
        self.boxes = [
            (f(a.box_pos)[i], _quat_mat(f(a.box_quat)[i]), f(a.box_half)[i])
            for i in range(self.st.n_boxes)
            if float(a.box_on[i]) > 0
        ]
        self.goal = f(a.goal_contacts)
        self.has_goal = float(a.has_goal) > 0
        self.w = {k: float(v) for k, v in a.weights._asdict().items()}
        self.margin = float(a.margin)
        self._fn = _agent_fn(self.st)
        self.evaluations = 0
        self._kin: dict[int, tuple] = {}
        self._V: np.ndarray | None = None
        self._phases: list | None = None

    # --------------------------------------------------------------- kinematics (JAX)
    def kinematics(self, a: int, v: np.ndarray) -> tuple[np.ndarray, ...]:
        """Agent a under symbols v (n,): valid (n+1,), point, normal, tip_center, slip."""
        d = self._fn(self.arr, jnp.int32(a), jnp.asarray(v, jnp.int32))
        return tuple(
            np.asarray(x, np.float64) if x.dtype != bool else np.asarray(x)
            for x in (d.valid, d.point, d.normal, d.tip_center, d.slip)
        )

    # --------------------------------------------------------------- numpy terms
    def _phase(self, j: int, valid, point, normal, center, slip) -> tuple:
        """Checks and exact forces of phase end j: (pair, obst, chart, ws_count, feas,
        total, forces)."""
        k = self.st.k
        pair = False
        for a in range(k):
            for b in range(a + 1, k):
                gap = np.linalg.norm(center[a] - center[b]) - self.radius[a] - self.radius[b]
                pair |= gap < self.margin
        obst = False
        for a in range(k):
            c, r = center[a], self.radius[a]
            for p0, nrm in self.planes:
                obst |= float(np.dot(c - p0, nrm)) - r < 0.0
            for bp, bR, bh in self.boxes:
                q = np.abs(bR.T @ (c - bp)) - bh
                sd = np.linalg.norm(np.maximum(q, 0.0)) + min(q.max(), 0.0)
                obst |= sd - r < 0.0
        chart = not bool(np.all(valid))
        ws, ws_x = 0, 0.0
        for a in range(k):
            d = center[a] - self.ws_center[a]
            if self.ws_kind[a] == 1:
                out = max(np.linalg.norm(d) - self.ws_radius[a], 0.0)
            elif self.ws_kind[a] == 2:
                out = np.linalg.norm(np.maximum(np.abs(d) - self.ws_half[a], 0.0))
            else:
                out = 0.0
            ws += int(out > 0)
            ws_x += out / self.radius[a]
        sl = slip if np.any(slip) else None
        mu = self.mu * np.where(np.any(slip != 0, axis=1), 1.0, self.mu_margin)
        r = solve_exact(
            point, normal, mu, self.wrench, com=self.com_w[j], cone="soc",
            f_min=self.f_min, slip=sl,
        )
        return (pair, obst, chart, ws, bool(r.feasible), float(r.total), np.asarray(r.forces),
                ws_x)

    def terms(self, V: np.ndarray, *, changed: tuple[int, int] | None = None) -> RefTerms:
        """All terms of V over phase ends 0..n. ``changed=(j, i)``: incremental (only agent
        i re-rolled, phases j+1..n re-solved; needs the previous call's V to differ only
        there)."""
        V = np.asarray(V, np.int32)
        n, k = self.st.n, self.st.k
        self.evaluations += 1
        if changed is None or self._V is None:
            kin = {a: self.kinematics(a, V[:, a]) for a in range(k)}
            first = 0
        else:
            j, i = changed
            kin = dict(self._kin)
            kin[i] = self.kinematics(i, V[:, i])
            first = j + 1
        valid = np.stack([kin[a][0] for a in range(k)], 1)
        point = np.stack([kin[a][1] for a in range(k)], 1)
        normal = np.stack([kin[a][2] for a in range(k)], 1)
        center = np.stack([kin[a][3] for a in range(k)], 1)
        slip = np.stack([kin[a][4] for a in range(k)], 1)
        phase = list(self._phases) if (self._phases is not None and first > 0) else [None] * (
            n + 1
        )
        for jj in range(first, n + 1):
            phase[jj] = self._phase(jj, valid[jj], point[jj], normal[jj], center[jj], slip[jj])
        self._kin, self._V, self._phases = kin, V, phase
        pair = np.array([p[0] for p in phase])
        obst = np.array([p[1] for p in phase])
        chart = np.array([p[2] for p in phase])
        ws = np.array([p[3] for p in phase])
        feas = np.array([p[4] for p in phase])
        total = np.array([p[5] for p in phase])
        forces = np.stack([p[6] for p in phase])
        ws_x = np.array([p[7] for p in phase])
        coll = pair | obst | chart
        changes = np.sum(V[1:] != V[:-1], axis=0)
        if self.has_goal:
            p_body = (point[-1] - self.pos[-1]) @ self.Rs[-1]
            goal = np.linalg.norm(p_body - self.goal, axis=1)
        else:
            goal = np.zeros(k)
        w = self.w
        E = (
            w["Kc"] * coll[1:].sum()
            + w["Ke"] * (~feas[1:]).sum()
            + w["Kf"] * total[1:][feas[1:]].sum()
            + w["Kg"] * changes.sum()
            + w["Kw"] * (ws[1:].sum() + ws_x[1:].sum())
            + w["Kgoal"] * goal.sum()
        )
        E = float(E) if np.isfinite(E) else float("inf")
        return RefTerms(coll, pair, obst, chart, ~feas, total, forces, ws, changes, goal, E)

    def snapshot(self) -> tuple:
        """The incremental cache (restore it after a rejected proposal)."""
        return self._kin, self._V, self._phases

    def restore(self, snap: tuple) -> None:
        """Restore a snapshot()."""
        self._kin, self._V, self._phases = snap

    def energy(self, V: np.ndarray, *, changed: tuple[int, int] | None = None) -> float:
        """E(V) (float)."""
        return self.terms(V, changed=changed).energy


@dataclass
class RefResult:
    """Result of the sequential reference annealing."""

    best_V: np.ndarray
    best_energy: float
    energies: np.ndarray
    evaluations: int
    seconds: float


def anneal(
    problem: Problem,
    *,
    steps: int = 1000,
    seed: int = 0,
    T0: float = 3.0,
    T_end: float = 1e-2,
    incremental: bool = False,
    time_limit: float | None = None,
) -> RefResult:
    """The thesis local planner (Fig. 2), one chain, geometric cooling T0 -> T_end in
    ``steps`` steps (stops early after ``time_limit`` seconds)."""
    st = problem.static
    rng = np.random.default_rng(seed)
    ref = ReferenceEnergy(problem)
    V = rng.integers(0, st.n_symbols, size=(st.n, st.k)).astype(np.int32)
    E = ref.energy(V)
    best_V, best_E = V.copy(), E
    alpha = (T_end / T0) ** (1.0 / max(steps, 1))
    T = T0
    trace = [E]
    t0 = time.perf_counter()
    s = 0
    while T > T_end and s < steps:
        j, i = int(rng.integers(st.n)), int(rng.integers(st.k))
        Vn = V.copy()
        Vn[j, i] = (V[j, i] + int(rng.integers(1, st.n_symbols))) % st.n_symbols
        snap = ref.snapshot()
        En = ref.energy(Vn, changed=(j, i) if incremental else None)
        if En < E or np.exp(-(En - E) / T) > rng.random():
            V, E = Vn, En
            if E < best_E:
                best_V, best_E = V.copy(), E
        else:
            ref.restore(snap)
        trace.append(E)
        T *= alpha
        s += 1
        if time_limit is not None and time.perf_counter() - t0 > time_limit:
            break
    return RefResult(best_V, best_E, np.asarray(trace), ref.evaluations,
                     time.perf_counter() - t0)
