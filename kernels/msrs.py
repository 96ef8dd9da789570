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
   smallest of the chunk's cells at a level, ``trials``), accepted when every cell
   keeps its own limits at the speeds it actually sees (closed-form position at which
   the S-curve passes a speed, ``scurve_pos``; ``admits``). The highest speed at which
   a cell admits a trial comes from its bounds (``admit_speed``: closed form for the
   acceleration limits, NEWTON steps and a chord for the jerk cubic, a rigorous lower
   bound of the exact speed); until 2026-12-21 it was the highest of the 40 table
   levels whose limits cover the trial, which quantised it (mean gain on the 50
   benchmark paths 2.611 % then, 3.874 % exact with the settings of then). The trials
   and these speeds depend on the caps only and are computed before the pass scans; a
   step also takes the original passes' step from the same node, so the speeds are >=
   the original passes' ones, which the same scans also compute. ``chunk_merge``: a
   dynamic programme picks the fastest split into single cells (one spline each) and
   chunks of 2..MERGE cells (one spline each, same trials and check; its states come
   from an associative min-plus scan, the traceback from pointer doubling: log P
   depth), every node at the chunk passes' speed or at the original passes' one (the
   switch between them only at nodes where the two are equal). The chunk passes'
   speeds alone need not have a split: a chunk that set a node speed in the forward
   pass may start below its speed of then after the backward pass. Until 2026-12-21
   the merge took them alone and a path without a split kept the original plan; the
   longer the path the likelier that was (random 20-point paths: 8 of 20 gained
   nothing, mean gain 1.86 %, now 2.86 %; 50-point paths 0.98 % -> 2.60 %; the 50
   benchmark paths 2.83 % -> 3.02 %).
   ``rounds`` (default 0) adds greedy merge rounds (``merge_scan``: limits of the
   merged cells at the top speed) with node speeds recomputed on the groups. The result
   is kept only when it fits and is faster than the original plan on the unsplit cells,
   so improved is never slower than original (the thesis adjusts the accelerations at
   the nodes of monotone sections by trial and error; here the trials are the table
   levels and the adjustment is the pass and the dynamic programme).

Files: msrs_profile (steps 1-2, speed tables), msrs_scurve (1-D S-curve closed forms),
msrs_passes (node speed passes, chunk tables and checks), msrs_merge (chunk merge, greedy
rounds), msrs_law (peaks, time law, sampled check); this module assembles the plans.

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
from jaxdex.kernels.msrs_law import (  # noqa: F401  (re-exported)
    Peaks,
    Plan,
    Spl,
    TimeLaw,
    best_peak,
    spl_of,
    time_law,
    verify_ratio,
)
from jaxdex.kernels.msrs_merge import chunk_merge, group_cells, merge_scan
from jaxdex.kernels.msrs_passes import (  # noqa: F401  (re-exported)
    LEVELS,
    MERGE,
    Chunks,
    chunk_speeds,
    chunk_tables,
    node_speeds,
)
from jaxdex.kernels.msrs_profile import (  # noqa: F401  (re-exported)
    BIG,
    CellLimits,
    Limits,
    derivative_bounds,
    speed_cap,
    speed_grid,
    speed_limits,
    speed_table,
)
from jaxdex.kernels.msrs_scurve import reach, scurve_dist, scurve_time  # noqa: F401


class MSRSParams(NamedTuple):
    """Tunable scalars: node (node speed cap as a fraction of the cell caps), cjc (share of
    the jerk budget left after m3 U^3 that the 3 q'' ld ldd term may use)."""

    node: Array
    cjc: Array


def default_params(dtype=jnp.float64) -> MSRSParams:
    """Default parameters (tuned on seeds 100-111 of the benchmark generator,
    benchmarks/msrs.py; the benchmark itself uses seeds 0-49)."""
    return MSRSParams(jnp.asarray(1.0, dtype), jnp.asarray(0.5, dtype))


class PlanInfo(NamedTuple):
    """time_original, time (chosen), max_ratio (sampled joint-limit ratio, NaN unless
    verify), feasible (start speed kept and every spline fits), shrunk (always False)."""

    time_original: Array
    time: Array
    max_ratio: Array
    feasible: Array
    shrunk: Array


def _select(c: Array, a, b):
    return jax.tree.map(lambda x, y: jnp.where(c, x, y), a, b)


def _levels(cl: CellLimits, ncap: Array, lims: tuple, cjc: Array) -> tuple[Array, Limits]:
    """Speed levels of the node passes: U (P, K) (``LEVELS`` of the larger node cap of
    each cell) and the cell limits at them, Limits (P, K)."""
    U = jnp.maximum(ncap[:-1], ncap[1:])[:, None] * jnp.asarray(LEVELS, cl.h.dtype)
    return U, speed_limits(cl.B[:, None], U, *lims, cjc)


def _plan_of(w: Array, cl: CellLimits, lam: Array, lims: tuple, cjc: Array,
             tab: Limits, table: tuple | None = None, levels: tuple | None = None) -> Plan:
    pk = best_peak(w[:-1], w[1:], cl, lims, cjc, table=table, levels=levels)
    return Plan(w, cl, lam, pk, jnp.sum(pk.time), jnp.all(pk.fits), tab)


def _node_caps(cl: CellLimits, stops: Array, w0: Array, params: MSRSParams) -> Array:
    """Node speed caps (P+1,): ``node`` * the smaller cap of the two cells, 0 at stops,
    w0 at the start when w0 > 0."""
    V = cl.V
    ncap = params.node * jnp.minimum(jnp.concatenate([V[:1], V]), jnp.concatenate([V, V[-1:]]))
    ncap = jnp.where(stops, 0.0, ncap)
    return ncap.at[0].set(jnp.where(w0 > 0, w0, 0.0))


