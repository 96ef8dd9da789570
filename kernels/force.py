"""Batched, branch-free contact-force solve (the relaxed e_j and sum |f_ij| of the energy).

Problem (DESIGN.md 2.4), per batch element, k contacts:

    minimise   sum_i ||f_i||
    subject to sum_i f_i + w_f = 0,  sum_i (p_i - c) x f_i + w_t = 0,
               f_i in C_i

with C_i = {||f_t|| <= mu_i f_n, f_n >= f_min_i} for a rolling/resting contact (exact
second-order cone truncated at f_min), the ray {lambda (n_i - mu_i s_i), lambda >= f_min_i}
for a sliding contact (slip direction s_i, kinetic friction) and {0} for a released agent.
Normals point INTO the object, forces act ON the object, the wrench is the external one.

Default method (``method="ipm"``): a fixed-iteration barrier Newton method, one damped
Newton step per iteration, infeasible start. Cold starts put every contact on its normal
at ``c0`` (10 x the load scale: from above, the iterates shrink quickly to a small optimum,
while grasps whose optimum is 10-1000 x the load are not reached from below in a fixed
budget). The barrier weight starts at ``bar0`` (``bar_warm`` when warm-started), is kept
>= 10 x the equilibrium residual while that is large, and falls by the geometric
schedule's ratio towards ``bar_end`` only after a full step (after a short step it is held:
a centring step), never below 1000 eps x the force size (what the dtype can resolve). Per
contact, in its local frame, a 3x3 (2D: 2x2) Jacobi-scaled Cholesky block; the 6 x 6
(2D: 3 x 3) Schur complement carries the ridge 1/``penalty``; near equilibrium (normalised
residual < 1e-2) the step is projected so that a full step meets the linearised
equilibrium exactly (far from it, that unweighted projection jams iterates on the cone
boundary). Steps go at most ``tau`` (default 80 %) of the way to the cone boundary. The
best iterate is kept (the feasible one of least total, else the one of least residual),
then projected once more on the equilibrium within the cones. Iterates stay strictly
inside the cones.
The code is scalar arithmetic on batch-last arrays with the static k of the call (no
padding, no batched small matrix products), so XLA vectorises it over the batch.
``planar=True`` uses the 3-row (fx, fy, tz) system with in-plane variables.

Gradients (both variants) come from implicit differentiation (``jax.custom_vjp``) of the
stationarity of the penalty-barrier objective

    Phi(y) = sum_i [||y_i|| - bar log(mu^2 c_i^2 - |t_i|^2) - bar log(c_i - f_min)]
             + penalty/2 ||G y + w||^2,

never through the unrolled loop. ``smooth=True`` makes this exact: norms smoothed by eps,
the last quarter of the iterations held at the final barrier weight max(bar_end, eps)
without the equality projection, so the returned forces are the stationary point of Phi
(the smooth total is then within ~2 k eps * scale of the optimum); its gradients with
respect to points, normals and mu match central differences (tests/test_force_relaxed.py).

Alternative (``method="admm"``): fixed-iteration over-relaxed ADMM (an equivalent
formulation of the design's
``rho*||G f + w||^2 + sum ||f_i||``: the equality is enforced by an exact affine projection
instead of a penalty, so the optimum is not biased by rho). Iterate, in each contact's
local frame (t1, t2, n), on the normalised problem (wrench scaled to unit size, torques
divided by a length scale L):

    x = P (z - u) + q            # projection onto {G f = -w} (least squares when empty)
    x = alpha x + (1 - alpha) z  # over-relaxation
    z = prox_{||.||/rho + I_C}(x + u)   # closed form: project on the cone, shrink the norm
    u = u + x - z

The reported forces are the last z: they always lie in the true cones (normal >= f_min,
sliding on their ray, released = 0). The residual is the equilibrium error of those forces,

    residual = || [sum f_i + w_f, (sum (p_i - c) x f_i + w_t) / L] ||     (newtons)

with L = RMS distance of the active contacts from the com, and

    feasible = inputs valid and residual <= tol * scale,
    scale    = || [w_f, w_t / L] || + max_i f_min_i       (newtons; e.g. m g for gravity).

The default ``tol`` is 1e-3 (a force error of 0.1 % of the weight). Invalid input
(non-finite values, a zero normal, mu < 0, f_min < 0) gives zero forces, residual = scale
and feasible = False, never NaN. Degenerate geometry (one contact, coincident contacts) is
handled by a regularised projection and simply ends infeasible when equilibrium is
impossible.

Interface [C] additions (documented deviations):
- ``init`` may be a forces array (...,k,3), a ``(forces, dual)`` pair or a previous
  ``RelaxedResult``: ADMM warm-starts much better with its dual ``u`` (``result.dual``).
- ``planar=True`` (static) keeps forces in the plane z = 0 for 2D scenes (with the 3D SOC
  the optimum is planar anyway; this makes every iterate planar).
- ``smooth=True`` (static) is the smooth variant for gradients: every norm is
  sqrt(|x|^2 + (eps*scale)^2) and ``total`` is the smoothed force sum.
- cone="pyramid" is not available in the relaxed solve (use the exact solver for LPs);
  only "soc" is accepted.
- Extra result fields: ``rel_residual`` (= residual / scale), ``scale``, ``dual``.

Layout: internally the batch is the last (fastest) axis so that every elementwise
operation vectorises on CPU; prefer passing a big leading batch over vmapping tiny calls.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax
from jax.sharding import PartitionSpec as P
from jaxdex.kernels.devices import local_mesh


class RelaxedParams(NamedTuple):
    """Tunable floats of the relaxed solve (scalars or arrays broadcast to the batch).

    rho:   ADMM penalty on the wrench-normalised problem (dimensionless).
    alpha: over-relaxation in (0, 2).
    tol:   feasibility threshold on residual / scale.
    reg:   relative Tikhonov regularisation of G G^T (projection / Newton system).
    eps:   smoothing of the norms in the smooth variant (relative to scale).
    bar0, bar_end: first and last barrier weight of a cold IPM solve (normalised units;
           the optimality gap is about 2 k bar_end * scale).
    bar_warm: first barrier weight of a warm-started IPM solve.
    penalty: IPM equilibrium penalty rho/2 ||G y + w||^2 (normalised units; the Newton
           systems carry the ridge 1/penalty; feasible residuals end near 1/penalty).
    c0:    normal force of every contact at a cold IPM start (units of scale; 10: grasps
           whose optimum is far above the load are reached from above, see module doc).
    tau:   fraction of the way to the cone boundary an IPM step may go (0.8; with fewer
           iterations a longer step pays: benchmarks/results/force.md, "fast" rows).
    """

    rho: jax.Array | float
    alpha: jax.Array | float
    tol: jax.Array | float
    reg: jax.Array | float
    eps: jax.Array | float
    bar0: jax.Array | float
    bar_end: jax.Array | float
    bar_warm: jax.Array | float
    penalty: jax.Array | float = 1e6
    c0: jax.Array | float = 10.0
    tau: jax.Array | float = 0.8


def default_params() -> RelaxedParams:
    """Defaults tuned on the accuracy study (benchmarks/force.py)."""
    return RelaxedParams(
        rho=10.0, alpha=1.6, tol=1e-3, reg=1e-10, eps=1e-4, bar0=1.0, bar_end=1e-6, bar_warm=1e-3
    )


class RelaxedResult(NamedTuple):
    """Output of ``solve_relaxed``; leading axes ``...`` are the batch axes.

    residual (...,): equilibrium residual norm of ``forces`` (newtons, torque / L).
    forces (...,k,3): world-frame forces on the object (inside the true cones).
    total (...,): sum of force magnitudes (smoothed in the smooth variant).
    feasible (...,) bool: valid input and residual <= tol * scale.
    rel_residual (...,): residual / scale.
    scale (...,): || [w_f, w_t / L] || + max f_min (newtons).
    dual (...,k,3): ADMM scaled dual in the local frames (for warm starts).
    """

    residual: jax.Array
    forces: jax.Array
    total: jax.Array
    feasible: jax.Array
    rel_residual: jax.Array
    scale: jax.Array
    dual: jax.Array


def _norm(x: jax.Array, axis: int, eps2: jax.Array | float = 0.0) -> jax.Array:
    """sqrt(sum x^2 + eps2) with a NaN-free gradient at 0 (eps2 = 0: exact norm)."""
    s = jnp.sum(x * x, axis=axis) + eps2
    pos = s > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, s, 1.0)), 0.0)


def _safe_div(a: jax.Array, b: jax.Array) -> jax.Array:
    ok = b != 0
    return jnp.where(ok, a / jnp.where(ok, b, 1.0), 0.0)


def contact_frames(normals: jax.Array) -> jax.Array:
    """Right-handed frames (..., 3, 3) with columns (t1, t2, n) for unit normals (..., 3).

    t1 = normalise(h x n) with h = e_z unless |n_z| >= 0.9 (then e_x); so in 2D
    (n_z = 0) t1 lies in the plane and t2 = +-e_z. Same rule as jaxdex.force.
    """
    n = normals
    ez = jnp.zeros_like(n).at[..., 2].set(1.0)
    ex = jnp.zeros_like(n).at[..., 0].set(1.0)
    h = jnp.where((jnp.abs(n[..., 2]) < 0.9)[..., None], ez, ex)
    t1 = jnp.cross(h, n)
    t1 = t1 / jnp.maximum(_norm(t1, -1), 1e-30)[..., None]
    t2 = jnp.cross(n, t1)
    return jnp.stack([t1, t2, n], axis=-1)


def _prox(v, mu, fmin, tau, slide, d, active, planar, eps2):
    """prox of tau*||f|| + indicator(C) at v; arrays (3, k, B) / (k, B), local frames."""
    a, b, c = v[0], v[1], v[2]
    if planar:
        b = jnp.zeros_like(b)
    r = _norm(jnp.stack([a, b]), 0, eps2)
    inside = r <= mu * c
    polar = mu * r + c <= 0
    proj = (mu * r + c) / (1.0 + mu * mu)
    pn = jnp.where(inside, c, jnp.where(polar, 0.0, proj))
    pr = jnp.where(inside, r, jnp.where(polar, 0.0, proj * mu))
    m = _norm(jnp.stack([pr, pn]), 0, eps2)
    shrink = jnp.maximum(0.0, 1.0 - _safe_div(tau, m))
    gn = shrink * pn
    gr = shrink * pr
    # f_min active: on the plane f_n = f_min, radius solves tau rr/sqrt(fmin^2+rr^2)+rr = r
    fm = jnp.maximum(fmin, 1e-30)
    rr = jnp.zeros_like(r)
    for _ in range(4):  # Newton from 0 on an increasing concave function: monotone
        q = jnp.sqrt(fm * fm + rr * rr)
        h = tau * rr / q + rr - r
        dh = tau * fm * fm / (q * q * q) + 1.0
        rr = rr - h / dh
    rr = jnp.clip(rr, 0.0, mu * fmin)
    low = gn < fmin
    fn = jnp.where(low, fmin, gn)
    fr = jnp.where(low, rr, gr)
    ua = _safe_div(a, r)
    ub = _safe_div(b, r)
    z_cone = jnp.stack([fr * ua, fr * ub, fn])
    # sliding: z = lam d, lam = max(f_min, (d.v - tau |d|) / |d|^2)
    dd = jnp.sum(d * d, axis=0)
    lam = jnp.maximum(fmin, (jnp.sum(d * v, axis=0) - tau * jnp.sqrt(dd)) / dd)
    z_slide = lam[None] * d
    z = jnp.where(slide[None], z_slide, z_cone)
    return jnp.where(active[None], z, 0.0)


def _all_finite(points, normals, mu, wrench, com, f_min, slip):
    """(...,) True where every input of a problem is finite."""
    return (
        jnp.all(jnp.isfinite(points), axis=(-1, -2))
        & jnp.all(jnp.isfinite(normals), axis=(-1, -2))
        & jnp.all(jnp.isfinite(mu), axis=-1)
        & jnp.all(jnp.isfinite(wrench), axis=-1)
        & jnp.all(jnp.isfinite(com), axis=-1)
        & jnp.all(jnp.isfinite(f_min), axis=-1)
        & jnp.all(jnp.isfinite(slip), axis=(-1, -2))
    )


def _prepare(points, normals, mu, wrench, com, f_min, slip, active, reg, planar):
    """Validate, build local frames, normalised G and the affine projection. Batch last."""
    dt = points.dtype
    finite = _all_finite(points, normals, mu, wrench, com, f_min, slip)
    clean = lambda x: jnp.where(jnp.isfinite(x), x, 0.0)  # noqa: E731
    points, normals, mu, wrench, com, f_min, slip = map(
        clean, (points, normals, mu, wrench, com, f_min, slip)
    )
    nlen = _norm(normals, -1)
    good_n = nlen > 1e-9
    valid = (
        finite
        & jnp.all(good_n | ~active, axis=-1)
        & jnp.all(mu >= 0, axis=-1)
        & jnp.all(f_min >= 0, axis=-1)
    )
    ez = jnp.zeros_like(normals).at[..., 2].set(1.0)
    n = jnp.where(good_n[..., None], normals / jnp.where(good_n, nlen, 1.0)[..., None], ez)
    if planar:
        n = n.at[..., 2].set(0.0)
        n = n / jnp.maximum(_norm(n, -1), 1e-30)[..., None]
    R = contact_frames(n)  # (B,k,3,3) columns t1,t2,n
    mu = jnp.maximum(mu, 0.0)
    f_min = jnp.where(active, jnp.maximum(f_min, 0.0), 0.0)
    # sliding direction (tangential part of slip)
    s_t = slip - jnp.sum(slip * n, -1, keepdims=True) * n
    s_len = _norm(s_t, -1)
    slide = (s_len > 1e-9) & active
    s_hat = s_t / jnp.where(slide, s_len, 1.0)[..., None]
    d_world = n - mu[..., None] * s_hat
    d_loc = jnp.einsum("bkji,bkj->bki", R, d_world)  # R^T d
    # length scale and wrench scale
    rel = points - com[:, None, :]
    act_f = active.astype(dt)
    n_act = jnp.maximum(jnp.sum(act_f, -1), 1.0)
    L = jnp.sqrt(jnp.sum(act_f * jnp.sum(rel * rel, -1), -1) / n_act)
    L = jnp.where(L > 1e-12, L, 1.0)
    w = jnp.concatenate([wrench[:, :3], wrench[:, 3:] / L[:, None]], -1)  # (B,6)
    scale = _norm(w, -1) + jnp.max(f_min, -1)
    scale = jnp.where(scale > 0, scale, 1.0)
    # G columns: local unit directions, rows (force, torque / L)
    cols_f = jnp.swapaxes(R, -1, -2)  # (B,k,3 local j,3 world)
    cols_t = jnp.cross(rel[:, :, None, :], cols_f) / L[:, None, None, None]
    G = jnp.concatenate([cols_f, cols_t], -1)  # (B,k,3,6)
    keep = active[:, :, None]
    if planar:
        keep = keep & (jnp.arange(3) != 1)[None, None, :]
    G = jnp.where(keep[..., None], G, 0.0)
    # IPM columns: ray contacts (sliding, or mu = 0) keep one column G d in slot 2
    ray = active & (slide | (mu < 1e-6))
    Gd = jnp.einsum("bkjr,bkj->bkr", G, d_loc)
    Gray = jnp.where(ray[:, :, None, None], 0.0, G)
    Gray = Gray.at[:, :, 2, :].set(jnp.where(ray[..., None], Gd, Gray[:, :, 2, :]))
    return dict(
        Gray=Gray,
        ray=ray,
        active=active,
        dlen=_norm(d_loc, -1),
        valid=valid,
        R=R,
        G=G,
        w=w,
        L=L,
        scale=scale,
        reg=reg,
        slide=slide,
        d_loc=d_loc,
        mu=mu,
        f_min=f_min,
    )


def _batch(arrays, tails):
    """Broadcast the leading axes of arrays with given trailing ranks; flatten to B."""
    lead = jnp.broadcast_shapes(
        *[a.shape[: a.ndim - t] for a, t in zip(arrays, tails, strict=True)]
    )
    out = []
    for a, t in zip(arrays, tails, strict=True):
        tail = a.shape[a.ndim - t :]
        out.append(jnp.broadcast_to(a, lead + tail).reshape((-1,) + tail))
    return lead, out


def solve_relaxed(
    points: jax.Array,
    normals: jax.Array,
    mu: jax.Array,
    wrench: jax.Array,
    com: jax.Array,
    f_min: jax.Array | float = 0.0,
    slip: jax.Array | None = None,
    active: jax.Array | None = None,
    params: RelaxedParams | None = None,
    *,
    iters: int = 30,
    cone: str = "soc",
    init: jax.Array | tuple | RelaxedResult | None = None,
    planar: bool = False,
    smooth: bool = False,
    adapt_every: int = 0,
    method: str = "ipm",
    tile: int = 0,
    devices: int = 1,
) -> RelaxedResult:
    """Relaxed contact-force solve, batched over leading axes ``...``.

    points, normals (...,k,3) world (normals into the object); mu, f_min (...,k) or
    scalars; wrench (...,6) external [force, torque about com]; com (...,3); slip (...,k,3)
    (nonzero tangential row = sliding) or None; active (...,k) bool or None (all active).
    ``iters`` fixed iterations (static). Returns RelaxedResult (see class doc).
    Recommended (IPM): iters=20 cold, 8 warm (see benchmarks/results/force.md). The IPM
    ``dual`` field is zeros (kept for the interface; ADMM stores its scaled dual there).
    ``tile`` (static): 0 solves the flattened batch B as one wide vectorised problem; a
    positive value pads B to a multiple of ``tile`` (repeating the last problem, results
    dropped) and solves chunks of ``tile`` problems one after another under ``lax.map``,
    each chunk as a vmap over sub-tiles of :data:`SUB_TILE` problems (when ``tile`` is a
    multiple of it), so each chunk's working set stays in cache: same arithmetic per
    problem, less CPU per problem (512: benchmarks/results/force.md), but one core.
    ``devices`` (static): split the batch over the first ``devices`` local devices
    (``shard_map``, padded likewise), each solving its share in the ``tile`` layout; on
    CPU, one device per core (``jaxdex.jaxsetup.use_host_devices``) gives the cores back.
    Call under jit (e.g. ``jax.jit(solve_relaxed, static_argnames=("iters", ...))``).
    """
    if tile < 0:
        raise ValueError(f"solve_relaxed: tile = {tile!r}: expected an integer >= 0")
    if not 1 <= devices <= jax.local_device_count():
        raise ValueError(f"solve_relaxed: devices = {devices!r}: expected 1 to "
                         f"{jax.local_device_count()} (the local devices)")
    if cone != "soc":
        raise ValueError(f"solve_relaxed: cone = {cone!r}: only 'soc' is supported")
    points = jnp.asarray(points)
    dt = jnp.result_type(points.dtype, jnp.float32)
    if not jnp.issubdtype(points.dtype, jnp.floating):
        dt = jnp.result_type(float)
    points = points.astype(dt)
    k = points.shape[-2]
    normals = jnp.asarray(normals, dt)
    mu = jnp.asarray(mu, dt)
    mu = mu if mu.ndim else jnp.full((k,), mu, dt)
    f_min = jnp.asarray(f_min, dt)
    f_min = f_min if f_min.ndim else jnp.full((k,), f_min, dt)
    wrench = jnp.asarray(wrench, dt)
    com = jnp.asarray(com, dt)
    slip = jnp.zeros((k, 3), dt) if slip is None else jnp.asarray(slip, dt)
    active = jnp.ones((k,), bool) if active is None else jnp.asarray(active, bool)
    p = default_params() if params is None else params

    init_f = init_u = None
    if isinstance(init, RelaxedResult):
        init_f, init_u = init.forces, init.dual
    elif isinstance(init, tuple):
        init_f, init_u = init
    elif init is not None:
        init_f = init
    arrays = [points, normals, mu, wrench, com, f_min, slip, active]
    tails = [2, 2, 1, 1, 1, 1, 2, 1]
    extra = []
    if init_f is not None:
        extra.append(jnp.asarray(init_f, dt))
    if init_u is not None:
        extra.append(jnp.asarray(init_u, dt))
    if method not in ("ipm", "admm"):
        raise ValueError(f"solve_relaxed: method = {method!r}: expected 'ipm' or 'admm'")
    ptail = [jnp.asarray(x, dt) for x in p]
    # scalar parameters of the IPM stay scalars (shared by the whole batch: no (B,) copies
    # for every elementwise use); per-problem ones are broadcast to the batch with the data
    shared = method == "ipm" and all(x.ndim == 0 for x in ptail)
    per_row = [] if shared else ptail
    lead, flat = _batch(arrays + extra + per_row, tails + [2] * len(extra) + [0] * len(per_row))
    rest = flat[8:]
    if init_f is not None:
        init_f, rest = rest[0], rest[1:]
    if init_u is not None:
        init_u, rest = rest[0], rest[1:]

    def run(problem, init_f, init_u, rest):
        """Solve flattened problems (n, ...) -> RelaxedResult with leading axis n."""
        points, normals, mu, wrench, com, f_min, slip, active = problem
        rho, alpha, tol, reg, eps, bar0, bar_end, bar_warm, penalty, c0, tau = rest
        n = (points.shape[0],)
        eps2 = (eps * eps) if smooth else jnp.zeros_like(eps)
        if method == "ipm":
            return _ipm_solve(
                (points, normals, mu, wrench, com, f_min, slip, active.astype(dt), penalty,
                 eps2, reg, 0.9 * tol, tau),
                init_f, bar0, bar_end, bar_warm, tol, eps, iters, planar, smooth, n, c0,
            )
        pre = _prepare(points, normals, mu, wrench, com, f_min, slip, active, reg, planar)
        z, u = _admm_run(pre, init_f, init_u, rho, alpha, eps2, planar, iters, adapt_every, dt)
        return _finish(pre, z, u, tol, eps, smooth, n)

    args = (tuple(flat[:8]), init_f, init_u, tuple(rest))  # rest: () when shared
    common = tuple(ptail) if shared else ()  # scalars, not split into chunks or devices
    B = flat[0].shape[0]

    def solve(args, common):
        return _in_chunks(lambda xs: run(*xs[:3], xs[3] + common), args, tile)

    if devices > 1:
        per = max(tile, 1)
        n = -(-B // (devices * per)) * devices * per
        args = jax.tree.map(lambda a: _pad_rows(a, n), args)
        mesh = local_mesh(devices, "batch")
        solve = jax.shard_map(solve, mesh=mesh, in_specs=(P("batch"), P()),
                              out_specs=P("batch"), check_vma=False)
    out = jax.tree.map(lambda a: a[:B], solve(args, common))
    return jax.tree.map(lambda a: a.reshape(lead + a.shape[1:]), out)


SUB_TILE = 64
"""Problems per vectorised sub-tile of a ``tile`` chunk (see ``solve_relaxed``)."""


def _pad_rows(a: jax.Array, n: int) -> jax.Array:
    """a (B, ...) padded to (n, ...) by repeating its last row."""
    pad = n - a.shape[0]
    return jnp.concatenate([a, jnp.repeat(a[-1:], pad, axis=0)]) if pad else a


def _in_chunks(fn, args, tile: int):
    """fn over batch-first pytree ``args`` (B, ...): chunks of ``tile`` rows one after
    another (``lax.map``), each a vmap over sub-tiles of SUB_TILE rows; tile 0: fn(args)."""
    B = jax.tree.leaves(args)[0].shape[0]
    sub = SUB_TILE if tile % SUB_TILE == 0 else tile
    if B <= tile:  # one chunk: still sub-tiled (B padded to a multiple of the sub-tile)
        tile = -(-B // sub) * sub if sub < tile else tile
    if not tile or B <= sub:
        return fn(args)
    nt = -(-B // tile)

    def chunk(xs):
        xs = jax.tree.map(lambda a: a.reshape((tile // sub, sub) + a.shape[1:]), xs)
        out = jax.vmap(fn)(xs)
        return jax.tree.map(lambda a: a.reshape((tile,) + a.shape[2:]), out)

    xs = jax.tree.map(lambda a: _pad_rows(a, nt * tile).reshape((nt, tile) + a.shape[1:]),
                      args)
    out = lax.map(chunk, xs)
    return jax.tree.map(lambda a: a.reshape((nt * tile,) + a.shape[2:])[:B], out)


def _admm_run(pre, init_f, init_u, rho, alpha, eps2, planar, iters, adapt_every, dt):
    """ADMM iterations; returns local normalised forces z and dual u, (3,k,B)."""
    scale = pre["scale"]
    B, k = pre["active"].shape
    active = pre["active"]
    dt = scale.dtype
    Gm = pre["G"].reshape(B, 3 * k, 6)  # (B, n, 6) = G^T
    GGt = jnp.einsum("bni,bnj->bij", Gm, Gm)
    tr = jnp.trace(GGt, axis1=-2, axis2=-1)
    GGt = GGt + (pre["reg"] * tr / 6.0 + 1e-30)[:, None, None] * jnp.eye(6, dtype=dt)
    M = jnp.linalg.inv(GGt)
    GM = jnp.einsum("bni,bij->bnj", Gm, M)
    P = jnp.eye(3 * k, dtype=dt) - jnp.einsum("bnj,bmj->bnm", GM, Gm)
    q = -jnp.einsum("bnj,bj->bn", GM, pre["w"] / scale[:, None])
    # batch-last copies for the iteration
    Pt = jnp.moveaxis(P, 0, -1)  # (n,n,B)
    qt = q.T  # (n,B)
    mu_t = pre["mu"].T  # (k,B)
    fmin_t = (pre["f_min"] / scale[:, None]).T
    slide_t = pre["slide"].T
    d_t = jnp.moveaxis(pre["d_loc"], (0, 2), (2, 0))  # (3,k,B)
    act_t = active.T
    tau = 1.0 / rho  # (B,)
    if init_f is not None:
        zl = jnp.einsum("bkji,bkj->bki", pre["R"], init_f) / scale[:, None, None]
        z0 = jnp.moveaxis(zl, (0, 2), (2, 0))
    else:
        z0 = jnp.zeros((3, k, B), dt)
    u0 = jnp.zeros((3, k, B), dt) if init_u is None else jnp.moveaxis(init_u, (0, 2), (2, 0))
    z0 = jnp.where(jnp.isfinite(z0), z0, 0.0)
    u0 = jnp.where(jnp.isfinite(u0), u0, 0.0)

    def body(carry, _):
        z, u, tau = carry
        y = jnp.swapaxes(z - u, 0, 1).reshape(3 * k, B)  # contact-major like P
        x = jnp.sum(Pt * y[None], axis=1) + qt
        x = jnp.swapaxes(x.reshape(k, 3, B), 0, 1)
        x = alpha * x + (1.0 - alpha) * z
        z_new = _prox(x + u, mu_t, fmin_t, tau, slide_t, d_t, act_t, planar, eps2)
        u_new = u + x - z_new
        return (z_new, u_new, tau), (x, z)

    def chunk(carry, _):
        (z, u, tau), (x, zp) = lax.scan(body, carry, None, length=every)
        # residual balancing (rho = 1 / tau): primal |x - z| vs dual rho |z - z_prev|
        x, zp = x[-1], zp[-1]
        rp = _norm((x - z).reshape(-1, B), 0) / jnp.maximum(
            jnp.maximum(_norm(x.reshape(-1, B), 0), _norm(z.reshape(-1, B), 0)), 1e-12
        )
        rd = _norm((z - zp).reshape(-1, B), 0) / jnp.maximum(_norm(u.reshape(-1, B), 0), 1e-12)
        ratio = jnp.clip(jnp.sqrt(_safe_div(rp, jnp.maximum(rd, 1e-12))), 0.2, 5.0)
        ratio = jnp.where(rp > 0, ratio, 1.0)
        ratio = lax.stop_gradient(ratio)
        return (z, u / ratio, tau / ratio), None

    every = max(1, min(iters, int(adapt_every))) if adapt_every else iters
    n_chunks, tail = divmod(iters, every)
    carry = (z0, u0, tau)
    if adapt_every and n_chunks > 1:
        carry, _ = lax.scan(chunk, carry, None, length=n_chunks - 1)
        tail += every
    elif n_chunks:
        tail += n_chunks * every
    (z, u, tau), _ = lax.scan(body, carry, None, length=tail)
    return z, u


def _finish(pre, z, u, tol, eps, smooth, lead):
    """Back to world forces, residual, totals; reshape to the batch shape."""
    scale = pre["scale"]
    zl = jnp.moveaxis(z, (0, 2), (2, 0)) * scale[:, None, None]  # (B,k,3) local, newtons
    forces = jnp.einsum("bkij,bkj->bki", pre["R"], zl)
    valid = pre["valid"]
    forces = jnp.where(valid[:, None, None], forces, 0.0)
    r = jnp.einsum("bkjr,bkj->br", pre["G"], zl) + pre["w"]
    e2 = (eps * scale) ** 2 if smooth else 0.0
    residual = _norm(r, -1, e2)
    residual = jnp.where(valid, residual, scale)
    if smooth:
        total = jnp.sum(_norm(forces, -1, e2) - jnp.sqrt(e2)[:, None], -1)
    else:
        total = jnp.sum(_norm(forces, -1), -1)
    rel = residual / scale
    feasible = valid & (rel <= tol)
    dual = jnp.moveaxis(u, (0, 2), (2, 0))
    dual = jnp.where(valid[:, None, None], dual, 0.0)
    out = RelaxedResult(residual, forces, total, feasible, rel, scale, dual)
    return jax.tree.map(lambda a: a.reshape(lead + a.shape[1:]), out)


solve_relaxed_jit = jax.jit(
    solve_relaxed,
    static_argnames=("iters", "cone", "planar", "smooth", "adapt_every", "method", "tile",
                     "devices"),
)


# ---------------------------------------------------------------------------------------
# Default method: penalty-barrier Newton, written as scalar code on batch-last arrays.
#
# Every quantity of one contact is a (k, B) array and every wrench row a (B,) array, so
# the whole iteration is elementwise arithmetic that XLA fuses into a few vectorised
# loops (no batched small-matrix dots, no padding: the static k of the call is used).

_KAPPA = 10.0  # barrier kept >= kappa * residual while the residual is large
_ADAPT = True  # barrier lowered by the schedule's ratio after full steps, held after short
_ADAPT_POW = 2.0  # next bar = bar * (ratio + (1 - ratio) * (1 - alpha)^pow)
_CORR_TH = 1e-2  # equality correction only where the normalised residual is below this
_POLISH = 1  # final projections on the equilibrium (kept inside the cones)
_BEST = True  # return the best iterate (feasible by objective, else by residual)
_FLOOR_K = 1000.0  # barrier floor _FLOOR_K * eps * sum(normal forces): resolvable gap
_GREG = 3e3  # G G^T ridge floor in units of eps (float32: ~sqrt(eps))


class _Cfg(NamedTuple):
    """Static configuration of the barrier Newton solve."""

    planar: bool
    smooth: bool


def _setup(points, normals, mu, wrench, com, f_min, slip, active, planar):
    """Validated, normalised problem data, batch last.

    Inputs batch-first: points/normals/slip (B,k,3), mu/f_min/active (B,k) (active as
    0/1 floats), wrench (B,6), com (B,3). Returns a dict: G (nv,m,k,B) columns of the
    normalised equilibrium map (rows: force, torque / L; planar: fx, fy, tz / L) for the
    local variables (t1, [t2], n) (ray contacts: one column G d in the last slot),
    w (m,B) normalised wrench, per contact (k,B): mu, fm (normalised), dlen, masks
    roll / ray / act; frames t1, t2, n and d_loc (3,k,B); rel (3,k,B); scale, L, valid (B,).
    """
    dt = points.dtype
    act = active > 0.5
    finite = _all_finite(points, normals, mu, wrench, com, f_min, slip)

    def clean(x):
        return jnp.where(jnp.isfinite(x), x, 0.0)

    P = jnp.transpose(clean(points), (2, 1, 0))  # (3,k,B)
    n = jnp.transpose(clean(normals), (2, 1, 0))
    S = jnp.transpose(clean(slip), (2, 1, 0))
    mu = clean(mu).T  # (k,B)
    fmin = clean(f_min).T
    act = act.T
    w = clean(wrench).T  # (6,B)
    c = clean(com).T  # (3,B)
    if planar:
        n = n.at[2].set(0.0)
        S = S.at[2].set(0.0)
    nlen = _norm(n, 0)
    good_n = nlen > 1e-9
    valid = (
        finite
        & jnp.all(good_n | ~act, axis=0)
        & jnp.all(mu >= 0, axis=0)
        & jnp.all(fmin >= 0, axis=0)
    )
    ez = jnp.zeros_like(n).at[2].set(1.0)
    n = jnp.where(good_n[None], n / jnp.where(good_n, nlen, 1.0)[None], ez)
    # frames (same rule as contact_frames): t1 = normalise(h x n)
    use_z = jnp.abs(n[2]) < 0.9
    zero = jnp.zeros_like(n[0])
    hx = jnp.where(use_z, -n[1], zero)
    hy = jnp.where(use_z, n[0], -n[2])
    hz = jnp.where(use_z, zero, n[1])
    hl = jnp.maximum(jnp.sqrt(hx * hx + hy * hy + hz * hz), 1e-30)
    t1 = jnp.stack([hx / hl, hy / hl, hz / hl])
    t2 = jnp.stack(
        [
            n[1] * t1[2] - n[2] * t1[1],
            n[2] * t1[0] - n[0] * t1[2],
            n[0] * t1[1] - n[1] * t1[0],
        ]
    )
    mu = jnp.maximum(mu, 0.0)
    fm = jnp.where(act, jnp.maximum(fmin, 0.0), 0.0)
    # sliding direction (tangential part of slip) and the ray direction d = n - mu s
    s_t = S - jnp.sum(S * n, 0)[None] * n
    s_len = _norm(s_t, 0)
    slide = (s_len > 1e-9) & act
    s_hat = s_t / jnp.where(slide, s_len, 1.0)[None]
    s_hat = jnp.where(slide[None], s_hat, 0.0)
    d_loc = jnp.stack(
        [-mu * jnp.sum(s_hat * t1, 0), -mu * jnp.sum(s_hat * t2, 0), jnp.ones_like(mu)]
    )
    ray = act & (slide | (mu < 1e-6))
    roll = act & ~ray
    # length and wrench scales
    rel = P - c[:, None, :]
    a_f = act.astype(dt)
    n_act = jnp.maximum(jnp.sum(a_f, 0), 1.0)
    L = jnp.sqrt(jnp.sum(a_f * jnp.sum(rel * rel, 0), 0) / n_act)
    L = jnp.where(L > 1e-12, L, 1.0)
    wl = jnp.concatenate([w[:3], w[3:] / L[None]], 0)
    scale = _norm(wl, 0) + jnp.max(fm, 0)
    scale = jnp.where(scale > 0, scale, 1.0)

    def cross(a, b):
        return jnp.stack(
            [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
        )

    axes = (t1, t2, n)
    cols = [jnp.concatenate([e, cross(rel, e) / L[None, None]], 0) for e in axes]  # (6,k,B)
    if planar:  # static row selection (fx, fy, tz)
        cols = [jnp.concatenate([col[:2], col[5:]], 0) for col in cols]
    g_ray = sum(d_loc[j][None] * cols[j] for j in range(3))
    slots = [0, 2] if planar else [0, 1, 2]
    G = []
    for v, j in enumerate(slots):
        col = cols[j]
        if v == len(slots) - 1:
            col = jnp.where(ray[None], g_ray, col)
        else:
            col = jnp.where(ray[None], 0.0, col)
        G.append(jnp.where(act[None], col, 0.0))
    return dict(
        G=jnp.stack(G),
        w=(jnp.concatenate([wl[:2], wl[5:]], 0) if planar else wl) / scale[None],
        mu=mu,
        fm=fm / scale[None],
        dlen=_norm(d_loc, 0),
        roll=roll,
        ray=ray,
        act=act,
        t1=t1,
        t2=t2,
        n=n,
        d_loc=d_loc,
        rel=rel,
        wraw=w,
        scale=scale,
        L=L,
        valid=valid,
    )


def _chol_l(S: list, floor: list) -> tuple[list, list]:
    """Unrolled Cholesky of a small SPD matrix (nested lists); returns factor, 1/diag."""
    n = len(S)
    Lm = [[None] * n for _ in range(n)]
    inv = [None] * n
    for i in range(n):
        for j in range(i + 1):
            acc = S[i][j]
            for m in range(j):
                acc = acc - Lm[i][m] * Lm[j][m]
            if i == j:
                d = jnp.sqrt(jnp.maximum(acc, floor[i]))
                Lm[i][i] = d
                inv[i] = 1.0 / d
            else:
                Lm[i][j] = acc * inv[j]
    return Lm, inv


def _fwd_sub(Lm: list, inv: list, b: list) -> list:
    """Solve L x = b."""
    x = []
    for i in range(len(b)):
        acc = b[i]
        for m in range(i):
            acc = acc - Lm[i][m] * x[m]
        x.append(acc * inv[i])
    return x


def _bwd_sub(Lm: list, inv: list, b: list) -> list:
    """Solve L^T x = b."""
    n = len(b)
    x = [None] * n
    for i in reversed(range(n)):
        acc = b[i]
        for m in range(i + 1, n):
            acc = acc - Lm[m][i] * x[m]
        x[i] = acc * inv[i]
    return x


def _resid(G, w, Y):
    """Normalised equilibrium residual (m,B) of the local variables Y [(k,B)]."""
    nv = G.shape[0]
    return w + _ksum(sum(G[v] * Y[v] for v in range(nv)))


def _pull(pre, Y, margin):
    """Scale tangential parts so that |t| <= margin * mu * c on rolling contacts."""
    T, c = Y[:-1], Y[-1]
    tl2 = sum(t * t for t in T)
    lim = margin * pre["mu"] * c
    over = pre["roll"] & (tl2 > lim * lim)
    pull = jnp.where(over, lim / jnp.sqrt(jnp.where(over, tl2, 1.0)), 1.0)
    return [t * pull for t in T] + [c]


def _ksum(x):
    """Sum over the contact axis (-2) as unrolled adds (no reduction loop)."""
    return functools.reduce(jnp.add, [x[..., i, :] for i in range(x.shape[-2])])


def _msum(x):
    """Sum over the leading axis as unrolled adds."""
    return functools.reduce(jnp.add, [x[i] for i in range(x.shape[0])])


def _kmin(x):
    """Minimum over the leading axis, as one reduction (B,).

    Not unrolled like _ksum: XLA CPU fused an unrolled chain of minima (the step length
    of _max_step) into every (nv,k,B) consumer of its broadcast and recomputed it per
    element; a reduction is materialised once.
    """
    return jnp.min(x, axis=0)


def _kmax(x):
    """Maximum over the leading axis, as one reduction (B,) (see _kmin)."""
    return jnp.max(x, axis=0)


def _max_step(pre, T, c, dy, q, s):
    """Largest t (B,) keeping q = mu^2 c^2 - |T|^2 > 0 (rolling) and s = c - f_min > 0."""
    mu2, roll, act = pre["mu"] ** 2, pre["roll"], pre["act"]
    dT, dc = dy[:-1], dy[-1]
    A = mu2 * dc * dc - sum(t * t for t in dT)
    Bq = 2.0 * (mu2 * c * dc - sum(t * dt_ for t, dt_ in zip(T, dT, strict=True)))
    C = q
    disc = Bq * Bq - 4.0 * A * C
    sq = jnp.sqrt(jnp.maximum(disc, 0.0))
    qq = -0.5 * (Bq + jnp.where(Bq >= 0, sq, -sq))
    big = jnp.full_like(A, 1e30)
    r1 = _safe_div(qq, A)
    r2 = _safe_div(C, qq)
    pos1 = jnp.where((r1 > 0) & (disc >= 0), r1, big)
    pos2 = jnp.where((r2 > 0) & (disc >= 0), r2, big)
    lin = jnp.where(Bq < 0, C / jnp.where(Bq < 0, -Bq, 1.0), big)
    t_q = jnp.where(A == 0, lin, jnp.minimum(pos1, pos2))
    t_q = jnp.where(roll, t_q, big)
    t_s = jnp.where(act & (dc < 0), s / jnp.where(dc < 0, -dc, 1.0), big)
    return _kmin(jnp.minimum(t_q, t_s))


def _newton(pre, y0, bars, cpl, rho, eps2, reg, tau, correct=True, adapt=False, tol=None):
    """Penalty-barrier Newton iterations from y0 (nv,k,B); bars (T,B) or (T,), cpl (T,) 0/1;
    tau: fraction of the way to the cone boundary a step may go (RelaxedParams.tau).

    Minimises, per problem, sum_i [||y_i|| - bar log(mu^2 c^2 - |t|^2) - bar log(c - f_min)]
    + rho/2 ||G y + w||^2 (ray contacts: lam |d| - bar log(lam - f_min)), one damped Newton
    step per barrier weight; the Newton system is solved through the per-contact blocks
    and the m x m Schur complement (ridge 1/rho). cpl = 1 keeps the barrier weight at
    least kappa * residual (central path while infeasible).
    """
    G, w = pre["G"], pre["w"]
    nv, m = G.shape[0], G.shape[1]
    mu, fm, dlen = pre["mu"], pre["fm"], pre["dlen"]
    roll, ray, act = pre["roll"], pre["ray"], pre["act"]
    dt = mu.dtype
    eps = jnp.finfo(dt).eps
    tiny = jnp.finfo(dt).tiny
    margin = 1.0 - 1000.0 * eps
    mu2 = mu * mu
    ridge = 1.0 / rho
    one = jnp.ones_like(mu)
    # G G^T (regularised, factored once) for the exact linearised-equilibrium correction
    GG = [[None] * m for _ in range(m)]  # lower triangle entry by entry (B,)
    for i in range(m):
        for j in range(i + 1):
            GG[i][j] = GG[j][i] = _ksum(sum(G[v][i] * G[v][j] for v in range(nv)))
    tr = sum(GG[i][i] for i in range(m))
    dreg = (jnp.maximum(reg, _GREG * eps) * tr / m + tiny)
    for i in range(m):
        GG[i][i] = GG[i][i] + dreg
    Lg, ig = _chol_l(GG, [10.0 * eps * GG[i][i] + tiny for i in range(m)])

    keep_best = adapt and tol is not None
    bar_floor = bars[-1]
    ratios = jnp.concatenate([bars[1:] / bars[:-1], bars[-1:] / bars[-1:]], 0)

    def score(Y, rn):
        """Lower is better: feasible iterates by objective, others by residual."""
        obj = _ksum(jnp.sqrt(sum(x * x for x in Y)))
        return jnp.where(rn <= tol, obj, 1e20 * (1.0 + rn))

    def body(carry, xs):
        y, barc, yb, sb = carry
        bar_s, ratio, c_on = xs
        bar = barc if adapt else bar_s
        Y = _pull(pre, [y[v] for v in range(nv)], margin)
        T, c = Y[:-1], Y[-1]
        r = _resid(G, w, Y)
        rn = jnp.sqrt(_msum(r * r))
        if keep_best:  # the best iterate so far (an iterate once feasible stays found)
            sc = score(Y, rn)
            better = sc < sb
            yb = jnp.where(better, jnp.stack(Y), yb)
            sb = jnp.where(better, sc, sb)
        bar = jnp.where(c_on > 0, jnp.maximum(bar, _KAPPA * rn), bar)
        # per-contact gradient and Hessian
        tl2 = sum(t * t for t in T)
        nrm = jnp.sqrt(tl2 + c * c + eps2 + tiny)
        inv_n = 1.0 / nrm
        u = [x * inv_n for x in Y]
        q = jnp.where(roll, mu2 * c * c - tl2, 1.0)
        s = jnp.where(act, c - fm, 1.0)
        bq = bar / q
        bs = bar / s
        dq = [-2.0 * t for t in T] + [2.0 * mu2 * c]
        d2q = [-2.0] * (nv - 1) + [2.0 * mu2]
        g, H = [], [[None] * nv for _ in range(nv)]
        for a in range(nv):
            ga = u[a] - bq * dq[a]
            if a == nv - 1:
                ga = ga - bs
                ga = jnp.where(roll, ga, jnp.where(ray, dlen - bs, 0.0))
            else:
                ga = jnp.where(roll, ga, 0.0)
            g.append(ga)
            for b in range(a + 1):
                h = -u[a] * u[b] * inv_n + bq * dq[a] * dq[b] / q
                if a == b:
                    h = h + inv_n - bq * d2q[a]
                if a == b == nv - 1:
                    h = h + bs / s
                    h = jnp.where(roll, h, jnp.where(ray, bs / s, one))
                elif a == b:
                    h = jnp.where(roll, h, one)
                else:
                    h = jnp.where(roll, h, 0.0)
                H[a][b] = H[b][a] = h
        # Jacobi-scaled Cholesky of each block: H = D^-1 Lc Lc^T D^-1
        D = [jax.lax.rsqrt(jnp.maximum(H[a][a], tiny)) for a in range(nv)]
        Hs = [[H[a][b] * D[a] * D[b] for b in range(nv)] for a in range(nv)]
        Lc, ic = _chol_l(Hs, [10.0 * eps] * nv)
        # W rows: Lc^-1 D G^T (one list of nv (k,B) arrays per wrench row); h = Lc^-1 D g
        W = _fwd_sub(Lc, ic, [D[v] * G[v] for v in range(nv)])  # nv x (m,k,B)
        hv = _fwd_sub(Lc, ic, [D[v] * g[v] for v in range(nv)])
        # Schur complement, lower triangle entry by entry (no (m,m,k,B) intermediate)
        Sm = [[None] * m for _ in range(m)]
        for i in range(m):
            for j in range(i + 1):
                sij = _ksum(sum(W[v][i] * W[v][j] for v in range(nv)))
                Sm[i][j] = Sm[j][i] = sij + ridge if i == j else sij
        e = r - _ksum(sum(W[v] * hv[v] for v in range(nv)))
        Ls, il = _chol_l(Sm, [10.0 * eps * Sm[i][i] + tiny for i in range(m)])
        nu = jnp.stack(_bwd_sub(Ls, il, _fwd_sub(Ls, il, list(e))))
        z = [hv[v] + _msum(W[v] * nu[:, None]) for v in range(nv)]
        x = _bwd_sub(Lc, ic, z)
        dy = [jnp.where(act, -D[v] * x[v], 0.0) for v in range(nv)]
        if correct:  # dy -= G^T (G G^T)^-1 (G dy + r): a full step then meets G y = -w
            ec = _resid(G, r, dy)
            cr = jnp.stack(_bwd_sub(Lg, ig, _fwd_sub(Lg, ig, list(ec))))
            cm = rn <= _CORR_TH  # only near equilibrium (else it jams the step on a cone)
            dy = [jnp.where(cm, dy[v] - _msum(G[v] * cr[:, None]), dy[v]) for v in range(nv)]
        tmax = _max_step(pre, T, c, dy, q, s)  # (B,)
        ynorm = _kmax(jnp.stack([jnp.abs(v) for v in Y]).reshape(-1, mu.shape[-1]))
        dnorm = _kmax(jnp.stack([jnp.abs(v) for v in dy]).reshape(-1, mu.shape[-1]))
        tgrow = jnp.where(dnorm > 0, 10.0 * (1.0 + ynorm) / jnp.maximum(dnorm, tiny), 1.0)
        alpha = jnp.minimum(jnp.minimum(1.0, tau * tmax), tgrow)
        y_new = jnp.stack([Y[v] + alpha * dy[v] for v in range(nv)])
        ok = functools.reduce(jnp.logical_and, list(jnp.isfinite(y_new).reshape(-1, mu.shape[-1])))
        y_new = jnp.where(ok, y_new, jnp.stack(Y))
        # hold the barrier weight after a short step (centering), lower it after a full one
        slow = (1.0 - jnp.where(ok, alpha, 0.0)) ** _ADAPT_POW
        size = _ksum(jnp.abs(y_new[-1]))  # sum of normal components (B,)
        floor = bar_floor + _FLOOR_K * eps * size  # resolvable distance to the cone boundary
        barc = jnp.maximum(bar * (ratio + (1.0 - ratio) * slow), floor)
        return (y_new, barc, yb, sb), None

    b0 = jnp.broadcast_to(bars[0], mu.shape[-1:])  # (B,) carry also for scalar bars (T,)
    s0 = jnp.full_like(b0, jnp.inf)
    (y, _, yb, sb), _ = lax.scan(body, (y0, b0, y0, s0), (bars, ratios, cpl))
    Y = _pull(pre, [y[v] for v in range(nv)], margin)
    if keep_best:
        r = _resid(G, w, Y)
        better = sb < score(Y, jnp.sqrt(_msum(r * r)))
        Y = [jnp.where(better, yb[v], Y[v]) for v in range(nv)]
    if correct and _POLISH:  # final exact projection on G y = -w, kept inside the cones
        for _ in range(_POLISH):
            T, c = Y[:-1], Y[-1]
            r = _resid(G, w, Y)
            cr = jnp.stack(_bwd_sub(Lg, ig, _fwd_sub(Lg, ig, list(r))))
            dy = [jnp.where(act, -_msum(G[v] * cr[:, None]), 0.0) for v in range(nv)]
            q = jnp.where(roll, mu2 * c * c - sum(t * t for t in T), 1.0)
            s = jnp.where(act, c - fm, 1.0)
            alpha = jnp.minimum(1.0, tau * _max_step(pre, T, c, dy, q, s))
            Y = _pull(pre, [Y[v] + alpha * dy[v] for v in range(nv)], margin)
    Y[-1] = jnp.where(act, jnp.maximum(Y[-1], fm), 0.0)
    return jnp.stack(Y)


def _phi(cfg, y, theta, bar):
    """Penalty-barrier objective per problem (B,) at local variables y (nv,k,B).

    Unused variable slots (released contacts, tangents of ray contacts) get 0.5 y^2 so
    that the Hessian is regular; they are zero at the solution.
    """
    pre = _setup(*theta[:8], cfg.planar)
    rho, eps2 = theta[8], theta[9]
    nv = y.shape[0]
    Y = [y[v] for v in range(nv)]
    T, c = Y[:-1], Y[-1]
    r = _resid(pre["G"], pre["w"], Y)
    roll, ray, act = pre["roll"], pre["ray"], pre["act"]
    tl2 = sum(t * t for t in T)
    q = jnp.where(roll, pre["mu"] ** 2 * c * c - tl2, 1.0)
    s = jnp.where(act, c - pre["fm"], 1.0)
    lq = jnp.log(jnp.where(q > 0, q, 1.0))
    ls = jnp.log(jnp.where(s > 0, s, 1.0))
    f_roll = _norm(jnp.stack(Y), 0, eps2) - bar * (lq + ls)
    f_ray = c * pre["dlen"] - bar * ls + 0.5 * tl2
    f_off = 0.5 * (tl2 + c * c)
    per = jnp.where(roll, f_roll, jnp.where(ray, f_ray, f_off))
    return jnp.sum(per, 0) + 0.5 * rho * sum(x * x for x in r)


@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def _ystar(cfg, theta, y0, bars, cpl):
    """Local normalised solution y (nv,k,B); gradients by implicit differentiation."""
    return _ystar_fwd(cfg, theta, y0, bars, cpl)[0]


def _ystar_fwd(cfg, theta, y0, bars, cpl):
    pre = _setup(*theta[:8], cfg.planar)
    y = _newton(pre, y0, bars, cpl, theta[8], theta[9], theta[10], theta[12], not cfg.smooth,
                _ADAPT and not cfg.smooth, theta[11] if _BEST else None)
    r = _resid(pre["G"], pre["w"], [y[v] for v in range(y.shape[0])])
    rn = jnp.sqrt(sum(x * x for x in r))
    bar = jnp.where(cpl[-1] > 0, jnp.maximum(bars[-1], _KAPPA * rn), bars[-1])
    return y, (theta, y, bar, bars, cpl)


def _ystar_bwd(cfg, res, ybar):
    theta, y, bar, bars, cpl = res
    nv, k, B = y.shape
    n = nv * k

    def grad_y(yy, th):
        return jax.grad(lambda v: jnp.sum(_phi(cfg, v, th, bar)))(yy)

    basis = jnp.broadcast_to(jnp.eye(n, dtype=y.dtype).reshape(n, nv, k, 1), (n, nv, k, B))
    cols = jax.vmap(lambda e: jax.jvp(lambda v: grad_y(v, theta), (y,), (e,))[1])(basis)
    Hm = jnp.transpose(cols.reshape(n, n, B), (2, 1, 0))  # (B, n, n)
    a = jnp.linalg.solve(Hm, ybar.reshape(n, B).T[..., None])[..., 0]  # (B, n)
    a = a.T.reshape(nv, k, B)
    _, vjp = jax.vjp(lambda th: grad_y(y, th), theta)
    (tbar,) = vjp(-a)
    return tbar, jnp.zeros_like(y), jnp.zeros_like(bars), jnp.zeros_like(cpl)



_ystar.defvjp(_ystar_fwd, _ystar_bwd)


def _ipm_solve(theta, init_f, bar0, bar_end, bar_warm, tol, eps, iters, planar, smooth, lead,
               c0=1.0):
    """Barrier Newton solve of flattened problems (batch-first theta); RelaxedResult."""
    cfg = _Cfg(bool(planar), bool(smooth))
    dt = theta[0].dtype
    pre = _setup(*theta[:8], cfg.planar)
    pre0 = jax.lax.stop_gradient(pre)
    nv = pre0["G"].shape[0]
    act, fm, scale = pre0["act"], pre0["fm"], pre0["scale"]
    if init_f is None:
        y0 = [jnp.zeros_like(fm)] * (nv - 1) + [fm + c0]
        start = bar0
    else:
        f = jnp.transpose(jax.lax.stop_gradient(init_f), (2, 1, 0)) / scale[None, None]
        f = jnp.where(jnp.isfinite(f), f, 0.0)
        axes = [pre0["t1"], pre0["n"]] if cfg.planar else [pre0["t1"], pre0["t2"], pre0["n"]]
        yl = [jnp.sum(f * e, 0) for e in axes]
        delta = 1e-2 * (1.0 + jnp.sqrt(sum(x * x for x in yl)))
        cn = jnp.maximum(yl[-1], fm) + delta
        tl = jnp.sqrt(sum(x * x for x in yl[:-1]))
        shrink = jnp.where(tl > 0, jnp.minimum(1.0, _safe_div(0.9 * pre0["mu"] * cn, tl)), 0.0)
        shrink = jnp.where(pre0["ray"], 0.0, shrink)
        y0 = [x * shrink for x in yl[:-1]] + [cn]
        start = bar_warm
    y0 = jnp.stack([jnp.where(act, x, 0.0) for x in y0])
    hold = max(1, iters // 4) if smooth else 0
    n_s = iters - hold
    frac = jnp.linspace(0.0, 1.0, n_s, dtype=dt) if n_s > 1 else jnp.ones((n_s,), dt)
    frac = jnp.concatenate([frac, jnp.ones((hold,), dt)])
    if smooth:  # the smooth variant stops at a barrier weight >= eps (well-conditioned)
        bar_end = jnp.maximum(bar_end, eps)
    # (T,B); (T,) when the parameters are scalars (shared by the batch)
    bars = start * (bar_end / start) ** frac.reshape((-1,) + (1,) * jnp.ndim(start))
    cpl = (jnp.arange(iters) < n_s).astype(dt)
    # barrier: y materialised before the world-frame conversion. Without it, XLA CPU
    # (jaxlib 0.10.2) fused the final projection into the conversion and, in the tiled
    # layout with traced parameters, returned a tangential force off by the factor |t|
    # (one problem of the 10,000-problem study with seeds 1000 + 10k + dim: outside the
    # cone, residual 0.24; the materialised y was inside the cone).
    y = lax.optimization_barrier(_ystar(cfg, theta, y0, bars, cpl))
    # local forces (3 components, newtons) -> world
    if cfg.planar:
        fl = [y[0], jnp.zeros_like(y[0]), y[1]]
    else:
        fl = [y[0], y[1], y[2]]
    lam = fl[2]
    fl = [jnp.where(pre["ray"], lam * pre["d_loc"][j], fl[j]) for j in range(3)]
    sc = pre["scale"]
    F = (fl[0][None] * pre["t1"] + fl[1][None] * pre["t2"] + fl[2][None] * pre["n"]) * sc
    valid = pre["valid"]
    F = jnp.where(valid[None, None] & pre["act"][None], F, 0.0)  # (3,k,B)
    rel = pre["rel"]
    tq = jnp.stack(
        [
            rel[1] * F[2] - rel[2] * F[1],
            rel[2] * F[0] - rel[0] * F[2],
            rel[0] * F[1] - rel[1] * F[0],
        ]
    )
    w = pre["wraw"]
    res_v = jnp.concatenate([jnp.sum(F, 1) + w[:3], (jnp.sum(tq, 1) + w[3:]) / pre["L"][None]])
    e2 = (eps * sc) ** 2 if smooth else jnp.zeros_like(sc)
    residual = jnp.where(valid, _norm(res_v, 0, e2), sc)
    if smooth:
        total = jnp.sum(_norm(F, 0, e2[None]) - jnp.sqrt(e2)[None], 0)
    else:
        total = jnp.sum(_norm(F, 0), 0)
    rel_r = residual / sc
    feasible = valid & (rel_r <= tol)
    forces = jnp.transpose(F, (2, 1, 0))
    out = RelaxedResult(
        residual, forces, total, feasible, rel_r, sc, jnp.zeros_like(forces)
    )
    return jax.tree.map(lambda a: a.reshape(lead + a.shape[1:]), out)
