"""MSRS path side: derivative bounds of path cells, speed caps, speed-dependent path
acceleration / jerk limits and the speed tables of improved MSRS (method steps 1-2 and
the tables of step 4 in ``jaxdex.kernels.msrs``)."""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

BIG = 1e9


TINY = 1e-12


UNROLL = 1  # scan unroll factor (static)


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


def safe_div(a: Array, b: Array) -> Array:
    """a / b where b > 0, else BIG (elementwise)."""
    return jnp.where(b > 0, a / jnp.where(b > 0, b, 1.0), BIG)


def derivative_bounds(breaks: Array, coefs: Array, samples: int = 17) -> tuple[Array, Array]:
    """h (P,) and rigorous bounds B (P, 5, d) [q'+, q'-, q''+, q''-, |q'''|] on every cell.

    coefs (P, D, d): for D <= 4 (cubic pieces) the two ends and the vertex of q' give the
    exact bounds, so ``samples`` (spacing of the sampled maxima) only matters for D > 4."""
    h = breaks[1:] - breaks[:-1]
    if coefs.shape[-2] <= 4:
        samples = 2
    s = jnp.linspace(0.0, 1.0, samples, dtype=coefs.dtype)
    x = h[:, None] * s  # (P, S)
    c = coefs
    # vertex of the quadratic part of q' (exact for cubic pieces), per joint
    c2, c3 = c[:, 2], c[:, 3]
    xv = jnp.clip(safe_div(-c2, 3.0 * jnp.abs(c3)) * jnp.sign(c3), 0.0, h[:, None])  # (P, d)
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
    vk = jnp.minimum(safe_div(vmax, m1), jnp.sqrt(safe_div(amax, m2)))
    vk = jnp.minimum(vk, jnp.cbrt(safe_div(jmax, m3)))
    return jnp.clip(jnp.min(vk, axis=-1) * (1.0 - 1e-9), TINY, BIG)


def limit_consts(B: Array) -> tuple[Array, ...]:
    """The speed-independent parts of ``speed_limits`` of cells with bounds B (..., 5, d):
    q'+, q'-, q''+, q''-, |q'''|, 3 max|q''| and the reciprocals of q'+, q'-, max|q'|,
    3 max|q''| (0 where the bound is 0), each (..., d). (Divisions cost several
    multiply-adds on CPU; the limits then divide by the speed only.)"""
    p1, n1, p2, n2, m3 = (B[..., i, :] for i in range(5))
    m23 = 3.0 * jnp.maximum(p2, n2)
    rec = lambda x: jnp.where(x > 0, 1.0 / jnp.where(x > 0, x, 1.0), 0.0)  # noqa: E731
    return p1, n1, p2, n2, m3, m23, rec(p1), rec(n1), rec(jnp.maximum(p1, n1)), rec(m23)


def speed_limits(B: Array | tuple, U: Array, vmax: Array, amax: Array, jmax: Array,
                 cjc: Array) -> Limits:
    """Path acceleration and jerk limits (...,) for speeds <= U (...,); B (..., 5, d) or
    its ``limit_consts`` (computed once for calls on the same cells at other speeds).

    Accelerating (ldd in [0, A]): q'+ A + q''+ U^2 <= amax and q'- A + q''- U^2 <= amax;
    decelerating swaps q'+ and q'-. Jerk: |q'| J + 3 |q''| U A + |q'''| U^3 <= jmax with
    r = jmax - |q'''| U^3: A is also capped by 3 |q''| U A <= cjc r, and J takes what is
    left, J = min_k (r - 3 |q''| U A) / |q'| (per direction). At a lower speed every
    term is smaller, so the limits at U hold at every lower speed. (Quotients are
    products with reciprocals: within an ulp or two of the divisions.)
    """
    C = B if isinstance(B, tuple) else limit_consts(B)
    p1, n1, p2, n2, m3, m23, ip1, in1, im1, im23 = C
    Uc = U[..., None]
    U2 = Uc**2
    jr = jmax - m3 * Uc**3
    iu = im23 * jnp.where(Uc > 0, 1.0 / jnp.where(Uc > 0, Uc, 1.0), 0.0)
    ja = jnp.where(iu > 0, cjc * jr * iu, BIG)
    rp, rn = amax - p2 * U2, amax - n2 * U2
    mU = m23 * Uc
    neg = (rp < 0) | (rn < 0)
    out = []
    for i1, i2 in ((ip1, in1), (in1, ip1)):
        ak = jnp.minimum(jnp.minimum(jnp.where(i1 > 0, rp * i1, BIG),
                                     jnp.where(i2 > 0, rn * i2, BIG)), ja)
        A = jnp.clip(jnp.min(jnp.where(neg, 0.0, ak), axis=-1), TINY, BIG)
        left = jnp.maximum(jr - mU * A[..., None], 0.0)
        J = jnp.clip(jnp.min(jnp.where(im1 > 0, left * im1, BIG), axis=-1), TINY, BIG)
        out += [A, J]
    return Limits(*out)


TABLE = 20  # speed levels of the limit tables of improved MSRS (static)


RATIO = 0.965 ** 2  # geometric spacing of the table levels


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


def level(grid: Array, u: Array) -> Array:
    """Index of the smallest table speed >= u (...,) (0 above the grid's top)."""
    return jnp.clip(jnp.sum(grid >= u[..., None], axis=-1) - 1, 0, grid.shape[0] - 1)
