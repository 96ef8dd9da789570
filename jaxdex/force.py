"""Exact contact-force solve with Clarabel (LP with friction pyramids, SOCP with cones).

The reference for the relaxed batched solve in ``jaxdex.kernels.force`` (DESIGN.md 2.4):

    minimise   sum_i ||f_i||            (pyramid LP: sum of unit-edge weights)
    subject to sum_i f_i + w_f = 0,  sum_i (p_i - com) x f_i + w_t = 0,  f_i in C_i

Each contact i works in its local frame (t1, t2, n) (same rule as
``jaxdex.kernels.force.contact_frames``); normals point INTO the object and the forces
returned are world-frame forces ON the object.

- rolling/resting contact, ``cone="soc"``: ||f_t|| <= mu f_n, f_n >= f_min, with an
  epigraph variable t_i >= ||f_i|| in the objective;
- rolling/resting contact, ``cone="pyramid"``: f_i = sum_j beta_ij e_ij with
  ``edges`` unit edge vectors e_ij ON the cone (an inscribed pyramid, so every pyramid
  force is inside the true cone), beta >= 0, f_n >= f_min; objective sum beta_ij (an upper
  bound of ||f_i||); ``total`` reports the Euclidean sum of magnitudes;
- sliding contact (nonzero tangential ``slip`` row s_i): f_i = lambda_i (n_i - mu_i s_i),
  lambda_i >= f_min (kinetic friction), objective |n_i - mu_i s_i| lambda_i;
- released agent (``active`` False): no variable, zero force;
- obstacle (pseudo-agent) contacts are ordinary contacts with their own mu.

2D problems use the same call with every z-component zero (points, normals, com, slip)
and only fx, fy, tz of the wrench nonzero: the forces are then kept in the plane, the
equilibrium has 3 rows and the pyramid has 2 edges (n +- mu t) whatever ``edges`` says
(``planar`` forces or disables this detection).

Infeasible problems and invalid input (non-finite values, zero normals, mu < 0,
f_min < 0) return ``feasible=False``, zero forces and ``total=0.0``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import clarabel
import numpy as np
from scipy import sparse

_OK = {"Solved", "AlmostSolved"}


@dataclass(frozen=True)
class ExactResult:
    """Result of ``solve_exact``.

    feasible: Clarabel solved the problem. forces: (k,3) world forces on the object.
    total: sum of force magnitudes. status: Clarabel status name (or "InvalidInput").
    objective: Clarabel's optimal objective (SOC: = total; pyramid: sum of edge weights).
    certificate: dual values: ``equilibrium`` (6,) multipliers of the equilibrium rows
    (for an infeasible problem Clarabel's Farkas certificate: a wrench-space direction
    separating -w from the contact wrench cone), ``z`` all duals, ``s`` the slacks.
    """

    feasible: bool
    forces: np.ndarray
    total: float
    status: str
    objective: float = 0.0
    certificate: dict = field(default_factory=dict)


@dataclass(frozen=True)
class ExactProblem:
    """Clarabel data of one force problem (``build_exact``): min q^T x, A x + s = b, s in
    cones; layout maps variables back to contact forces; rows are the equilibrium rows."""

    P: object
    q: np.ndarray
    A: object
    b: np.ndarray
    cones: list
    layout: list
    rows: list
    k: int


def _csc(M: np.ndarray) -> sparse.csc_matrix:
    """Dense (m, n) -> CSC built from its nonzeros directly (cheaper than from dense)."""
    cols, rows_ = np.nonzero(M.T)
    indptr = np.zeros(M.shape[1] + 1, np.int64)
    np.cumsum(np.bincount(cols, minlength=M.shape[1]), out=indptr[1:])
    return sparse.csc_matrix((M[rows_, cols], rows_.astype(np.int64), indptr), shape=M.shape)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (k,3) arrays."""
    return np.stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1], a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                     a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]], axis=1)


def contact_frames_np(normals: np.ndarray) -> np.ndarray:
    """(k,3,3) frames with columns (t1, t2, n) for unit normals (k,3) (numpy)."""
    n = np.asarray(normals, float)
    h = np.where((np.abs(n[:, 2]) < 0.9)[:, None], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0])
    t1 = _cross(h, n)
    t1 /= np.maximum(np.linalg.norm(t1, axis=1), 1e-30)[:, None]
    t2 = _cross(n, t1)
    return np.stack([t1, t2, n], axis=-1)


