"""MSRS jerk-limited time scaling along a joint-space path (pure JAX kernels).

Minimum-time Spline-based Reduced State space (MSRS), thesis group 3: the joints follow a
geometric path q(lambda) and the time law lambda(t) is a list of *splines*, each made of
constant-jerk pieces. Notation: P cells (the pieces of the path polynomial, see
jaxdex.paths.PPath), d joints, G = REFINE P spline slots
(``slots``), N = 7 G time pieces.

Joint velocity qd = q' ld, qdd = q' ldd + q'' ld^2, qddd = q' lddd + 3 q'' ld ldd +
q''' ld^3. On a set of cells with derivative bounds m1, m2, m3 (d,) of |q'|, |q''|,
|q'''|, a law with ld <= U, |ldd| <= A, |lddd| <= J meets every joint limit when, per
joint k,

    m1 U <= vmax,   m1 A + m2 U^2 <= amax,   m1 J + 3 m2 U A + m3 U^3 <= jmax.

Method (branch-free, fixed iteration counts, vmappable over paths of equal P):

1. Cell bounds. m1, m2, m3 per cell are *rigorous* upper bounds: the cubic part is exact
   (the vertex of the quadratic q' is sampled, q'' is linear, q''' constant); pieces of
   degree 4-5 (blends) add the Lipschitz margin (spacing / 2) * bound of the next
   derivative to their sampled maxima. So no sampled verification is needed.
2. Speed-dependent limits (``speed_limits``): the cap Vcap (the largest speed with
   ldd = lddd = 0 feasible, full budgets, as on a cruise), and at a speed bound U the
   path acceleration / jerk limits, separately for accelerating (ldd >= 0) and
   decelerating (ldd <= 0) motion, using the signs of q' and q'' on the cell (a joint
   whose curvature term q'' ld^2 has the opposite sign of q' ldd leaves more room).
   Limits at U hold at every lower speed. On a straight segment (zero q'' and q''')
   they are exactly the 1-D effective limits min_k(limit_k / |dq_k|).
3. Original MSRS. Node caps = ``node`` * min(Vcap of the two cells) (0 at ``stops``);
   node speeds w (P+1,) from a forward pass (accelerating limits) and a backward pass
   (decelerating limits) (lax.scan) with the closed-form reach of a zero-to-zero
   acceleration S-curve; the limits of a cell are taken at 12 speed levels (``LEVELS``,
   fractions of its larger node cap; 8 levels saved ~25 % of the pass time, not
   measurable in the whole kernel under load, for 0.15 % longer durations) and a step
   reaches the best min(level, reach with the limits at that level), so a slow cell is
   not held to the limits at its cap. Each cell gets one
   spline w_i -> peak -> w_{i+1}, the peak as high as fits the cell with the limits
   taken at the peak itself (``best_peak``, bisection); the lowest peak also tries the
   limits of the pass levels (limits at a lower speed need not have a larger jerk bound,
   so without this a spline could overshoot its cell). Every spline starts and ends with
   zero path acceleration.
4. Improved MSRS (Vass). The cells are split in REFINE equal parts (``refine``: tighter
   cell bounds, so higher caps, at the price of more nodes, which only pays because the
   splines below cross nodes with non-zero path acceleration). Per-cell limit tables at
   TABLE speeds (``speed_table``). ``chunk_speeds``: node speed passes whose steps span
   1..MERGE cells with one zero-to-zero acceleration S-curve, so the path acceleration
   is non-zero at the nodes it crosses; its (A, J) is a trial from the tables (the
   smallest of the chunk's cells at a level, ``_trials``), accepted when every cell
   keeps its own limits at the speeds it actually sees (closed-form position at which
   the S-curve passes a speed, ``scurve_pos``; ``_admits``). ``_chunk_merge``: on those
   node speeds, and on the original passes' ones (the faster plan is kept), a dynamic
   programme picks the fastest split into single cells (one spline each) and chunks of
   2..MERGE cells (one spline each, same trials and check).
   ``rounds`` (default 0) adds greedy merge rounds (``_merge_scan``: limits of the
   merged cells at the top speed) with node speeds recomputed on the groups. The result
   is kept only when it fits and is faster than the original plan on the unsplit cells,
   so improved is never slower than original (the thesis adjusts the accelerations at
   the nodes of monotone sections by trial and error; here the trials are the table
   levels and the adjustment is the pass and the dynamic programme).

Padding: paths of different sizes are batched by appending zero-length cells (breaks
repeated at the end, constant coefficients, stop flags True); they add empty splines.
Kernels follow the input dtype; MSRS is meant for float64.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

BIG = 1e9
TINY = 1e-12
UNROLL = 1  # scan unroll factor (static)


class MSRSParams(NamedTuple):
    """Tunable scalars: node (node speed cap as a fraction of the cell caps), cjc (share of
    the jerk budget left after m3 U^3 that the 3 q'' ld ldd term may use)."""

    node: Array
    cjc: Array


def default_params(dtype=jnp.float64) -> MSRSParams:
    """Default parameters (tuned on seeds 100-111 of the benchmark generator,
    benchmarks/msrs.py; the benchmark itself uses seeds 0-49)."""
    return MSRSParams(jnp.asarray(1.0, dtype), jnp.asarray(0.5, dtype))


class CellLimits(NamedTuple):
    """Per cell (or group) (P,): V cap, length h; B (P, 5, d) rigorous bounds
    [max q'+, max q'-, max q''+, max q''-, max |q'''|] (positive / negative parts)."""

    V: Array
    h: Array
    B: Array


class Limits(NamedTuple):
    """Path acceleration / jerk limits (...,) for accelerating (up: ldd >= 0) and
    decelerating (dn: ldd <= 0) motion."""

    Au: Array
    Ju: Array
    Ad: Array
    Jd: Array


class TimeLaw(NamedTuple):
    """lambda(t) as N = 7 G constant-jerk pieces; group arrays describe the splines.

    t0, lam0, v0, a0, jerk: (N,) piece start time/state and jerk; duration: ();
    node_t, node_lam, node_v: (G+1,) spline boundary times, lambdas, speeds;
    peak: (G,) spline peak speed; valid: (G,) bool, slot holds a spline of length > 0.
    """

    t0: Array
    lam0: Array
    v0: Array
    a0: Array
    jerk: Array
    duration: Array
    node_t: Array
    node_lam: Array
    node_v: Array
    peak: Array
    valid: Array


class PlanInfo(NamedTuple):
    """time_original, time (chosen), max_ratio (sampled joint-limit ratio, NaN unless
    verify), feasible (start speed kept and every spline fits), shrunk (always False)."""

    time_original: Array
    time: Array
    max_ratio: Array
    feasible: Array
    shrunk: Array


# ------------------------------------------------------------ path polynomials


def path_derivs(coefs: Array, x: Array) -> tuple[Array, Array, Array, Array]:
    """q, q', q'', q''' of local polynomials coefs (..., 6, d) at x (..., S) -> (..., S, d)."""
    c = coefs[..., None, :, :]  # (..., 1, 6, d)
    xs = x[..., :, None] if x.ndim == coefs.ndim - 2 + 1 else x
    q0 = q1 = q2 = q3 = jnp.zeros(jnp.broadcast_shapes(xs.shape, c[..., 0, :].shape),
                                  coefs.dtype)
    for m in range(coefs.shape[-2] - 1, -1, -1):  # Horner on each derivative
        cm = c[..., m, :]
        q0 = q0 * xs + cm
        if m >= 1:
            q1 = q1 * xs + m * cm
        if m >= 2:
            q2 = q2 * xs + m * (m - 1) * cm
        if m >= 3:
            q3 = q3 * xs + m * (m - 1) * (m - 2) * cm
    return q0, q1, q2, q3


def eval_path(breaks: Array, coefs: Array, lam: Array) -> tuple[Array, Array, Array, Array]:
    """q..q''' at lambda (S,) on the path (breaks (P+1,), coefs (P,6,d)) -> 4 x (S, d)."""
    i = cell_index(breaks, lam)
    x = lam - breaks[i]
    out = path_derivs(coefs[i], x[:, None])
    return tuple(d[:, 0] for d in out)


def cell_index(breaks: Array, lam: Array) -> Array:
    """Cell of each lambda (S,) -> (S,) int: count of inner breaks <= lambda (vmap-friendly)."""
    return jnp.sum(lam[:, None] >= breaks[None, 1:-1], axis=1)


def _safe_div(a: Array, b: Array) -> Array:
    return jnp.where(b > 0, a / jnp.where(b > 0, b, 1.0), BIG)


def derivative_bounds(breaks: Array, coefs: Array, samples: int = 17) -> tuple[Array, Array]:
    """h (P,) and rigorous bounds B (P, 5, d) [q'+, q'-, q''+, q''-, |q'''|] on every cell."""
    h = breaks[1:] - breaks[:-1]
    s = jnp.linspace(0.0, 1.0, samples, dtype=coefs.dtype)
    x = h[:, None] * s  # (P, S)
    c = coefs
    # vertex of the quadratic part of q' (exact for cubic pieces), per joint
    c2, c3 = c[:, 2], c[:, 3]
    xv = jnp.clip(_safe_div(-c2, 3.0 * jnp.abs(c3)) * jnp.sign(c3), 0.0, h[:, None])  # (P, d)
    xv = jnp.where(c3 != 0, xv, 0.0)
    X = jnp.concatenate([jnp.broadcast_to(x[:, :, None], x.shape + (c.shape[-1],)),
                         xv[:, None, :]], axis=1)  # (P, S+1, d)
    _, d1, d2, d3 = path_derivs(c, X)
    p1, n1 = jnp.max(jnp.maximum(d1, 0.0), axis=1), jnp.max(jnp.maximum(-d1, 0.0), axis=1)
    p2, n2 = jnp.max(jnp.maximum(d2, 0.0), axis=1), jnp.max(jnp.maximum(-d2, 0.0), axis=1)
    m3 = jnp.max(jnp.abs(d3), axis=1)
    if c.shape[-2] > 4:  # degree 4-5 parts: Lipschitz margins (q'''' is linear)
        hi = jnp.any(c[:, 4:] != 0, axis=1)  # (P, d)
        m4 = jnp.maximum(jnp.abs(24 * c[:, 4]), jnp.abs(24 * c[:, 4] + 120 * c[:, 5] * h[:, None]))
        half = (0.5 * h / (samples - 1))[:, None]
        m3 = m3 + jnp.where(hi, half * m4, 0.0)
        e2 = jnp.where(hi, half * m3, 0.0)
        p2, n2 = p2 + e2, n2 + e2
        e1 = jnp.where(hi, half * jnp.maximum(p2, n2), 0.0)
        p1, n1 = p1 + e1, n1 + e1
    return h, jnp.stack([p1, n1, p2, n2, m3], axis=1)


def speed_cap(B: Array, vmax: Array, amax: Array, jmax: Array) -> Array:
    """Largest path speed (...,) at which cruising (A = J = 0) meets every limit; B (..., 5, d)."""
    m1 = jnp.maximum(B[..., 0, :], B[..., 1, :])
    m2 = jnp.maximum(B[..., 2, :], B[..., 3, :])
    m3 = B[..., 4, :]
    vk = jnp.minimum(_safe_div(vmax, m1), jnp.sqrt(_safe_div(amax, m2)))
    vk = jnp.minimum(vk, jnp.cbrt(_safe_div(jmax, m3)))
    return jnp.clip(jnp.min(vk, axis=-1) * (1.0 - 1e-9), TINY, BIG)


def speed_limits(B: Array, U: Array, vmax: Array, amax: Array, jmax: Array,
                 cjc: Array) -> Limits:
    """Path acceleration and jerk limits (...,) for speeds <= U (...,); B (..., 5, d).

    Accelerating (ldd in [0, A]): q'+ A + q''+ U^2 <= amax and q'- A + q''- U^2 <= amax;
    decelerating swaps q'+ and q'-. Jerk: |q'| J + 3 |q''| U A + |q'''| U^3 <= jmax with
    r = jmax - |q'''| U^3: A is also capped by 3 |q''| U A <= cjc r, and J takes what is
    left, J = min_k (r - 3 |q''| U A) / |q'| (per direction). At a lower speed every
    term is smaller, so the limits at U hold at every lower speed.
    """
    p1, n1, p2, n2, m3 = (B[..., i, :] for i in range(5))
    m1, m2 = jnp.maximum(p1, n1), jnp.maximum(p2, n2)
    Uc = U[..., None]
    U2 = Uc**2
    jr = jmax - m3 * Uc**3
    ja = _safe_div(cjc * jr, 3.0 * m2 * Uc)
    rp, rn = amax - p2 * U2, amax - n2 * U2
    out = []
    for a1, a2 in ((p1, n1), (n1, p1)):
        ak = jnp.minimum(jnp.minimum(_safe_div(rp, a1), _safe_div(rn, a2)), ja)
        ak = jnp.where((rp < 0) | (rn < 0), 0.0, ak)
        A = jnp.clip(jnp.min(ak, axis=-1), TINY, BIG)
        left = jnp.maximum(jr - 3.0 * m2 * Uc * A[..., None], 0.0)
        J = jnp.clip(jnp.min(_safe_div(left, m1), axis=-1), TINY, BIG)
        out += [A, J]
    return Limits(*out)


# ------------------------------------------------------------ 1-D S-curves


def scurve_time(dv: Array, A: Array, J: Array) -> Array:
    """Time of a zero-to-zero acceleration S-curve changing speed by dv >= 0."""
    dv = jnp.maximum(dv, 0.0)
    return jnp.where(dv * J >= A * A, dv / A + A / J, 2.0 * jnp.sqrt(dv / J))


def scurve_dist(v1: Array, v2: Array, A: Array, J: Array) -> Array:
    """Distance covered by the S-curve between speeds v1 and v2."""
    return 0.5 * (v1 + v2) * scurve_time(jnp.abs(v2 - v1), A, J)


def reach(w: Array, d: Array, A: Array, J: Array) -> Array:
    """Highest speed reachable from w (zero acceleration) within distance d >= 0."""
    dstar = (2.0 * w + A * A / J) * A / J
    b = 2.0 * w * J + A * A
    c = 2.0 * w * A * A - 2.0 * d * A * J
    disc = (2.0 * w * J - A * A) ** 2 + 8.0 * d * A * J * J
    dl = -2.0 * c / (b + jnp.sqrt(disc))
    # short case: J s^3 + 2 w s - d = 0, dv = J s^2
    p = 2.0 * w / J
    q = d / J
    r = jnp.sqrt(0.25 * q * q + (p / 3.0) ** 3)
    u = jnp.maximum(jnp.cbrt(0.5 * q + r), 1e-300)
    s = jnp.maximum(u - p / (3.0 * u), 0.0)
    s = jnp.minimum(s, jnp.cbrt(q))
    for _ in range(3):
        f = J * s**3 + 2.0 * w * s - d
        s = jnp.maximum(s - f / jnp.maximum(3.0 * J * s * s + 2.0 * w, 1e-300), 0.0)
    ds = J * s * s
    return w + jnp.maximum(jnp.where(d >= dstar, dl, ds), 0.0)


LEVELS = (1.0, 0.95, 0.9, 0.85, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2, 0.1)


def node_speeds(h: Array, lim: Limits, top: Array, ncap: Array, w0: Array) -> Array:
    """Forward (up limits) / backward (down limits) passes: node speeds w (P+1,) with
    w_0 = min(w0, ncap_0), w_P = 0. lim (P, K): limits of each cell valid at speeds up
    to top (P, K) (speed levels); a step takes the best level, min(top, reach)."""

    def step(w, xs):
        hi, Ai, Ji, ui, cap = xs
        wn = jnp.minimum(cap, jnp.max(jnp.minimum(ui, reach(w, hi[None], Ai, Ji))))
        return wn, wn

    w_start = jnp.minimum(w0, ncap[0])
    _, wf = jax.lax.scan(step, w_start, (h, lim.Au, lim.Ju, top, ncap[1:]), unroll=UNROLL)
    wf = jnp.concatenate([w_start[None], wf])
    end = jnp.zeros((), h.dtype)
    _, wb = jax.lax.scan(step, end, (h, lim.Ad, lim.Jd, top, wf[:-1]), reverse=True,
                         unroll=UNROLL)
    return jnp.concatenate([wb, end[None]])


def _half(dv: Array, A: Array, J: Array) -> tuple[Array, Array]:
    dv = jnp.maximum(dv, 0.0)
    longc = dv * J >= A * A
    return jnp.where(longc, A / J, jnp.sqrt(dv / J)), jnp.where(longc, dv / A - A / J, 0.0)


def spline_pieces(wa: Array, wb: Array, wp: Array, lim: Limits,
                  d: Array) -> tuple[Array, Array]:
    """Durations and jerks (G, 7) of splines wa -> wp (cruise) -> wb (up / down limits)."""
    tju, tau = _half(wp - wa, lim.Au, lim.Ju)
    tjd, tad = _half(wp - wb, lim.Ad, lim.Jd)
    cruise = jnp.maximum(d - scurve_dist(wa, wp, lim.Au, lim.Ju)
                         - scurve_dist(wp, wb, lim.Ad, lim.Jd), 0.0)
    tc = jnp.where(wp > 0, cruise / jnp.where(wp > 0, wp, 1.0), 0.0)
    dur = jnp.stack([tju, tau, tju, tc, tjd, tad, tjd], axis=-1)
    z = jnp.zeros_like(lim.Ju)
    jerk = jnp.stack([lim.Ju, z, -lim.Ju, z, -lim.Jd, z, lim.Jd], axis=-1)
    return dur, jerk


class Peaks(NamedTuple):
    """Per spline (G,): peak speed, limits at it, time, fits (the spline fits its cell)."""

    peak: Array
    lim: Limits
    time: Array
    fits: Array


def best_peak(wa: Array, wb: Array, cl: CellLimits, lims: tuple, cjc: Array,
              bisect: int = 14, table: tuple | None = None,
              levels: tuple | None = None) -> Peaks:
    """Spline wa -> peak -> wb over each cell (G,), limits taken at the peak.

    The peak lies in [max(wa, wb), Vcap]: the largest peak that fits the length h
    (bisection, ``bisect`` steps; a golden-section search below it gained < 1e-4 on the
    benchmark paths and was dropped), or the lowest peak when that is faster. ``table``
    (grid (K,), Limits (G, K)): take the limits from a speed table (groups of cells)
    instead of ``speed_limits`` of the bounds. ``levels`` (U (G, K), Limits (G, K)): the
    speed levels and limits the node passes used; the lowest peak also tries those valid
    at it (limits at a lower speed need not have a larger jerk bound, so the limits at
    the peak itself may not fit where the passes' level did).
    """
    lo = jnp.maximum(wa, wb)
    hi = jnp.maximum(cl.V, lo)

    def limits_at(w):
        if table is None:
            return speed_limits(cl.B, w, *lims, cjc)
        return table_lookup(table[1], table[0], w)

    def at(w):
        L = limits_at(w)
        D = scurve_dist(wa, w, L.Au, L.Ju) + scurve_dist(wb, w, L.Ad, L.Jd)
        T = scurve_time(w - wa, L.Au, L.Ju) + scurve_time(w - wb, L.Ad, L.Jd) + jnp.where(
            w > 0, jnp.maximum(cl.h - D, 0.0) / jnp.where(w > 0, w, 1.0), BIG)
        return L, D, T

    def bis(_, s):
        a, b = s
        m = 0.5 * (a + b)
        ok = at(m)[1] <= cl.h
        return jnp.where(ok, m, a), jnp.where(ok, b, m)

    top_ok = at(hi)[1] <= cl.h
    a, _ = jax.lax.fori_loop(0, bisect, bis, (lo, hi))
    wmax = jnp.where(top_ok, hi, a)
    Lh, Dh, Th = at(wmax)
    Ll, Dl, Tl = at(lo)
    if levels is not None:  # the lowest peak also with the limits the passes used
        U, LK = levels
        lo_ = lo[:, None]
        DK = scurve_dist(wa[:, None], lo_, LK.Au, LK.Ju) + scurve_dist(wb[:, None], lo_, LK.Ad,
                                                                     LK.Jd)
        TK = scurve_time(lo_ - wa[:, None], LK.Au, LK.Ju) + scurve_time(
            lo_ - wb[:, None], LK.Ad, LK.Jd) + jnp.where(
            lo_ > 0, jnp.maximum(cl.h[:, None] - DK, 0.0) / jnp.where(lo_ > 0, lo_, 1.0), BIG)
        okK = (U >= lo_ * (1 - 1e-12)) & (DK <= cl.h[:, None] * (1 + 1e-9) + 1e-12)
        kk = jnp.argmin(jnp.where(okK, TK, BIG + TK), axis=1)
        tk = lambda x: jnp.take_along_axis(x, kk[:, None], 1)[:, 0]  # noqa: E731
        better = jnp.any(okK, axis=1) & ((Dl > cl.h * (1 + 1e-9) + 1e-12) | (tk(TK) < Tl))
        Ll = Limits(*(jnp.where(better, tk(x), y) for x, y in zip(LK, Ll, strict=True)))
        Dl, Tl = jnp.where(better, tk(DK), Dl), jnp.where(better, tk(TK), Tl)
    cand = jnp.stack([wmax, lo])  # (2, G)
    L = Limits(*(jnp.stack([x, y]) for x, y in zip(Lh, Ll, strict=True)))
    D, T = jnp.stack([Dh, Dl]), jnp.stack([Th, Tl])
    k = jnp.argmin(jnp.where(D <= cl.h * (1 + 1e-9) + 1e-12, T, BIG + T), axis=0)
    pick = lambda x: jnp.take_along_axis(x, k[None], axis=0)[0]  # noqa: E731
    fits = (Dl <= cl.h * (1 + 1e-9) + 1e-12) | (cl.h <= 0)
    return Peaks(pick(cand), Limits(*(pick(x) for x in L)), jnp.where(cl.h > 0, pick(T), 0.0),
                 fits)


# ------------------------------------------------------------ speed tables

TABLE = 40  # speed levels of the limit tables of improved MSRS (static)
RATIO = 0.965  # geometric spacing of the table levels


def speed_grid(V: Array) -> Array:
    """Table speeds (K,): the largest finite cell cap times RATIO^k, k < TABLE."""
    top = jnp.max(jnp.where(V < BIG, V, 0.0))
    return jnp.maximum(top, TINY) * RATIO ** jnp.arange(TABLE, dtype=V.dtype)


def speed_table(B: Array, grid: Array, lims: tuple, cjc: Array) -> Limits:
    """Limits (P, K) of every cell at every table speed; B (P, 5, d), grid (K,)."""
    U = jnp.broadcast_to(grid, (B.shape[0], grid.shape[0]))
    return speed_limits(B[:, None], U, *lims, cjc)


def table_lookup(tab: Limits, grid: Array, w: Array) -> Limits:
    """Limits (...) valid at speeds <= w (...): the entry of the smallest table speed
    >= w (the lowest level below the grid; TINY limits above its top). tab (G, K)."""
    K = grid.shape[0]
    k = jnp.clip(jnp.sum(grid >= w[..., None], axis=-1) - 1, 0, K - 1)  # (..., G)
    over = w > grid[0] * (1 + 1e-12)
    take = lambda x: jnp.where(over, TINY, jnp.take_along_axis(  # noqa: E731
        jnp.broadcast_to(x, w.shape + (K,)), k[..., None], axis=-1)[..., 0])
    return Limits(*(take(x) for x in tab))


# ------------------------------------------------------------ improved MSRS


def _lmin(a: Limits, b: Limits) -> Limits:
    return Limits(*(jnp.minimum(x, y) for x, y in zip(a, b, strict=True)))


def _merge_scan(w: Array, cl: CellLimits, tab: Limits, grid: Array, t: Array, stops: Array):
    """Greedy merging of monotone splines (trial and error).

    A trial merges the next spline into the current group: one spline from the group
    start speed to the next node speed, accelerating (or decelerating) at once and
    cruising at the top speed, so the path acceleration no longer returns to zero at the
    nodes inside the group. Its limits are the smallest *per-cell* limits of the merged
    cells at the top speed (from the speed tables tab (P, K); every cell of the group
    sees speeds <= top). Accepted when it fits, stays monotone and is faster, else the
    next spline starts a new group. Returns the new-group flags (P,) bool.
    """
    eps = 1e-12
    dirs = jnp.sign(w[1:] - w[:-1])

    def body(carry, xs):
        gL, gV, gd, gt, gws, gdir = carry
        Li, Vi, h, ti, wa, wb, di, stop = xs
        nL, nV, md = _lmin(gL, Li), jnp.minimum(gV, Vi), gd + h
        top = jnp.maximum(gws, wb)
        L = table_lookup(nL, grid, top)
        up = wb >= gws
        mA, mJ = jnp.where(up, L.Au, L.Ad), jnp.where(up, L.Ju, L.Jd)
        dist = scurve_dist(gws, wb, mA, mJ)
        tm = scurve_time(jnp.abs(wb - gws), mA, mJ) + jnp.where(
            top > 0, (md - dist) / jnp.where(top > 0, top, 1.0), 0.0)
        mono = (di == 0) | (gdir == 0) | (di == gdir)
        ok = (~stop) & mono & (dist <= md) & (top <= nV) & (tm < (gt + ti) * (1 - eps))
        sel = lambda a, b: jax.tree.map(lambda x, y: jnp.where(ok, x, y), a, b)  # noqa: E731
        new = (sel(nL, Li), sel(nV, Vi), sel(md, h), sel(tm, ti), sel(gws, wa),
               sel(jnp.where(gdir == 0, di, gdir), di))
        return new, ~ok

    row = lambda i: jax.tree.map(lambda x: x[i], tab)  # noqa: E731
    first = (row(0), cl.V[0], cl.h[0], t[0], w[0], dirs[0])
    xs = (jax.tree.map(lambda x: x[1:], tab), cl.V[1:], cl.h[1:], t[1:], w[1:-1], w[2:],
          dirs[1:], stops[1:-1])
    _, flags = jax.lax.scan(body, first, xs, unroll=UNROLL)
    return jnp.concatenate([jnp.ones((1,), bool), flags])


def _group(flags: Array, w: Array, cl: CellLimits, tab: Limits, lam: Array, ncap: Array,
           stops: Array):
    """Reduce cells into group slots (G,) given new-group flags: group length, cap and
    speed table (the minimum over its cells), start speeds, lambdas, node caps, stops."""
    G = flags.shape[0]
    gid = jnp.cumsum(flags) - 1
    ng = gid[-1] + 1
    slot = jnp.arange(G)
    valid = slot < ng
    h = jnp.where(valid, jax.ops.segment_sum(cl.h, gid, num_segments=G), 0.0)
    V = jnp.where(valid, jax.ops.segment_min(cl.V, gid, num_segments=G), BIG)
    gtab = Limits(*(jnp.where(valid[:, None], jax.ops.segment_min(x, gid, num_segments=G), 1.0)
                    for x in tab))
    first = jnp.where(valid, jax.ops.segment_min(slot, gid, num_segments=G), G)
    idx = jnp.minimum(first, G)
    ext = lambda a, fill: jnp.concatenate([a, jnp.full((1,), fill, a.dtype)])  # noqa: E731
    gw = jnp.concatenate([ext(w[:-1], 0.0)[idx], jnp.zeros((1,), w.dtype)])
    glam = jnp.concatenate([ext(lam[:-1], lam[-1])[idx], lam[-1:]])
    gcap = jnp.concatenate([ext(ncap[:-1], 0.0)[idx], jnp.zeros((1,), w.dtype)])
    gstop = jnp.concatenate([ext(stops[:-1], True)[idx], jnp.ones((1,), bool)])
    inner = jnp.minimum(ext(V, BIG), jnp.concatenate([jnp.full((1,), BIG, w.dtype), V]))
    gcap = jnp.concatenate([gcap[:1], jnp.minimum(gcap[1:], inner[1:])])
    return gw, CellLimits(V, h, cl.B), gtab, glam, gcap, gstop


def scurve_pos(v0: Array, v1: Array, A: Array, J: Array, U: Array) -> Array:
    """Distance after which the zero-to-zero S-curve from v0 up to v1 (A, J) first reaches
    speed U (v0 <= U <= v1; closed form on its three phases)."""
    dv = jnp.maximum(v1 - v0, 0.0)
    ap = jnp.minimum(A, jnp.sqrt(dv * J))
    t1 = ap / J
    dva = 0.5 * ap * t1
    tA = jnp.maximum(dv - 2.0 * dva, 0.0) / jnp.maximum(ap, TINY)
    u = jnp.clip(U - v0, 0.0, dv)
    x1 = v0 * t1 + J * t1**3 / 6.0
    va = v0 + dva
    x2 = x1 + va * tA + 0.5 * ap * tA**2
    t = jnp.sqrt(2.0 * jnp.minimum(u, dva) / J)
    p1 = v0 * t + J * t**3 / 6.0
    tau = jnp.clip(u - dva, 0.0, jnp.maximum(dv - 2.0 * dva, 0.0)) / jnp.maximum(ap, TINY)
    p2 = x1 + va * tau + 0.5 * ap * tau**2
    t3 = t1 - jnp.sqrt(2.0 * jnp.clip(dv - u, 0.0, dva) / J)
    vb = va + ap * tA
    p3 = x2 + vb * t3 + 0.5 * ap * t3**2 - J * t3**3 / 6.0
    return jnp.where(u <= dva, p1, jnp.where(u <= dv - dva, p2, p3))


MERGE = 4  # improved MSRS: most cells in one spline (static)
TRIALS = (0, 1, 3, 5, 8, 12)  # trial levels: table levels below a chunk's top (static)


class Chunks(NamedTuple):
    """The chunks of 1..M cells at each cell i (P,) (see ``_chunks``)."""

    A: Array  # (P, M, K) smallest cell limits of the chunk at each table level
    J: Array
    H: Array  # (P, M) length
    Vm: Array  # (P, M) smallest cell cap
    ok: Array  # (P, M) inside the path, no stop or empty cell inside
    x: Array  # (P, M, M) distance from the slow end to the far side of cell j
    cA: Array  # (P, M, K) tables of the cell at offset j from i
    cJ: Array
    cV: Array  # (P, M) its cap


def _chunks(tab: Limits, cl: CellLimits, inner: Array, up: bool, ahead: bool,
            M: int) -> Chunks:
    """Tables of the chunks of 1..M cells that end at cell i (``ahead``: start at i).

    tab (P, K) cell tables; inner (P,) bool: the node after cell i may be crossed with
    non-zero path acceleration; up: accelerating (Au, Ju) or decelerating (Ad, Jd)
    limits. x: the slow end is the node away from cell i, except for decelerating
    chunks that end at i (slow end: node i+1)."""
    tA, tJ = (tab.Au, tab.Ju) if up else (tab.Ad, tab.Jd)
    P = tA.shape[0]
    ar = jnp.arange(P)
    cs, A, J, H, Vm, ok = [ar], [tA], [tJ], [cl.h], [cl.V], [cl.h > 0]
    for m in range(1, M):
        c = ar + m if ahead else ar - m
        cc = jnp.clip(c, 0, P - 1)
        link = inner[cc - 1] if ahead else inner[cc]  # the node between c and the chunk
        cs.append(cc)
        A.append(jnp.minimum(A[-1], tA[cc]))
        J.append(jnp.minimum(J[-1], tJ[cc]))
        H.append(H[-1] + cl.h[cc])
        Vm.append(jnp.minimum(Vm[-1], cl.V[cc]))
        ok.append(ok[-1] & (c >= 0) & (c < P) & link & (cl.h[cc] > 0))
    st = lambda xs: jnp.stack(xs, axis=1)  # noqa: E731
    H = st(H)
    Hz = jnp.concatenate([jnp.zeros((P, 1), H.dtype), H[:, :-1]], axis=1)  # (P, M)
    x = H[:, :, None] - Hz[:, None, :] if (ahead or up) else jnp.broadcast_to(
        H[:, None, :], (P, M, M))
    cs = st(cs)
    return Chunks(st(A), st(J), H, st(Vm), st(ok), x, tA[cs], tJ[cs], cl.V[cs])


def level(grid: Array, u: Array) -> Array:
    """Index of the smallest table speed >= u (...,) (0 above the grid's top)."""
    return jnp.clip(jnp.sum(grid >= u[..., None], axis=-1) - 1, 0, grid.shape[0] - 1)


def _trials(ch: Chunks, grid: Array, top: Array):
    """Trial limits A, J (..., M, T) and levels k of chunks (..., M) with top speeds top
    (..., M): the chunk tables at TRIALS levels below the level of top."""
    K = grid.shape[0]
    k = jnp.minimum(level(grid, top)[..., None] + jnp.asarray(TRIALS), K - 1)
    return (jnp.take_along_axis(ch.A, k, -1), jnp.take_along_axis(ch.J, k, -1), k)


def _admits(ch: Chunks, grid: Array, v0: Array, v1: Array, A: Array, J: Array,
            k: Array) -> Array:
    """The S-curves v0 -> v1 (..., M, T) with trial limits A, J at levels k keep every
    cell's own limits (ch.cA, ch.cJ (..., M, Mj, K), ch.cV (..., M, Mj): the tables of
    the cells of each chunk): each cell of the chunk is left before the speed passes
    the highest table speed (<= its cap, at or above level k) at which it admits (A, J)
    (masks, not gathers: XLA fuses them into one loop)."""
    M = ch.cV.shape[-1]
    ls = jnp.arange(grid.shape[0])
    adm = ((ch.cA[..., :, None, :, :] >= A[..., None, None]) &
           (ch.cJ[..., :, None, :, :] >= J[..., None, None]) &
           (ls <= k[..., None, None]))  # (..., M, T, Mj, K)
    umax = jnp.minimum(jnp.max(jnp.where(adm, grid, 0.0), axis=-1),
                       ch.cV[..., :, None, :])  # (..., M, T, Mj)
    inside = jnp.arange(M)[:, None] >= jnp.arange(M)[None, :]  # (M, Mj): j in chunk m
    umax = jnp.where(inside[:, None, :], umax, BIG)
    v0_, v1_, A_, J_ = (y[..., None] for y in (v0, v1, A, J))
    pos = scurve_pos(v0_, v1_, A_, J_, jnp.minimum(umax, v1_))
    return jnp.all((umax >= v1_) | (pos >= ch.x[..., None, :] * (1 + 1e-12)), axis=-1)


def chunk_speeds(w: Array, up: Chunks, dn: Chunks, grid: Array, ncap: Array, w0: Array
                 ) -> Array:
    """Node speeds (P+1,) of passes whose steps may span 1..M cells with one S-curve
    (zero path acceleration only at its ends, not at the nodes it crosses).

    up: tables of the accelerating chunks ending at each cell, dn: of the decelerating
    ones starting there (``_chunks``). Trial limits of a chunk: the smallest of its
    cells at a table level at or below the largest speed it may reach. A step reaches
    the best of min(grid_k, reach) (every cell admits level k up to grid_k) and the
    uncapped reach when every cell keeps its own limits at the speeds it sees
    (``_admits``). Starts from the original passes' speeds w (P+1,), so the result is
    >= w node by node; the forward pass is capped by ncap, the backward one by it."""
    M = up.H.shape[1]

    def passes(ch, cap, start, base, reverse):
        def step(hist, xs):  # hist[m]: speed at the far node of the chunk of m+1 cells
            c, ci, bi = xs
            c = c._replace(cA=jnp.broadcast_to(c.cA, (M,) + c.cA.shape),
                           cJ=jnp.broadcast_to(c.cJ, (M,) + c.cJ.shape),
                           cV=jnp.broadcast_to(c.cV, (M,) + c.cV.shape))
            A, J, k = _trials(c, grid, jnp.minimum(ci, c.Vm))  # (M, T)
            hs = jnp.broadcast_to(hist[:, None], A.shape)
            v = jnp.minimum(reach(hs, c.H[:, None], A, J), c.Vm[:, None]) * (1 - 1e-9)
            good = _admits(c, grid, hs, v, A, J, k)
            v = jnp.where(good, v, jnp.minimum(v, grid[k]))
            wn = jnp.minimum(ci, jnp.maximum(bi, jnp.max(jnp.where(c.ok[:, None], v, 0.0))))
            return jnp.concatenate([wn[None], hist[:-1]]), wn

        h0 = jnp.zeros((M,), w.dtype).at[0].set(start)
        return jax.lax.scan(step, h0, (ch, cap, base), reverse=reverse, unroll=UNROLL)[1]

    ws = jnp.minimum(w0, ncap[0])
    wf = jnp.concatenate([ws[None], passes(up, ncap[1:], ws, w[1:], False)])
    end = jnp.zeros((1,), w.dtype)
    return jnp.concatenate([passes(dn, wf[:-1], end[0], w[:-1], True), end])


def _chunk_merge(base: _Plan, up: Chunks, dn: Chunks, grid: Array):
    """Improved MSRS: merge chunks of consecutive splines of a plan into one spline.

    A chunk (cells f..i, 2 <= size <= M, no stop inside) gets one spline from w_f to
    w_{i+1}, accelerating (decelerating) at once and cruising at its top speed, so the
    path acceleration no longer returns to zero at the nodes inside it. Trial limits
    (A, J): the smallest of the chunk's cells at a table level (``_trials``); valid when
    every cell keeps its *own* limits at the speeds it sees (``_admits``; decelerating
    chunks are checked time-reversed). A dynamic programme (lax.scan) then splits the
    path into single cells (the plan's splines, time BIG where they do not fit) and
    valid chunks with the least total time. up, dn: ``_chunks`` tables (accelerating
    chunks ending at each cell, decelerating ones starting there). Returns new-group
    flags (P,) and per group slot: peak, limits, time, merged (bool).
    """
    P, M = up.H.shape
    w = base.w
    ar = jnp.arange(P)
    BIGT = jnp.asarray(BIG, w.dtype)
    ms = jnp.arange(M)
    f = jnp.maximum(ar[:, None] - ms, 0)  # (P, M) first cell of the chunk of m+1 cells
    g = lambda a: a[f, ms]  # noqa: E731  the decelerating chunks ending at i
    ws, we = w[f], jnp.broadcast_to(w[ar + 1][:, None], f.shape)
    rise = we >= ws
    lo, top = jnp.minimum(ws, we), jnp.maximum(ws, we)
    sel = lambda a, b: jnp.where(  # noqa: E731
        rise.reshape(rise.shape + (1,) * (a.ndim - 2)), a, b)
    bc = lambda a: jnp.broadcast_to(a[:, None], (P, M) + a.shape[1:])  # noqa: E731
    ch = Chunks(sel(up.A, g(dn.A)), sel(up.J, g(dn.J)), up.H, up.Vm, up.ok,
                sel(up.x, g(dn.x)), sel(bc(up.cA), dn.cA[f]), sel(bc(up.cJ), dn.cJ[f]),
                sel(bc(up.cV), dn.cV[f]))
    A, J, k = _trials(ch, grid, top)  # (P, M, T)
    lo_, top_ = (jnp.broadcast_to(y[..., None], A.shape) for y in (lo, top))
    ok = _admits(ch, grid, lo_, top_, A, J, k)
    dist = scurve_dist(lo_, top_, A, J)
    md = up.H[..., None]
    T = scurve_time(top_ - lo_, A, J) + jnp.where(
        top_ > 0, (md - dist) / jnp.where(top_ > 0, top_, 1.0), BIG)
    T = jnp.where(ok & (dist <= md) & up.ok[..., None], T, BIG)  # (P, M, T)
    kb = jnp.argmin(T, axis=-1)[..., None]
    take = lambda a: jnp.take_along_axis(a, kb, -1)[..., 0]  # noqa: E731
    Tm = take(T).at[:, 0].set(base.pk.time)  # (P, M): chunk of size m+1 ends at i
    topm = top.at[:, 0].set(base.pk.peak)
    Am, Jm = take(A).at[:, 0].set(base.pk.lim.Au), take(J).at[:, 0].set(base.pk.lim.Ju)

    def dp(hist, Ti):  # hist[m] = best time up to the start of a chunk of size m+1
        tot = hist + Ti
        mi = jnp.argmin(tot)
        return jnp.concatenate([tot[mi][None], hist[:-1]]), mi

    h0 = jnp.full((M,), BIGT).at[0].set(0.0)
    _, choice = jax.lax.scan(dp, h0, Tm, unroll=UNROLL)  # (P,) chunk size - 1 ending at i

    def back(carry, i):
        s = carry  # first cell of the chunk being traced
        is_start = i == s
        s_new = jnp.where(is_start, (i - 1) - choice[jnp.maximum(i - 1, 0)], s)
        return s_new, is_start

    _, start = jax.lax.scan(back, (P - 1) - choice[P - 1], ar, reverse=True, unroll=UNROLL)
    # per group slot: the chunk that starts there ends at the next start - 1
    gid = jnp.cumsum(start) - 1
    last = jax.ops.segment_max(ar, gid, num_segments=P)
    valid = ar <= gid[-1]
    last = jnp.where(valid, last, 0)
    mi = choice[last]
    pick = lambda x: jnp.take_along_axis(x[last], mi[:, None], 1)[:, 0]  # noqa: E731
    return start, pick(topm), pick(Am), pick(Jm), pick(Tm), (mi > 0) & valid


# ------------------------------------------------------------ assembling


class _Plan(NamedTuple):
    w: Array  # (G+1,) node speeds
    cl: CellLimits  # (G,)
    lam: Array  # (G+1,)
    pk: Peaks  # (G,)
    time: Array  # ()
    fits: Array  # () bool
    tab: Limits  # (G, K) speed tables (improved only; the cell tables for original)


def _select(c: Array, a, b):
    return jax.tree.map(lambda x, y: jnp.where(c, x, y), a, b)


def _passes(cl: CellLimits, ncap: Array, w0: Array, lims: tuple, cjc: Array):
    """Node speeds (P+1,) and the levels used: U (P, K), Limits (P, K)."""
    U = jnp.maximum(ncap[:-1], ncap[1:])[:, None] * jnp.asarray(LEVELS, cl.h.dtype)
    L = speed_limits(cl.B[:, None], U, *lims, cjc)  # (P, K)
    return node_speeds(cl.h, L, U, ncap, w0), (U, L)


def _plan_of(w: Array, cl: CellLimits, lam: Array, lims: tuple, cjc: Array,
             tab: Limits, table: tuple | None = None, levels: tuple | None = None) -> _Plan:
    pk = best_peak(w[:-1], w[1:], cl, lims, cjc, table=table, levels=levels)
    return _Plan(w, cl, lam, pk, jnp.sum(pk.time), jnp.all(pk.fits), tab)


def _node_caps(cl: CellLimits, stops: Array, w0: Array, params: MSRSParams) -> Array:
    """Node speed caps (P+1,): ``node`` * the smaller cap of the two cells, 0 at stops,
    w0 at the start when w0 > 0."""
    V = cl.V
    ncap = params.node * jnp.minimum(jnp.concatenate([V[:1], V]), jnp.concatenate([V, V[-1:]]))
    ncap = jnp.where(stops, 0.0, ncap)
    return ncap.at[0].set(jnp.where(w0 > 0, w0, 0.0))


def _original(breaks, cl: CellLimits, stops, w0, lims: tuple, params: MSRSParams) -> _Plan:
    """Original MSRS on cells cl."""
    w, lev = _passes(cl, _node_caps(cl, stops, w0, params), w0, lims, params.cjc)
    return _plan_of(w, cl, breaks, lims, params.cjc, Limits(*([jnp.zeros((0,))] * 4)),
                    levels=lev)


def _improved(breaks, cl: CellLimits, stops, w0, rounds: int, lims: tuple,
              params: MSRSParams) -> _Plan:
    """Improved MSRS on cells cl: the faster chunk merge (``_chunk_merge``) on the node
    speeds of the original passes and of ``chunk_speeds`` (on the latter a single cell
    need not fit, and the merge may find no plan), then ``rounds`` greedy rounds; the
    caller compares the result with the original plan."""
    grid = speed_grid(cl.V)
    tab = speed_table(cl.B, grid, lims, params.cjc)  # (P, K)
    ncap = _node_caps(cl, stops, w0, params)
    w, lev = _passes(cl, ncap, w0, lims, params.cjc)
    G = cl.h.shape[0]
    gridG = jnp.broadcast_to(grid, (G, grid.shape[0]))

    def one_round(state):
        cur, ccap, cstop, best = state
        flags = _merge_scan(cur.w, cur.cl, cur.tab, grid, cur.pk.time, cstop)
        gw, gcl, gtab, glam, gcap, gstop = _group(flags, cur.w, cur.cl, cur.tab, cur.lam,
                                                  ccap, cstop)
        keep = _plan_of(gw, gcl, glam, lims, params.cjc, gtab, (grid, gtab),
                        (gridG, gtab))
        w_rep = node_speeds(gcl.h, gtab, gridG, gcap, w0)
        rep = _plan_of(w_rep, gcl, glam, lims, params.cjc, gtab, (grid, gtab),
                       (gridG, gtab))
        use_rep = rep.fits & (rep.time < keep.time)
        new = _select(use_rep, rep, keep)
        best = _select(new.fits & ((new.time < best.time) | ~best.fits), new, best)
        return new, gcap, gstop, best

    inner = jnp.concatenate([~stops[1:-1], jnp.zeros((1,), bool)])  # (P,): node i+1
    up = _chunks(tab, cl, inner, True, False, MERGE)
    dn = _chunks(tab, cl, inner, False, True, MERGE)
    runs = []
    for ws in (w, chunk_speeds(w, up, dn, grid, ncap, w0)):  # on w every single cell fits
        b = _plan_of(ws, cl, breaks, lims, params.cjc, tab, levels=lev)
        b = b._replace(pk=b.pk._replace(time=jnp.where(b.pk.fits, b.pk.time, BIG)))
        runs.append(_run_plan(b, cl, tab, grid, breaks, ncap, stops, up, dn))
    run = _select(runs[1][0].fits & (runs[1][0].time < runs[0][0].time), runs[1], runs[0])
    state = (*run, run[0])
    for _ in range(rounds):  # unrolled: rounds is small and static
        state = one_round(state)
    return state[-1]


REFINE = 2  # improved MSRS plans on cells split in REFINE equal parts (static)


def slots(cells: int) -> int:
    """Spline slots G of the time law of a path of ``cells`` cells (both modes, so that
    an improved plan that keeps the original one has the same duration to the bit)."""
    return cells * REFINE


def refine(breaks: Array, coefs: Array, stops: Array, r: int = REFINE):
    """Every cell split in r equal cells: breaks (rP+1,), coefs (rP, 6, d), stops (rP+1,)
    (the new inner nodes are stops only inside empty cells)."""
    D = coefs.shape[-2]
    h = breaks[1:] - breaks[:-1]
    x0 = h[:, None] * (jnp.arange(r, dtype=h.dtype) / r)  # (P, r)
    n, m = np.meshgrid(np.arange(D), np.arange(D), indexing="ij")
    binom = np.where(n >= m, [[math.comb(a, b) if a >= b else 0 for b in range(D)]
                              for a in range(D)], 0.0)
    pw = x0[..., None, None] ** jnp.asarray(np.maximum(n - m, 0))  # (P, r, D, D)
    S = jnp.asarray(binom, coefs.dtype) * pw  # c'_m = sum_n C(n, m) x0^(n-m) c_n
    c = jnp.einsum("prnm,pnd->prmd", S, coefs).reshape((-1,) + coefs.shape[1:])
    b = jnp.concatenate([(breaks[:-1, None] + x0).reshape(-1), breaks[-1:]])
    inner = jnp.broadcast_to((h <= 0)[:, None], (h.shape[0], r - 1))
    s = jnp.concatenate([stops[:-1, None], inner], axis=1).reshape(-1)
    return b, c, jnp.concatenate([s, stops[-1:]])


def _cells(breaks: Array, coefs: Array, lims: tuple, samples: int) -> CellLimits:
    h, B = derivative_bounds(breaks, coefs, samples)
    return CellLimits(jnp.where(h > 0, speed_cap(B, *lims), BIG), h, B)


class _Spl(NamedTuple):
    """What the time law needs of a plan: node speeds (G+1,), cell lengths (G,),
    lambdas (G+1,), peaks."""

    w: Array
    h: Array
    lam: Array
    pk: Peaks


def _spl(plan: _Plan, G: int) -> _Spl:
    """The splines of a plan, padded with empty slots at the end to G slots."""
    n = G - plan.cl.h.shape[0]
    pad = lambda x, v: jnp.concatenate([x, jnp.full((n,), v, x.dtype)])  # noqa: E731
    pk = plan.pk
    return _Spl(pad(plan.w, 0.0), pad(plan.cl.h, 0.0), pad(plan.lam, plan.lam[-1]),
                Peaks(pad(pk.peak, 0.0), Limits(*(pad(x, 1.0) for x in pk.lim)),
                      pad(pk.time, 0.0), pad(pk.fits, True)))


def _run_plan(orig: _Plan, cl: CellLimits, tab: Limits, grid: Array, breaks: Array,
              ncap: Array, stops: Array, up: Chunks, dn: Chunks):
    """The plan with the chunks of ``_chunk_merge`` merged into single splines."""
    flags, gtop, gA, gJ, gT, merged = _chunk_merge(orig, up, dn, grid)
    gw, gcl, gtab, glam, gcap, gstop = _group(flags, orig.w, cl, tab, breaks, ncap, stops)
    G = flags.shape[0]
    fid = jnp.cumsum(flags) - 1
    valid = jnp.arange(G) <= fid[-1]
    fc = jnp.where(valid, jax.ops.segment_min(jnp.arange(G), fid, num_segments=G), 0)
    sel = lambda x, y: jnp.where(merged, x, y[fc])  # noqa: E731
    o = orig.pk.lim
    pk = Peaks(sel(gtop, orig.pk.peak),
               Limits(sel(gA, o.Au), sel(gJ, o.Ju), sel(gA, o.Ad), sel(gJ, o.Jd)),
               jnp.where(valid, sel(gT, orig.pk.time), 0.0),
               jnp.where(merged, True, orig.pk.fits[fc]) | ~valid)
    return _Plan(gw, gcl, glam, pk, jnp.sum(pk.time), jnp.all(pk.fits), gtab), gcap, gstop


def _law(plan: _Spl) -> TimeLaw:
    w, h, pk = plan.w, plan.h, plan.pk
    dur, jerk = spline_pieces(w[:-1], w[1:], pk.peak, pk.lim, h)
    dur = jnp.where(h[:, None] > 0, dur, 0.0)
    lam0, v0, a0 = [], [], []
    lam, v, a = plan.lam[:-1], w[:-1], jnp.zeros_like(w[:-1])
    for k in range(7):
        lam0.append(lam)
        v0.append(v)
        a0.append(a)
        tt, jj = dur[:, k], jerk[:, k]
        lam = lam + v * tt + a * tt**2 / 2 + jj * tt**3 / 6
        v = v + a * tt + jj * tt**2 / 2
        a = a + jj * tt
    flat = lambda xs: jnp.stack(xs, axis=-1).reshape(-1)  # noqa: E731
    d = dur.reshape(-1)
    t0 = jnp.concatenate([jnp.zeros((1,), d.dtype), jnp.cumsum(d)[:-1]])
    gt = jnp.sum(dur, axis=-1)
    node_t = jnp.concatenate([jnp.zeros((1,), d.dtype), jnp.cumsum(gt)])
    jerk = jnp.where(dur > 0, jerk, 0.0)
    return TimeLaw(t0, flat(lam0), flat(v0), flat(a0), jerk.reshape(-1), jnp.sum(d),
                   node_t, plan.lam, w, pk.peak, h > 0)


def law_state(law: TimeLaw, t: Array) -> tuple[Array, Array, Array, Array]:
    """lambda, lambda_dot, lambda_ddot, lambda_dddot at times t (S,)."""
    t = jnp.clip(t, 0.0, law.duration)
    i = jnp.clip(jnp.searchsorted(law.t0, t, side="right") - 1, 0, law.t0.shape[0] - 1)
    x = t - law.t0[i]
    j, a, v = law.jerk[i], law.a0[i], law.v0[i]
    lam = law.lam0[i] + v * x + a * x**2 / 2 + j * x**3 / 6
    return lam, v + a * x + j * x**2 / 2, a + j * x, j


def sample(law: TimeLaw, breaks: Array, coefs: Array, t: Array):
    """Joint q, qd, qdd, qddd (S, d) at times t (S,) and lambda (S,)."""
    lam, ld, ldd, lddd = law_state(law, t)
    lam = jnp.clip(lam, breaks[0], breaks[-1])
    q, q1, q2, q3 = eval_path(breaks, coefs, lam)
    ld_, ldd_, lddd_ = ld[:, None], ldd[:, None], lddd[:, None]
    qd = q1 * ld_
    qdd = q2 * ld_**2 + q1 * ldd_
    qddd = q3 * ld_**3 + 3 * q2 * ld_ * ldd_ + q1 * lddd_
    return q, qd, qdd, qddd, lam


def verify_ratio(law: TimeLaw, breaks: Array, coefs: Array, vmax: Array, amax: Array,
                 jmax: Array, n: int = 4) -> Array:
    """Max joint-limit ratio () from n samples inside every time piece (a check only)."""
    s = jnp.arange(n, dtype=law.t0.dtype) / n
    dur = jnp.concatenate([law.t0[1:], law.duration[None]]) - law.t0
    x = (dur[:, None] * s).reshape(-1)
    rep = lambda a: jnp.repeat(a, n)  # noqa: E731
    j, a, v = rep(law.jerk), rep(law.a0), rep(law.v0)
    lam = jnp.clip(rep(law.lam0) + v * x + a * x**2 / 2 + j * x**3 / 6, breaks[0], breaks[-1])
    ld, ldd, lddd = (v + a * x + j * x**2 / 2)[:, None], (a + j * x)[:, None], j[:, None]
    _, q1, q2, q3 = eval_path(breaks, coefs, lam)
    r = jnp.maximum(jnp.max(jnp.abs(q1 * ld) / vmax, -1),
                    jnp.max(jnp.abs(q2 * ld**2 + q1 * ldd) / amax, -1))
    r = jnp.maximum(r, jnp.max(jnp.abs(q3 * ld**3 + 3 * q2 * ld * ldd + q1 * lddd) / jmax, -1))
    return jnp.max(r)


def plan_law(breaks: Array, coefs: Array, stops: Array, vmax: Array, amax: Array,
             jmax: Array, params: MSRSParams, w0: Array | float = 0.0, *,
             mode: str = "improved", rounds: int = 0, samples: int = 17,
             verify: bool = False) -> tuple[TimeLaw, PlanInfo]:
    """MSRS time law of one path.

    breaks (P+1,), coefs (P, 6, d), stops (P+1,) bool, vmax/amax/jmax (d,), w0 () start
    speed (0 = rest; > 0 only for re-planning from a spline boundary). mode "original" |
    "improved" (static), rounds: extra greedy merge rounds (static), verify (static): also
    sample the law against the limits (``info.max_ratio``; NaN without). The limits rest
    on rigorous cell bounds, so verify is a check, not a repair. Returns (TimeLaw, PlanInfo).
    """
    dtype = coefs.dtype
    w0 = jnp.asarray(w0, dtype)
    lims = (vmax, amax, jmax)
    orig = _original(breaks, _cells(breaks, coefs, lims, samples), stops, w0, lims, params)
    G = slots(orig.cl.h.shape[0])
    best, fits = _spl(orig, G), orig.fits
    if mode == "improved":
        rb, rc, rs = refine(breaks, coefs, stops)
        imp = _improved(rb, _cells(rb, rc, lims, samples), rs, w0, rounds, lims, params)
        use = imp.fits & (imp.time < orig.time)
        best = _select(use, _spl(imp, G), best)
        fits = jnp.where(use, imp.fits, orig.fits)
    law = _law(best)
    ratio = (verify_ratio(law, breaks, coefs, *lims) if verify
             else jnp.asarray(jnp.nan, dtype))
    feasible = (best.w[0] >= w0 * (1 - 1e-9)) & fits
    return law, PlanInfo(orig.time, law.duration, ratio, feasible, jnp.zeros((), bool))
