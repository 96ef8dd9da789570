"""MSRS node speed passes: the original forward / backward passes (one cell per step)
and the chunk passes of improved MSRS (steps spanning 1..MERGE cells), with the chunk
tables and the per-cell admission check they share with the chunk merge."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array
from jaxdex.kernels.msrs_profile import BIG, TINY, UNROLL, CellLimits, Limits, level
from jaxdex.kernels.msrs_scurve import cbrt_up, scan_consts, scan_reach, scurve_pos

LEVELS = (1.0, 0.95, 0.9, 0.85, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2, 0.1)


def best_level(U: Array, r: Array) -> Array:
    """The speed of a pass step before its cap: max_k min(U_k, r_k), r (..., K) the reach
    with the limits of level k, valid up to U_k."""
    return jnp.max(jnp.minimum(U, r), axis=-1)


def pass_step(w: Array, h: Array, A: Array, J: Array, U: Array, cap: Array,
              consts: tuple) -> Array:
    """One step of the node passes: the speed (capped by cap) reached from w over a cell
    of length h (K,), the best of min(U_k, reach with the limits A_k, J_k valid up to
    U_k) (``best_level``); consts: ``scan_consts(h, A, J)`` (computed before the scan)."""
    return jnp.minimum(cap, best_level(U, scan_reach(w, h, A, J, consts)))


def node_speeds(h: Array, lim: Limits, top: Array, ncap: Array, w0: Array) -> Array:
    """Forward (up limits) / backward (down limits) passes: node speeds w (P+1,) with
    w_0 = min(w0, ncap_0), w_P = 0. lim (P, K): limits of each cell valid at speeds up
    to top (P, K) (speed levels); a step takes the best level, min(top, reach). The
    speed-independent parts of reach come before the scans (``scan_consts``, ``scan_reach``:
    jnp.cbrt is a scalar library call per element on XLA CPU; each Newton step is a
    fusion of its own)."""

    def step(w, xs):
        h, A, J, U, cap, *rc = xs
        wn = pass_step(w, h, A, J, U, cap, tuple(rc))
        return wn, wn

    hk = jnp.broadcast_to(h[:, None], lim.Au.shape)
    rcu = scan_consts(hk, lim.Au, lim.Ju)
    rcd = scan_consts(hk, lim.Ad, lim.Jd)
    w_start = jnp.minimum(w0, ncap[0])
    _, wf = jax.lax.scan(step, w_start, (hk, lim.Au, lim.Ju, top, ncap[1:], *rcu), unroll=UNROLL)
    wf = jnp.concatenate([w_start[None], wf])
    end = jnp.zeros((), h.dtype)
    _, wb = jax.lax.scan(step, end, (hk, lim.Ad, lim.Jd, top, wf[:-1], *rcd), reverse=True,
                         unroll=UNROLL)
    return jnp.concatenate([wb, end[None]])


MERGE = 4  # improved MSRS: most cells in one spline (static)


TRIALS = (0, 1, 3)  # trial levels: table levels below a chunk's top (static; (0, 2, 4)
# had 2.875 % mean gain on the 50 benchmark paths but none on configs/paths/spline6.toml,
# whose chunk-pass speeds then had no plan; (0, 1, 3) 2.817 % and 6.36 % there)


class Chunks(NamedTuple):
    """The chunks of 1..M cells at each cell i (P,) (see ``chunk_tables``)."""

    A: Array  # (P, M, K) smallest cell limits of the chunk at each table level
    J: Array
    H: Array  # (P, M) length
    Vm: Array  # (P, M) smallest cell cap
    ok: Array  # (P, M) inside the path, no stop or empty cell inside
    x: Array  # (P, M, M) distance from the slow end to the far side of cell j
    cC: tuple  # ``admit_consts`` (each (d, M, P), cells last) of the cell at offset j
    #            from i (q'+ / q'- swapped for decelerating chunks, so that ``admit_from``
    #            reads them as accelerating)
    cV: Array  # (M, P) its cap
    amax: Array  # (d,) joint limits
    jmax: Array


def chunk_tables(tab: Limits, cl: CellLimits, inner: Array, up: bool, ahead: bool,
                 M: int, lims: tuple) -> Chunks:
    """Tables of the chunks of 1..M cells that end at cell i (``ahead``: start at i).

    tab (P, K) cell tables; inner (P,) bool: the node after cell i may be crossed with
    non-zero path acceleration; up: accelerating (Au, Ju) or decelerating (Ad, Jd)
    limits. x: the slow end is the node away from cell i, except for decelerating
    chunks that end at i (slow end: node i+1). lims: (vmax, amax, jmax) (d,)."""
    tA, tJ = (tab.Au, tab.Ju) if up else (tab.Ad, tab.Jd)
    P = tA.shape[0]
    ar = jnp.arange(P)
    C = admit_consts(cl.B)  # (d, P) each; decelerating: q'+ and q'- swapped
    C = C if up else (C[1], C[0], *C[2:])
    sC, sV = [C], [cl.V]
    A, J, H, Vm, ok = [tA], [tJ], [cl.h], [cl.V], [cl.h > 0]
    for m in range(1, M):
        c = ar + m if ahead else ar - m
        sh = lambda a, m=m: shift(a, m, ahead)  # noqa: E731  a[clip(c)]
        # the node between c and the chunk (ahead: inner[c - 1]; it differs from
        # inner[clip(c) - 1] only where c >= P, outside the path)
        link = shift(inner, m - 1, True) if ahead else sh(inner)
        sC.append(tuple(shift(x, m, ahead, axis=-1) for x in C))
        sV.append(sh(cl.V))
        hc = sh(cl.h)
        A.append(jnp.minimum(A[-1], sh(tA)))
        J.append(jnp.minimum(J[-1], sh(tJ)))
        H.append(H[-1] + hc)
        Vm.append(jnp.minimum(Vm[-1], sV[-1]))
        ok.append(ok[-1] & (c >= 0) & (c < P) & link & (hc > 0))
    st = lambda xs: jnp.stack(xs, axis=1)  # noqa: E731
    H = st(H)
    Hz = jnp.concatenate([jnp.zeros((P, 1), H.dtype), H[:, :-1]], axis=1)  # (P, M)
    x = H[:, :, None] - Hz[:, None, :] if (ahead or up) else jnp.broadcast_to(
        H[:, None, :], (P, M, M))
    cC = tuple(jnp.stack(xs, axis=1) for xs in zip(*sC, strict=True))  # (d, M, P)
    return Chunks(st(A), st(J), H, st(Vm), st(ok), x, cC, jnp.stack(sV), lims[1], lims[2])


def shift(a: Array, m: int, ahead: bool, axis: int = 0) -> Array:
    """a[clip(i + m, 0, P - 1)] (ahead) or a[clip(i - m, 0, P - 1)] along an axis of P
    (default 0) by static slices (a gather with these constant indices was the costliest
    op of a vmapped batch)."""
    a = jnp.moveaxis(a, axis, 0)
    P = a.shape[0]
    m = min(m, P)
    if m == 0:
        out = a
    elif ahead:
        out = jnp.concatenate([a[m:], jnp.broadcast_to(a[-1:], (m,) + a.shape[1:])])
    else:
        out = jnp.concatenate([jnp.broadcast_to(a[:1], (m,) + a.shape[1:]), a[:P - m]])
    return jnp.moveaxis(out, 0, axis)


def trials(tA: Array, tJ: Array, grid: Array, top: Array):
    """Trial limits A, J (..., M, T) and levels k of chunks (..., M) with top speeds top
    (..., M): the chunk tables tA, tJ (..., M, K) (``Chunks.A``, ``Chunks.J``) at
    TRIALS levels below the level of top."""
    K = grid.shape[0]
    k = jnp.minimum(level(grid, top)[..., None] + jnp.asarray(TRIALS), K - 1)
    return (jnp.take_along_axis(tA, k, -1), jnp.take_along_axis(tJ, k, -1), k)


def chunk_cells(cC: tuple, cV: Array) -> tuple:
    """The cells of the chunks of m + 1 cells, m < M: per m the ``admit_consts`` of the
    cells at offsets 0..m, each (d, m + 1, P), and their caps (m + 1, P), from those of
    offsets 0..M-1, cC (d, M, P) and cV (M, P) (``Chunks``; the input of ``_umax``).
    The cells are laid out last: with P the minor axis the per-trial arithmetic of
    ``_umax`` is elementwise on contiguous rows (on (..., d) rows XLA CPU ran it about 4x
    slower); the consts are computed once per cell and shifted, not per offset."""
    C, V = jax.lax.optimization_barrier((cC, cV))
    return tuple((tuple(x[:, :m + 1] for x in C), V[:m + 1]) for m in range(V.shape[0]))


NEWTON = 1  # Newton steps of ``admit_speed`` (static; the chord after 1 / 2 / 3 / 4 steps
# was up to 5.4 / 0.25 / 5e-4 / 2e-9 % below the exact speed on a test path; mean gain on
# the 50 benchmark paths with TABLE 40, TRIALS (0, 2, 5, 9): 3.445 % with 1, 3.325 % with
# 2 or 3: the chunk and trial choices are discrete)


def admit_consts(B: Array) -> tuple:
    """p1, n1, 1/p2, 1/n2, m1, 3 m2, m3, 1/m3, 1/(3 m2), each (d, ...), of bounds B
    (..., 5, d) (1/0 = inf): what ``admit_from`` needs of a cell, joints first."""
    p1, n1, p2, n2, m3 = (jnp.moveaxis(B[..., i, :], -1, 0) for i in range(5))
    m1, m2 = jnp.maximum(p1, n1), 3.0 * jnp.maximum(p2, n2)
    rec = lambda x: jnp.where(x > 0, 1.0 / jnp.where(x > 0, x, 1.0), jnp.inf)  # noqa: E731
    return p1, n1, rec(p2), rec(n2), m1, m2, m3, rec(m3), rec(m2)


def admit_from(C: tuple, V: Array, A: Array, J: Array, amax: Array, jmax: Array,
               newton: int = NEWTON) -> Array:
    """``admit_speed`` of cells given by their ``admit_consts`` C (each (d, ...)), per
    joint on (...) arrays (no reduction over a minor joint axis)."""
    d = C[0].shape[0]
    ia = jnp.where(A > 0, 1.0 / jnp.where(A > 0, A, 1.0), BIG)
    per = []
    u2 = cm = cb = bad = None
    for q in range(d):
        p1, n1, ip2, in2, m1, m23, m3, im3, i3m2 = (x[q] for x in C)
        ra, rb = amax[q] - p1 * A, amax[q] - n1 * A
        t = jnp.minimum(jnp.where(ip2 < jnp.inf, jnp.maximum(ra, 0.0) * ip2, BIG),
                        jnp.where(in2 < jnp.inf, jnp.maximum(rb, 0.0) * in2, BIG))
        b, c = m23 * A, jmax[q] - m1 * J
        # a trial at a cell's own limit leaves ra = -rounding: only a clear excess rejects
        bq = (jnp.minimum(ra, rb) < -1e-12 * amax[q]) | (c <= 0)
        tm = jnp.where(im3 < jnp.inf, c * im3, BIG)
        tb = jnp.where(b > 0, c * i3m2, BIG)
        if q == 0:
            u2, cm, cb, bad = t, tm, tb, bq
        else:
            u2, cm, cb, bad = (jnp.minimum(u2, t), jnp.minimum(cm, tm), jnp.minimum(cb, tb),
                               bad | bq)
        per.append((m3, b, c))
    # one start for every joint: the smallest of their upper bounds (any start > 0 gives a
    # rigorous result below; a lower one is tighter for the joints it is above)
    u = jnp.minimum(jnp.minimum(jnp.sqrt(u2), cbrt_up(jnp.maximum(cm, TINY))),
                    jnp.minimum(jnp.where(cb < BIG, cb * ia, BIG), V))
    u = jnp.where(bad, 0.0, u)
    out = None
    for m3, b, c in per:
        v = u
        for _ in range(newton):
            f = (m3 * v * v + b) * v - c
            v = v - jnp.maximum(f, 0.0) / jnp.maximum(3.0 * m3 * v * v + b, 1e-300)
        f = (m3 * v * v + b) * v - c
        v = jnp.where(f > 0, v * (c / (f + c)), v)
        out = v if out is None else jnp.minimum(out, v)
    return jnp.where(bad, 0.0, out) * (1 - 1e-12)


def admit_speed(B: Array, V: Array, A: Array, J: Array, amax: Array, jmax: Array,
                newton: int = NEWTON) -> Array:
    """Highest speed U <= V (...) at which a cell with bounds B (..., 5, d) keeps every
    joint limit under path acceleration in [0, A] and |path jerk| <= J (A, J (...)):
    per joint q'+ A + q''+ U^2 <= amax, q'- A + q''- U^2 <= amax (closed form) and
    m1 J + 3 m2 A U + m3 U^3 <= jmax (a cubic, convex and increasing in U: from a start
    above its root Newton steps stay above it, then the chord from U = 0 gives a speed
    at or below it; from a start below it the start itself is below; so the result is a
    rigorous lower bound of the exact one, not a table level). The start is the
    smallest over the joints of sqrt(acceleration bound), cbrt(c / m3), c / b and V.
    Decelerating motion: B with q'+ / q'- swapped (``Chunks.cC``). (``admit_from`` on
    ``admit_consts``.)"""
    shp = jnp.broadcast_shapes(B.shape[:-2], V.shape, A.shape, J.shape)
    C = admit_consts(jnp.broadcast_to(B, shp + B.shape[-2:]))
    return admit_from(C, V, A, J, amax, jmax, newton)


def _umax(cells: tuple, grid: Array, A: Array, J: Array, k: Array, amax: Array,
          jmax: Array) -> Array:
    """Per cell of each chunk (M, T, Mj, P) (cells last): the highest speed (<= its cap)
    at which the cell admits the trial limits A, J (P, M, T) (``admit_from``; at least
    the trial level's speed grid[k], where every cell of the chunk admits them by
    construction; BIG for offsets outside the chunk). cells: per chunk size m + 1 the
    ``admit_consts`` of its cells and their caps ((d, m + 1, P), (m + 1, P);
    ``chunk_cells``).
    Independent of the speeds, so the passes compute it before their scans. (P last:
    XLA computes a fusion in the order of its output, and the arithmetic here is
    elementwise on contiguous rows only with P the minor axis.)"""
    M = len(cells)
    out = []
    for m, (C, cV) in enumerate(cells):  # chunk of m + 1 cells: its cells j <= m
        a, j_, g = (x[:, m].T[:, None, :] for x in (A, J, grid[k]))  # (T, 1, P)
        u = jnp.minimum(jnp.maximum(admit_from(C, cV, a, j_, amax, jmax), g), cV)
        out.append(jnp.concatenate(  # (T, Mj, P)
            [u, jnp.full((u.shape[0], M - m - 1, u.shape[-1]), BIG, u.dtype)], axis=1))
    return jnp.stack(out)  # (M, T, Mj, P)


def _admits_u(umax: Array, x: Array, v0: Array, v1: Array, A: Array, J: Array) -> Array:
    """The S-curves v0 -> v1 (M, T) with limits A, J keep every cell's own limits: each
    cell j is left (x (M, Mj): distance from the slow end to its far side) before the
    speed passes umax (M, T, Mj) (``_umax`` at one cell; the cells j > m of the chunk
    of m + 1 cells have umax = BIG and pass)."""
    v0_, v1_, A_, J_ = (y[..., None] for y in (v0, v1, A, J))
    return jnp.all(_left_before(umax, x[..., None, :], v0_, v1_, A_, J_), axis=-1)


def _left_before(u: Array, x: Array, v0: Array, v1: Array, A: Array, J: Array) -> Array:
    """Elementwise (broadcast): the S-curve v0 -> v1 with limits A, J has left a cell
    (its far side at distance x from the slow end) before its speed passes u, the
    highest speed the cell admits (or never passes it)."""
    pos = scurve_pos(v0, v1, A, J, jnp.minimum(u, v1))
    return (u >= v1) | (pos >= x * (1 + 1e-12))


def admits(cells: tuple, x: Array, grid: Array, v0: Array, v1: Array, A: Array,
           J: Array, k: Array, amax: Array, jmax: Array) -> Array:
    """The S-curves v0 -> v1 (P, M, T) with trial limits A, J at levels k keep every
    cell's own limits (``_umax`` of cells, the test of ``_admits_u`` with x (P, M, Mj));
    only the cells j <= m of the chunk of m + 1 cells are evaluated, on (T, m + 1, P).
    Returns (M, T, P) (cells last, as computed: a consumer in (P, M, T) order made XLA
    fuse this test into a loop over P-major elements, ~0.5 ms on a 160-cell path)."""
    um = _umax(cells, grid, A, J, k, amax, jmax)  # (M, T, Mj, P)
    out = []
    for m in range(um.shape[0]):
        u = um[m, :, :m + 1]  # (T, m + 1, P)
        v0_, v1_, A_, J_ = (y[:, m].T[:, None, :] for y in (v0, v1, A, J))  # (T, 1, P)
        xm = x[:, m, :m + 1].T  # (m + 1, P)
        lb = _left_before(u, xm, v0_, v1_, A_, J_)  # (T, m + 1, P)
        ok = lb[:, 0]
        for j in range(1, m + 1):  # elementwise, not a reduction: XLA vectorises it on P
            ok = ok & lb[:, j]
        out.append(ok)  # (T, P)
    return jnp.stack(out)  # (M, T, P)


def chunk_speeds(up: Chunks, dn: Chunks, grid: Array, ncap: Array, w0: Array,
                 h: Array, lim: Limits, top: Array) -> tuple[Array, Array]:
    """Node speeds (P+1,) of passes whose steps may span 1..M cells with one S-curve
    (zero path acceleration only at its ends, not at the nodes it crosses).

    up: tables of the accelerating chunks ending at each cell, dn: of the decelerating
    ones starting there (``chunk_tables``). Trial limits of a chunk: the smallest of its
    cells at a table level at or below the largest speed it may reach. A step reaches
    the best of min(grid_k, reach) (every cell admits level k up to grid_k) and the
    uncapped reach when every cell keeps its own limits at the speeds it sees
    (``admits``), and at least the step of the original passes (``pass_step``: h (P,),
    lim, top (P, K) the limits of each cell at its speed levels) from the same node, so
    the result is >= the original passes' speeds node by node; the forward passes are
    capped by ncap, the backward ones by their forward ones. Returns the node speeds and
    those of the original passes (``node_speeds(h, lim, top, ncap, w0)``, to the bit),
    both (P+1,): the scans carry them too, as more lanes of the same reach call (the
    chunk merge falls back to them where the chunk passes' speeds have no plan)."""
    M = up.H.shape[1]

    def passes(ch, cap, start, LA, LJ, reverse, ocap):
        # trials and admitted speeds depend on the caps only: computed for all cells
        # before the scan, which keeps only the speed-dependent part
        A, J, k = trials(ch.A, ch.J, grid, jnp.minimum(cap[:, None], ch.Vm))  # (P, M, T)
        um = _umax(chunk_cells(ch.cC, ch.cV), grid, A, J, k, ch.amax, ch.jmax)

        # one reach call per step for the chunks (M, T), the pass step (L,) and the
        # original passes' step (L,), its speed-independent parts computed here (fewer
        # ops per scan step: single-path latency is per-op overhead)
        T_, L = A.shape[-1], LA.shape[-1]
        n = M * T_
        fl = lambda a, b: jnp.concatenate(  # noqa: E731
            [a.reshape(a.shape[0], n)] + [jnp.broadcast_to(b, (b.shape[0], L))] * 2, axis=1)
        d_all = fl(jnp.broadcast_to(ch.H[..., None], A.shape), h[:, None])
        A_all, J_all = fl(A, LA), fl(J, LJ)
        rc = scan_consts(d_all, A_all, J_all)

        def step(carry, xs):  # hist[m]: speed at the far node of the chunk of m+1 cells
            hist, wo = carry
            Vm, ok, x, A, J, gk, i, ci, oi, ui, da, Aa, Ja, rc = xs
            hs = jnp.broadcast_to(hist[:, None], A.shape)
            r = scan_reach(jnp.concatenate([hs.reshape(-1), jnp.full((L,), hist[0]),
                                            jnp.full((L,), wo)]), da, Aa, Ja, rc)
            v = jnp.minimum(r[:n].reshape(A.shape), Vm[:, None]) * (1 - 1e-9)
            good = _admits_u(jax.lax.dynamic_index_in_dim(um, i, 3, False), x, hs, v, A, J)
            v = jnp.where(good, v, jnp.minimum(v, gk))
            bi = best_level(ui, r[n:n + L])  # pass_step(hist[0], .., BIG)
            wn = jnp.minimum(ci, jnp.maximum(bi, jnp.max(jnp.where(ok[:, None], v, 0.0))))
            won = jnp.minimum(oi, best_level(ui, r[n + L:]))  # pass_step(wo, ..)
            return (jnp.concatenate([wn[None], hist[:-1]]), won), (wn, won)

        h0 = jnp.zeros((M,), h.dtype).at[0].set(start)
        xs = (ch.Vm, ch.ok, ch.x, A, J, grid[k], jnp.arange(A.shape[0]), cap, ocap, top,
              d_all, A_all, J_all, rc)
        return jax.lax.scan(step, (h0, start), xs, reverse=reverse, unroll=UNROLL)[1]

    ws = jnp.minimum(w0, ncap[0])
    wf, of = passes(up, ncap[1:], ws, lim.Au, lim.Ju, False, ncap[1:])
    wf, of = (jnp.concatenate([ws[None], x]) for x in (wf, of))
    end = jnp.zeros((1,), h.dtype)
    wb, ob = passes(dn, wf[:-1], end[0], lim.Ad, lim.Jd, True, of[:-1])
    return jnp.concatenate([wb, end]), jnp.concatenate([ob, end])