def _per_contact(x, k: int, name: str) -> np.ndarray:
    a = np.asarray(x, float)
    if a.ndim == 0:
        a = np.full(k, float(a))
    if a.shape != (k,):
        raise ValueError(f"solve_exact: {name} has shape {a.shape}, expected () or ({k},)")
    return a


def _invalid(k: int) -> ExactResult:
    return ExactResult(False, np.zeros((k, 3)), 0.0, "InvalidInput", 0.0, {})


def solve_exact(
    points: np.ndarray,
    normals: np.ndarray,
    mu: float | np.ndarray,
    wrench: np.ndarray,
    *,
    com: np.ndarray,
    cone: str = "pyramid",
    f_min: float | np.ndarray = 0.0,
    slip: np.ndarray | None = None,
    active: np.ndarray | None = None,
    edges: int = 4,
    planar: bool | None = None,
    settings: clarabel.DefaultSettings | None = None,
) -> ExactResult:
    """Solve one contact-force problem exactly with Clarabel.

    points, normals: (k,3) world, normals into the object (need not be unit).
    mu, f_min: scalar or (k,). wrench: (6,) external [force, torque about com]. com (3,).
    slip: (k,3) slip directions (tangential part used; zero row = not sliding) or None.
    active: (k,) bool or None. cone: "pyramid" (LP, ``edges`` sides) or "soc".
    """
    return solve_built(
        build_exact(points, normals, mu, wrench, com=com, cone=cone, f_min=f_min, slip=slip,
                    active=active, edges=edges, planar=planar),
        settings,
    )


