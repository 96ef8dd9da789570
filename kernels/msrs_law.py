"""MSRS time law: the spline of each cell (peak search), the constant-jerk pieces of
lambda(t) and the sampled limit check (trajectories are sampled on the host:
jaxdex.msrs.Trajectory.sample)."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array
from jaxdex.kernels.msrs_profile import (
    BIG,
    CellLimits,
    Limits,
    eval_path,
    limit_consts,
    speed_limits,
    table_lookup,
)
from jaxdex.kernels.msrs_scurve import scurve_dist, scurve_time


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

    C = limit_consts(cl.B) if table is None else None  # hoisted out of the bisection

    def limits_at(w):
        if table is None:
            return speed_limits(C, w, *lims, cjc)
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


class Plan(NamedTuple):
    w: Array  # (G+1,) node speeds
    cl: CellLimits  # (G,)
    lam: Array  # (G+1,)
    pk: Peaks  # (G,)
    time: Array  # ()
    fits: Array  # () bool
    tab: Limits  # (G, K) speed tables (improved only; the cell tables for original)


class Spl(NamedTuple):
    """What the time law needs of a plan: node speeds (G+1,), cell lengths (G,),
    lambdas (G+1,), peaks."""

    w: Array
    h: Array
    lam: Array
    pk: Peaks


def spl_of(plan: Plan, G: int) -> Spl:
    """The splines of a plan, padded with empty slots at the end to G slots."""
    n = G - plan.cl.h.shape[0]
    pad = lambda x, v: jnp.concatenate([x, jnp.full((n,), v, x.dtype)])  # noqa: E731
    pk = plan.pk
    return Spl(pad(plan.w, 0.0), pad(plan.cl.h, 0.0), pad(plan.lam, plan.lam[-1]),
                Peaks(pad(pk.peak, 0.0), Limits(*(pad(x, 1.0) for x in pk.lim)),
                      pad(pk.time, 0.0), pad(pk.fits, True)))


def time_law(plan: Spl) -> TimeLaw:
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