def _original(breaks, cl: CellLimits, stops, w0, lims: tuple, params: MSRSParams) -> Plan:
    """Original MSRS on cells cl."""
    ncap = _node_caps(cl, stops, w0, params)
    U, L = _levels(cl, ncap, lims, params.cjc)
    return _plan_of(node_speeds(cl.h, L, U, ncap, w0), cl, breaks, lims, params.cjc,
                    Limits(*([jnp.zeros((0,))] * 4)), levels=(U, L))


def _improved(breaks, cl: CellLimits, stops, w0, rounds: int, lims: tuple,
              params: MSRSParams) -> Plan:
    """Improved MSRS on cells cl: the chunk merge (``chunk_merge``) on the node speeds
    of ``chunk_speeds`` and of the original passes, then ``rounds`` greedy rounds; the
    caller compares the result with the original plan."""
    grid = speed_grid(cl.V)
    tab = speed_table(cl.B, grid, lims, params.cjc)  # (P, K)
    ncap = _node_caps(cl, stops, w0, params)
    lev = _levels(cl, ncap, lims, params.cjc)
    G = cl.h.shape[0]
    gridG = jnp.broadcast_to(grid, (G, grid.shape[0]))

    def one_round(state):
        cur, ccap, cstop, best = state
        flags = merge_scan(cur.w, cur.cl, cur.tab, grid, cur.pk.time, cstop)
        gw, gcl, gtab, glam, gcap, gstop = group_cells(flags, cur.w, cur.cl, cur.tab, cur.lam,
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
    up = chunk_tables(tab, cl, inner, True, False, MERGE, lims)
    dn = chunk_tables(tab, cl, inner, False, True, MERGE, lims)

    wc, wo = chunk_speeds(up, dn, grid, ncap, w0, cl.h, lev[1], lev[0])
    # the single-cell splines c -> c and o -> o (c: the chunk passes' node speeds, o: the
    # original passes' ones) in one batched peak search; the merge switches between c and
    # o only at nodes where the two speeds are equal, where these are the splines of the
    # switch (peak searches for switches between unequal speeds as well: mean gain on the
    # 50 benchmark paths 3.091 % instead of 3.020 %, for +21 % single-path and +27 % batch
    # time instead of +5 % and +20 %)
    pk = jax.vmap(lambda a, b: best_peak(a, b, cl, lims, params.cjc, levels=lev))(
        jnp.stack([wc[:-1], wo[:-1]]), jnp.stack([wc[1:], wo[1:]]))
    pk = pk._replace(time=jnp.where(pk.fits, pk.time, BIG))
    run = _run_plan(pk, wc, wo, cl, tab, grid, breaks, ncap, stops, up, dn)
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


def _run_plan(singles: Peaks, wc: Array, wo: Array, cl: CellLimits, tab: Limits,
              grid: Array, breaks: Array, ncap: Array, stops: Array, up: Chunks,
              dn: Chunks):
    """The plan of ``chunk_merge``: its chunks merged into single splines, each node at
    the chunk passes' speed wc or the original passes' one wo (P+1,); singles (2, P):
    the single-cell splines c -> c and o -> o."""
    flags, opt, gtop, gA, gJ, gT, merged, end = chunk_merge(wc, wo, singles, up, dn, grid)
    gw, gcl, gtab, glam, gcap, gstop = group_cells(flags, jnp.where(opt, wo, wc), cl, tab,
                                                   breaks, ncap, stops)
    G = flags.shape[0]
    fid = jnp.cumsum(flags) - 1
    valid = jnp.arange(G) <= fid[-1]
    fc = jnp.where(valid, jax.ops.segment_min(jnp.arange(G), fid, num_segments=G), 0)
    one = jax.tree.map(lambda x: jnp.take_along_axis(x[:, fc], end[None], 0)[0], singles)
    sel = lambda x, y: jnp.where(merged, x, y)  # noqa: E731
    o = one.lim
    pk = Peaks(sel(gtop, one.peak),
               Limits(sel(gA, o.Au), sel(gJ, o.Ju), sel(gA, o.Ad), sel(gJ, o.Jd)),
               jnp.where(valid, sel(gT, one.time), 0.0),
               jnp.where(merged, True, one.fits) | ~valid)
    return Plan(gw, gcl, glam, pk, jnp.sum(pk.time), jnp.all(pk.fits), gtab), gcap, gstop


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
    best, fits = spl_of(orig, G), orig.fits
    if mode == "improved":
        rb, rc, rs = refine(breaks, coefs, stops)
        imp = _improved(rb, _cells(rb, rc, lims, samples), rs, w0, rounds, lims, params)
        # a margin over rounding: the law's piece durations need not sum to the bit
        # to the spline times, so a tie could come out slower than original
        use = imp.fits & (imp.time < orig.time * (1 - 1e-12))
        best = _select(use, spl_of(imp, G), best)
        fits = jnp.where(use, imp.fits, orig.fits)
    law = time_law(best)
    ratio = (verify_ratio(law, breaks, coefs, *lims) if verify
             else jnp.asarray(jnp.nan, dtype))
    feasible = (best.w[0] >= w0 * (1 - 1e-9)) & fits
    return law, PlanInfo(orig.time, law.duration, ratio, feasible, jnp.zeros((), bool))