def build_exact(
    points: np.ndarray,
    normals: np.ndarray,
    mu: float | np.ndarray,
    wrench: np.ndarray,
    *,
    com: np.ndarray,
    cone: str = "pyramid",
    f_min: float | np.ndarray = 0.0,
    slip: np.ndarray | None = None,
    active: np.ndarray | None = None,
    edges: int = 4,
    planar: bool | None = None,
) -> ExactProblem | ExactResult:
    """Assemble the Clarabel data of one problem (``solve_exact`` without the solve).

    points, normals: (k,3) world, normals into the object (need not be unit).
    mu, f_min: scalar or (k,). wrench: (6,) external [force, torque about com]. com (3,).
    slip: (k,3) slip directions (tangential part used; zero row = not sliding) or None.
    active: (k,) bool or None. cone: "pyramid" (LP, ``edges`` sides) or "soc".
    Returns an ExactProblem, or the final ExactResult when no solve is needed (invalid
    input, every agent released).
    """
    if cone not in ("pyramid", "soc"):
        raise ValueError(f"solve_exact: cone = {cone!r}: expected 'pyramid' or 'soc'")
    P = np.asarray(points, float).reshape(-1, 3)
    k = P.shape[0]
    N = np.asarray(normals, float).reshape(k, 3)
    mu = _per_contact(mu, k, "mu")
    fmin = _per_contact(f_min, k, "f_min")
    w = np.asarray(wrench, float).reshape(6)
    c = np.asarray(com, float).reshape(3)
    S = np.zeros((k, 3)) if slip is None else np.asarray(slip, float).reshape(k, 3)
    act = np.ones(k, bool) if active is None else np.asarray(active, bool).reshape(k)
    arrays = (P, N, mu, fmin, w, c, S)
    if not all(np.all(np.isfinite(a)) for a in arrays):
        return _invalid(k)
    nlen = np.linalg.norm(N, axis=1)
    if np.any((nlen <= 1e-9) & act) or np.any(mu < 0) or np.any(fmin < 0):
        return _invalid(k)
    N = N / np.where(nlen > 1e-9, nlen, 1.0)[:, None]
    if planar is None:
        planar = bool(
            np.all(P[:, 2] == 0)
            and np.all(N[:, 2] == 0)
            and c[2] == 0
            and np.all(S[:, 2] == 0)
            and np.all(w[2:5] == 0)
        )
    R = contact_frames_np(N)
    rel = P - c
    rows = [0, 1, 5] if planar else list(range(6))
    comps = [0, 2] if planar else [0, 1, 2]  # local components used (t1, [t2], n)
    neq = len(rows)

    def g_col(i: int, v: np.ndarray) -> np.ndarray:
        x, y, z = rel[i]
        full = (v[0], v[1], v[2], y * v[2] - z * v[1], z * v[0] - x * v[2], x * v[1] - y * v[0])
        return np.array([full[r] for r in rows])

    # variables and constraint blocks
    cols_eq: list[np.ndarray] = []  # equilibrium column per variable
    qv: list[float] = []
    blocks: list[tuple[str, list[tuple[int, float, int]], list[float]]] = []
    # block: (cone kind, entries (row_in_block, coef, var), b values); s = b - A x
    layout = []
    for i in range(k):
        if not act[i]:
            layout.append(("off", []))
            continue
        s_t = S[i] - S[i].dot(N[i]) * N[i]
        if planar:
            s_t[2] = 0.0
        sl = np.linalg.norm(s_t)
        if sl > 1e-9:
            d = N[i] - mu[i] * s_t / sl
            v = len(qv)
            cols_eq.append(g_col(i, d))
            qv.append(float(np.linalg.norm(d)))
            blocks.append(("nn", [(0, -1.0, v)], [-fmin[i]]))
            layout.append(("slide", [(v, d)]))
            continue
        if cone == "pyramid":
            m = 2 if planar else int(edges)
            if m < 2:
                raise ValueError(f"solve_exact: edges = {edges}: expected >= 2")
            scale = 1.0 / math.sqrt(1.0 + mu[i] ** 2)
            ent = []
            vars_ = []
            for j in range(m):
                th = 2.0 * math.pi * j / m
                loc = np.array([mu[i] * math.cos(th), mu[i] * math.sin(th), 1.0]) * scale
                if planar:
                    loc = np.array([mu[i] * (1.0 if j == 0 else -1.0), 0.0, 1.0]) * scale
                e = R[i] @ loc
                v = len(qv)
                cols_eq.append(g_col(i, e))
                qv.append(1.0)
                blocks.append(("nn", [(0, -1.0, v)], [0.0]))
                ent.append((0, -scale, v))
                vars_.append((v, e))
            blocks.append(("nn", ent, [-fmin[i]]))  # normal >= f_min
            layout.append(("pyr", vars_))
        else:
            base = len(qv)
            vs = []
            for jj, comp in enumerate(comps):
                cols_eq.append(g_col(i, R[i][:, comp]))
                qv.append(0.0)
                vs.append((base + jj, R[i][:, comp]))
            tv = len(qv)
            cols_eq.append(np.zeros(neq))
            qv.append(1.0)
            va = base
            vn = base + len(comps) - 1
            blocks.append(("nn", [(0, -1.0, vn)], [-fmin[i]]))
            if planar:  # |a| <= mu n as two half-spaces
                blocks.append(("nn", [(0, -mu[i], vn), (0, 1.0, va)], [0.0]))
                blocks.append(("nn", [(0, -mu[i], vn), (0, -1.0, va)], [0.0]))
                blocks.append(("soc3", [(0, -1.0, tv), (1, -1.0, va), (2, -1.0, vn)], [0.0] * 3))
            else:
                vb = base + 1
                blocks.append(("soc3", [(0, -mu[i], vn), (1, -1.0, va), (2, -1.0, vb)], [0.0] * 3))
                blocks.append(
                    (
                        "soc4",
                        [(0, -1.0, tv), (1, -1.0, va), (2, -1.0, vb), (3, -1.0, vn)],
                        [0.0] * 4,
                    )
                )
            layout.append(("soc", vs))
    nv = len(qv)
    if nv == 0:  # every agent released: feasible only without external wrench
        ok = bool(np.all(w[rows] == 0))
        return ExactResult(ok, np.zeros((k, 3)), 0.0, "Solved" if ok else "PrimalInfeasible")

    # assemble: zero cone first, then nonnegatives, then SOCs (grouped for Clarabel)
    order = [b for b in blocks if b[0] == "nn"] + [b for b in blocks if b[0] != "nn"]
    n_rows = neq + sum(len(bv) for _, _, bv in order)
    A = np.zeros((n_rows, nv))
    A[:neq] = np.stack(cols_eq, axis=1)  # (neq, nv) equilibrium rows
    b = np.zeros(n_rows)
    b[:neq] = -w[rows]
    cones = [clarabel.ZeroConeT(neq)]
    n_nn = sum(1 for b_ in blocks if b_[0] == "nn")
    if n_nn:
        cones.append(clarabel.NonnegativeConeT(n_nn))
    row = neq
    for kind, ent, bv in order:
        for r, coef, v in ent:
            A[row + r, v] += coef
        b[row : row + len(bv)] = bv
        row += len(bv)
        if kind == "soc3":
            cones.append(clarabel.SecondOrderConeT(3))
        elif kind == "soc4":
            cones.append(clarabel.SecondOrderConeT(4))
    A = _csc(A)
    Pq = sparse.csc_matrix((np.zeros(0), np.zeros(0, np.int64), np.zeros(nv + 1, np.int64)),
                           shape=(nv, nv))
    return ExactProblem(Pq, np.asarray(qv, float), A, b, cones, layout, rows, k)


