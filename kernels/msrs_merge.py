"""Improved MSRS merges: the chunk merge (dynamic programme over chunks of cells, by an
associative min-plus scan and a pointer-doubling traceback) and the greedy merge rounds."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array
from jaxdex.kernels.msrs_law import Peaks
from jaxdex.kernels.msrs_passes import Chunks, admits, shift, trials
from jaxdex.kernels.msrs_profile import BIG, UNROLL, CellLimits, Limits, table_lookup
from jaxdex.kernels.msrs_scurve import scurve_dist, scurve_time


def _lmin(a: Limits, b: Limits) -> Limits:
    return Limits(*(jnp.minimum(x, y) for x, y in zip(a, b, strict=True)))


def merge_scan(w: Array, cl: CellLimits, tab: Limits, grid: Array, t: Array, stops: Array):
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


def group_cells(flags: Array, w: Array, cl: CellLimits, tab: Limits, lam: Array, ncap: Array,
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


def _best_split(T: Array, To: Array, Tco: Array, Toc: Array) -> tuple[Array, Array, Array]:
    """Fastest split of P cells into pieces, each node at one of two speeds (option c:
    the chunk passes', option o: the original passes'): chunks of 1..M cells between
    c nodes, T (P, M) time of the chunk of m+1 cells ending at cell i; single cells
    o -> o, c -> o, o -> c, To, Tco, Toc (P,). Returns the predecessor of each state
    of node i+1: pc (P,) in 0..M (m < M: the chunk of m+1 cells from c at node i-m; M:
    from o at node i), po (P,) (0: from o at node i, 1: from c), and whether the best
    split ends at o (node P). The DP state s_i = (c
    times at nodes i, i-1, .., i-M+1, o time at node i) evolves by min-plus products
    with (M+1, M+1) matrices, so the states come from an associative scan (log P depth
    instead of P sequential steps)."""
    P, M = T.shape
    inf = jnp.asarray(jnp.inf, T.dtype)
    r, c = jnp.arange(M + 1)[:, None], jnp.arange(M + 1)[None, :]
    shift_ = jnp.where((r == c + 1) & (r < M), 0.0, inf)
    mats = jnp.broadcast_to(shift_, (P, M + 1, M + 1))
    row0 = jnp.concatenate([T, Toc[:, None]], axis=1)  # c at node i+1
    rowo = jnp.full((P, M + 1), inf, T.dtype).at[:, 0].set(Tco).at[:, M].set(To)
    mats = mats.at[:, 0, :].set(row0).at[:, M, :].set(rowo)  # s_{i+1} = mats_i (x) s_i

    def mul(a, b):  # b after a: (b (x) a)[r, c] = min_k b[r, k] + a[k, c]
        return jnp.min(b[..., :, :, None] + a[..., None, :, :], axis=-2)

    pre = jax.lax.associative_scan(mul, mats)  # (P, M+1, M+1): s_{i+1} = pre_i (x) s_0
    s0 = jnp.full((M + 1,), inf, T.dtype).at[0].set(0.0).at[M].set(0.0)
    states = jnp.concatenate([s0[None], jnp.min(pre[:-1] + s0, axis=-1)])  # (P, M+1): s_i
    pc = jnp.argmin(states + row0, axis=-1)
    po = jnp.argmin(jnp.stack([states[:, M] + To, states[:, 0] + Tco], axis=-1), axis=-1)
    last = jnp.min(pre[-1] + s0, axis=-1)  # s_P
    return pc, po, last[M] < last[0]


def _chunk_starts(pc: Array, po: Array, end_o: Array, M: int) -> tuple[Array, Array]:
    """Traceback of ``_best_split``: first-cell flags (P,) of the pieces of the best
    split of all P cells and the option of each node (P+1,) bool (True: o; meaningful
    where a piece starts or ends), by pointer doubling over the 2 (P+1) states (log P
    gathers instead of a reverse walk). end_o: the best split ends at o."""
    P = pc.shape[0]
    ar = jnp.arange(P)
    # state 2 n + opt (opt 1: o) -> its predecessor state; node 0's states are roots
    pred_c = jnp.where(pc < M, 2 * (ar - jnp.minimum(pc, M - 1)), 2 * ar + 1)
    pred_o = jnp.where(po == 0, 2 * ar + 1, 2 * ar)
    nx = jnp.concatenate([jnp.zeros((2,), ar.dtype),
                          jnp.stack([pred_c, pred_o], axis=1).reshape(-1)])
    L = max(1, int(P).bit_length())
    tabs = [nx]
    for _ in range(L - 1):
        tabs.append(tabs[-1][tabs[-1]])
    n = jnp.arange(1, P + 1)
    x0 = 2 * P + end_o.astype(ar.dtype)
    x = jnp.full((P,), x0)
    for k, t in enumerate(tabs):  # x = nx^n (x0), n = 1..P: the states on the way back
        x = jnp.where((n >> k) & 1, t[x], x)
    on = jnp.zeros((2 * P + 2,), bool).at[x].set(True).at[x0].set(True).reshape(P + 1, 2)
    return (on[:, 0] | on[:, 1])[:P], on[:, 1]


def chunk_merge(w: Array, wo: Array, singles: Peaks, up: Chunks, dn: Chunks,
                grid: Array):
    """Improved MSRS: merge chunks of consecutive cells into one spline.

    A chunk (cells f..i, 2 <= size <= M, no stop inside) gets one spline from w_f to
    w_{i+1} (w (P+1,): the chunk passes' node speeds), accelerating (decelerating) at
    once and cruising at its top speed, so the path acceleration no longer returns to
    zero at the nodes inside it. Trial limits (A, J): the smallest of the chunk's cells
    at a table level (``trials``); valid when every cell keeps its *own* limits at the
    speeds it sees (``admits``; decelerating chunks are checked time-reversed). A
    dynamic programme (``_best_split``, an associative min-plus scan; traceback
    ``_chunk_starts``) then splits the path into valid chunks and single cells with the
    least total time, every node at the chunk passes' speed or at the original passes'
    one (wo (P+1,)): singles (2, P), the single-cell splines c -> c and o -> o (time BIG
    where they do not fit); a single cell switches between c and o only from a node
    where the two speeds are equal, so its spline is the one of the option at its end.
    The chunk passes' speeds need not have a split (a chunk that
    set a node speed in the forward pass may start below its speed of then after the
    backward pass); the original passes' ones have one of single cells (where the
    original plan on these cells fits), so on a long path the improved plan falls back
    to them only around such places, not everywhere. up, dn:
    ``chunk_tables`` tables (accelerating chunks ending at each cell, decelerating ones
    starting there). Returns new-group flags (P,), node options (P+1,) (True: the
    original passes' speed) and per group slot: peak, limits, time, merged (bool) and
    the option at the end of its first cell (int; a group of one cell: its spline is
    singles[that]).
    """
    P, M = up.H.shape
    ar = jnp.arange(P)
    # f = max(i - m, 0): the first cell of the chunk of m+1 cells ending at i (static
    # slices, not gathers); g: the decelerating chunks (starting at f) ending at i
    f = lambda a: jnp.stack([shift(a, m, False) for m in range(M)], axis=1)  # noqa: E731
    g = lambda a: jnp.stack([shift(a[:, m], m, False) for m in range(M)], axis=1)  # noqa: E731
    ws, we = f(w[:-1]), jnp.broadcast_to(w[1:, None], (P, M))
    rise = we >= ws
    lo, top = jnp.minimum(ws, we), jnp.maximum(ws, we)
    sel = lambda a, b: jnp.where(  # noqa: E731
        rise.reshape(rise.shape + (1,) * (a.ndim - 2)), a, b)
    A, J, k = trials(sel(up.A, g(dn.A)), sel(up.J, g(dn.J)), grid, top)  # (P, M, T)
    # the cells of the chunk of m+1 cells ending at i: up.c*[i, :m+1] (rising) or those
    # of the decelerating chunk starting at i - m, dn.c*[i - m, :m+1]
    # (the cells are last in cC (d, M, P) and cV (M, P))
    sel_c = lambda u, d, m: jnp.where(  # noqa: E731
        rise[:, m], u[..., :m + 1, :], shift(d[..., :m + 1, :], m, False, axis=-1))
    cells = tuple(jax.lax.optimization_barrier(
        (tuple(sel_c(u, d, m) for u, d in zip(up.cC, dn.cC, strict=True)),
         sel_c(up.cV, dn.cV, m))) for m in range(M))
    lo_, top_ = (jnp.broadcast_to(y[..., None], A.shape) for y in (lo, top))
    ok = admits(cells, sel(up.x, g(dn.x)), grid, lo_, top_, A, J, k, up.amax, up.jmax)
    # the chunk times in (M, T, P), the order of ``admits`` (cells last)
    c3 = lambda a: jnp.transpose(a, (1, 2, 0))  # noqa: E731  (P, M, T) -> (M, T, P)
    c2 = lambda a: a.T[:, None, :]  # noqa: E731  (P, M) -> (M, 1, P)
    At, Jt, lot, topt, md = c3(A), c3(J), c2(lo), c2(top), c2(up.H)
    dist = scurve_dist(lot, topt, At, Jt)
    T = scurve_time(topt - lot, At, Jt) + jnp.where(
        topt > 0, (md - dist) / jnp.where(topt > 0, topt, 1.0), BIG)
    T = jnp.where(ok & (dist <= md) & c2(up.ok), T, BIG)  # (M, T, P)
    kb = jnp.argmin(T, axis=1)[:, None, :]  # (M, 1, P)
    take = lambda a: jnp.take_along_axis(a, kb, 1)[:, 0].T  # noqa: E731  (P, M)
    Tc, To = singles.time
    Tm = take(T).at[:, 0].set(Tc)  # (P, M): chunk of size m+1 ends at i
    Am, Jm = take(At), take(Jt)  # (size 1: the caller takes singles)

    eq = w[:-1] == wo[:-1]
    pc, po, end_o = _best_split(Tm, To, jnp.where(eq, To, BIG), jnp.where(eq, Tc, BIG))
    start, opt = _chunk_starts(pc, po, end_o, M)
    # per group slot: the piece that starts there ends at the next start - 1
    gid = jnp.cumsum(start) - 1
    valid = ar <= gid[-1]
    last = jnp.where(valid, jax.ops.segment_max(ar, gid, num_segments=P), 0)
    first = jnp.where(valid, jax.ops.segment_min(ar, gid, num_segments=P), 0)
    mi = jnp.clip(last - first, 0, M - 1)
    pick = lambda x: jnp.take_along_axis(x[last], mi[:, None], 1)[:, 0]  # noqa: E731
    end = opt[first + 1].astype(mi.dtype)
    return (start, opt, pick(top), pick(Am), pick(Jm), pick(Tm), (mi > 0) & valid, end)