def solve_built(problem: ExactProblem | ExactResult,
                settings: clarabel.DefaultSettings | None = None) -> ExactResult:
    """Solve a problem assembled by ``build_exact`` with Clarabel (the solver call only)."""
    if isinstance(problem, ExactResult):
        return problem
    if settings is None:
        settings = clarabel.DefaultSettings()
        settings.verbose = False
    pb = problem
    sol = clarabel.DefaultSolver(pb.P, pb.q, pb.A, pb.b, pb.cones, settings).solve()
    k, rows, layout = pb.k, pb.rows, pb.layout
    neq = len(rows)
    status = str(sol.status).split(".")[-1]
    z = np.asarray(sol.z, float)
    eq_dual = np.zeros(6)
    eq_dual[rows] = z[:neq]
    cert = {"equilibrium": eq_dual, "z": z, "s": np.asarray(sol.s, float)}
    if status not in _OK:
        return ExactResult(False, np.zeros((k, 3)), 0.0, status, 0.0, cert)
    x = np.asarray(sol.x, float)
    F = np.zeros((k, 3))
    for i, (_kind, vs) in enumerate(layout):
        for v, vec in vs:
            F[i] += x[v] * vec
    total = float(np.sum(np.linalg.norm(F, axis=1)))
    return ExactResult(True, F, total, status, float(sol.obj_val), cert)


def _surface_samples(rng: np.random.Generator, shape: str, size: dict, k: int):
    """k points on a shape's surface and outward unit normals (body frame)."""
    if shape == "sphere":
        d = rng.normal(size=(k, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return size["radius"] * d, d
    if shape == "ellipsoid":
        a = np.asarray(size["semi_axes"], float)
        d = rng.normal(size=(k, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        p = a * d
        n = p / a**2
        return p, n / np.linalg.norm(n, axis=1, keepdims=True)
    if shape == "box":
        h = np.asarray(size["half_extents"], float)
        axis = rng.integers(0, 3, size=k)
        sign = rng.choice([-1.0, 1.0], size=k)
        p = rng.uniform(-0.9, 0.9, size=(k, 3)) * h
        p[np.arange(k), axis] = sign * h[axis]
        n = np.zeros((k, 3))
        n[np.arange(k), axis] = sign
        return p, n
    if shape == "cylinder":
        r, hl = float(size["radius"]), float(size["half_length"])
        side = rng.uniform(size=k) < (r * hl * 2) / (r * hl * 2 + r * r)
        th = rng.uniform(0, 2 * np.pi, size=k)
        z = rng.uniform(-0.9, 0.9, size=k) * hl
        rho = np.sqrt(rng.uniform(size=k)) * 0.9 * r
        sgn = rng.choice([-1.0, 1.0], size=k)
        p = np.where(
            side[:, None],
            np.stack([r * np.cos(th), r * np.sin(th), z], 1),
            np.stack([rho * np.cos(th), rho * np.sin(th), sgn * hl], 1),
        )
        n = np.where(
            side[:, None],
            np.stack([np.cos(th), np.sin(th), 0 * th], 1),
            np.stack([0 * th, 0 * th, sgn], 1),
        )
        return p, n
    if shape == "disk":
        th = rng.uniform(0, 2 * np.pi, size=k)
        d = np.stack([np.cos(th), np.sin(th), 0 * th], 1)
        return size["radius"] * d, d
    if shape == "rectangle":
        h = np.asarray(size["half_extents"], float)
        axis = rng.integers(0, 2, size=k)
        sign = rng.choice([-1.0, 1.0], size=k)
        p = np.zeros((k, 3))
        p[:, :2] = rng.uniform(-0.9, 0.9, size=(k, 2)) * h
        p[np.arange(k), axis] = sign * h[axis]
        n = np.zeros((k, 3))
        n[np.arange(k), axis] = sign
        return p, n
    raise ValueError(f"unknown shape {shape!r}")


def random_problems(
    seed: int,
    count: int,
    k: int,
    *,
    shapes: tuple[str, ...] = ("sphere", "box", "cylinder", "ellipsoid"),
    mu_range: tuple[float, float] = (0.2, 1.0),
    external: float = 0.5,
    fmin_frac: float = 0.5,
) -> dict[str, np.ndarray]:
    """Random grasp problems for studies and tests (numpy, float64).

    Objects of random shape/size (0.03-0.1 m), mass 0.1-2 kg, com offset up to 10 % of the
    size and random orientation; k contacts uniformly on the surface; gravity (-z) plus,
    for half of them, a random external wrench of about ``external`` * m g (torque
    ``external`` * m g * size); for k = 2 the com is put on the contact line (else two
    point contacts can never balance gravity); f_min = U(0, 0.2) m g on a ``fmin_frac``
    share of them.
    Returns dict with points (count,k,3), normals (into the object), mu (count,k),
    wrench (count,6), com (count,3), f_min (count,k), mass (count,), shape (count,) str.

    ``shapes=("disk", "rectangle")`` gives 2D problems in the plane z = 0 (rotation about
    z, gravity along -y, external fx, fy, tz only; for k = 2 the com lies on the contact
    line as in 3D). Do not mix 2D and 3D shapes in one call.
    """
    rng = np.random.default_rng(seed)
    planar = shapes[0] in ("disk", "rectangle")
    out = {
        "points": np.zeros((count, k, 3)),
        "normals": np.zeros((count, k, 3)),
        "mu": rng.uniform(*mu_range, size=(count, k)),
        "wrench": np.zeros((count, 6)),
        "com": np.zeros((count, 3)),
        "f_min": np.zeros((count, k)),
        "mass": rng.uniform(0.1, 2.0, size=count),
        "shape": np.empty(count, dtype=object),
    }
    g = 9.81
    for t in range(count):
        shape = shapes[rng.integers(len(shapes))]
        s = rng.uniform(0.03, 0.1)
        if shape == "sphere":
            size = {"radius": s}
        elif shape == "box":
            size = {"half_extents": s * rng.uniform(0.4, 1.0, 3)}
        elif shape == "cylinder":
            size = {"radius": s * rng.uniform(0.4, 1.0), "half_length": s * rng.uniform(0.4, 1.5)}
        elif shape == "disk":
            size = {"radius": s}
        elif shape == "rectangle":
            size = {"half_extents": s * rng.uniform(0.4, 1.0, 2)}
        else:
            size = {"semi_axes": s * rng.uniform(0.4, 1.0, 3)}
        p, n = _surface_samples(rng, shape, size, k)
        q = rng.normal(size=4)
        if planar:
            q[1:3] = 0.0
        q /= np.linalg.norm(q)
        w0, x, y, z = q
        Rm = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - w0 * z), 2 * (x * z + w0 * y)],
                [2 * (x * y + w0 * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w0 * x)],
                [2 * (x * z - w0 * y), 2 * (y * z + w0 * x), 1 - 2 * (x * x + y * y)],
            ]
        )
        pos = rng.uniform(-0.2, 0.2, 3)
        com_b = rng.uniform(-0.1, 0.1, 3) * s
        if planar:
            pos[2] = com_b[2] = 0.0
        if k == 2:  # two point contacts balance gravity only with the com on their line
            u = rng.uniform(0.3, 0.7)
            com_b = (1 - u) * p[0] + u * p[1]
        m = out["mass"][t]
        out["points"][t] = p @ Rm.T + pos
        out["normals"][t] = -(n @ Rm.T)
        out["com"][t] = com_b @ Rm.T + pos
        wr = np.array([0.0, 0.0, -m * g, 0.0, 0.0, 0.0])
        if planar:
            wr[1], wr[2] = -m * g, 0.0
        if rng.uniform() < 0.5:
            wr[:3] += rng.normal(size=3) * external * m * g / np.sqrt(3)
            wr[3:] += rng.normal(size=3) * external * m * g * s / np.sqrt(3)
            if planar:
                wr[2:5] = 0.0
        out["wrench"][t] = wr
        if rng.uniform() < fmin_frac:
            out["f_min"][t] = rng.uniform(0, 0.2) * m * g
        out["shape"][t] = shape
    return out
