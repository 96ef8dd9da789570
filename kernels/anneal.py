"""Simulated annealing over a discrete matrix V (n x k, symbols 0..S-1), many chains.

Generic over the energy (thesis Fig. 2, DESIGN.md 2.6). The problem supplies

    energy_fn(V (n,k) int32, aux) -> (E scalar, aux)

where ``aux`` is a per-chain pytree cache (e.g. warm-start forces). The engine passes
the aux of the current (accepted) state to every proposal evaluation and keeps the
aux returned for the accepted proposal. ``energy_fn`` may take an optional keyword
``changed=(j, i)`` (int32 scalars, the entry that differs from the current V; it must
default to ``None`` = everything changed, used at init and by ``random`` mode); the
engine detects it from the signature. A NaN energy counts as +inf.

``energy_fn`` is a pytree argument of the jitted functions: a plain function is
static (hashed by identity: pass the SAME function object to avoid recompiles); wrap
data in ``jax.tree_util.Partial(fn, data...)`` to make captured arrays dynamic.

Modes (static):
- ``"single"``: the thesis loop, one chain (n_chains must be 1);
- ``"chains"``: independent chains;
- ``"tempering"``: parallel tempering; chains are groups of ``replicas`` slots
  (chain c = g * replicas + r, rung r = 0 coldest). Slot r runs at
  T_r = T_sched * ladder_ratio**(r / (replicas - 1)). Every ``swap_every`` steps,
  neighbours (r, r+1) with r even, then (on the next swap) r odd (with 2 replicas:
  the one pair every time), exchange states
  (V, energy, aux) with probability min(1, exp((1/T_r - 1/T_{r+1}) (E_r - E_{r+1}))).
  Best V/energy stay with the slot;
- ``"random"``: random search at equal evaluation budget (each step evaluates a fresh
  uniform V; the chain keeps its best);
- ``"greedy"``: T = 0 descent (accept iff E_new <= E_old).

A step: one phase j is drawn uniformly for the step (shared by all chains, so an
incremental energy can re-solve the same phases after j in every chain under vmap);
each chain picks its agent i uniformly, proposes a uniformly random OTHER symbol at
(j, i) (so each chain's proposal is uniform over the sites, as in the thesis), and
accepts if E_new <= E_old or log(u) * T < -(E_new - E_old), u ~ U(0, 1). A chain is
active while T_sched(step) > T_end (schedule mode only) and step < max_steps;
an inactive chain does not change. Each active step is one energy evaluation.

Keys: ``step(key, ...)`` uses ``key`` as is; ``run_chunk(key, ...)`` uses
``fold_in(key, t)`` for global step t (t = max over chains of ``state.step``), so the
result does not depend on the chunk size, and a Python loop of ``step`` with those keys
equals ``run_chunk``.

Shapes: C = n_chains, n phases, k agents, S symbols, L = steps per chunk, Q = 5
quantiles (0, 0.1, 0.5, 0.9, 1) of the current energy across chains.

Public API:
- ``AnnealParams(schedule, ladder_ratio=10.0)``, ``default_params(n_steps, T0, T_end)``;
- ``init(key, energy_fn, n, k, n_symbols, n_chains, params, *, aux0, V0, mode,
  replicas) -> ChainState``;
- ``step(key, state, params, *, energy_fn, n_symbols, mode, replicas, swap_every,
  max_steps) -> (ChainState, StepInfo)``;
- ``run_chunk(key, state, params, steps, *, energy_fn, n_symbols, mode, replicas,
  swap_every, max_steps) -> (ChainState, ChunkStats)`` (``steps`` static);
- ``run(key, problem, n_chains, n_steps, chunk, params, mode, callback, *, replicas,
  swap_every, state, V0, shard, catch_interrupt) -> RunResult``: the Python driver;
  ``callback(Progress)`` after each chunk gets host scalars and the chunk's ChunkStats
  (unbatched); returning True stops. Resume by passing the returned ``state`` (same
  key: the continuation equals an uninterrupted run). The chunk function is compiled
  once per (shapes, statics, energy_fn) and reused across calls with new Params;
  ``RunResult.compile_s`` is 0 when it was reused;
- ``swap_log_accept(E_lo, E_hi, T_lo, T_hi)``, ``accepts_changed(fn)``.
Sweeps: ``jax.vmap`` over stacked AnnealParams (and states) of ``run_chunk``.
"""

from __future__ import annotations

import inspect
import time
from collections.abc import Callable
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec as P
from jax.tree_util import Partial
from jaxdex.kernels import schedules as sch
from jaxdex.kernels.devices import dividing_devices, local_mesh

Array = Any
MODES = ("single", "chains", "tempering", "random", "greedy")
QUANTILES = (0.0, 0.1, 0.5, 0.9, 1.0)
_BIG = np.iinfo(np.int32).max
SHARD_AXIS = "chains"
CHAIN_BLOCK = 512
"""In one CPU device's share of a sharded run (:func:`cpu_share`), a step of more chains
than this (a multiple of it) runs them in blocks of CHAIN_BLOCK one after another
(``lax.map``), so each block's working set stays in cache: box_3f_rotate at 4096 chains
on 2 devices, 74 vs 94 us CPU per chain-step."""


def cpu_share() -> bool:
    """True while tracing one CPU device's share of a sharded run (inside the shard_map
    of ``run_chunk(devices > 1)``). Such a share runs on one core, where cache-sized blocks
    (CHAIN_BLOCK chains, ``energy.FORCE_CHUNK`` force tiles under ``lax.map``) beat one
    wide batch; an unsharded run keeps the wide batch, which XLA spreads over the cores."""
    mesh = jax.sharding.get_abstract_mesh()
    return jax.default_backend() == "cpu" and SHARD_AXIS in mesh.manual_axes


class AnnealParams(NamedTuple):
    """Tunable floats of the engine (a pytree; vmap over it for sweeps).

    schedule: a ``kernels.schedules.Schedule`` (its floats are leaves);
    ladder_ratio: hottest / coldest temperature of a tempering group (>= 1).
    """

    schedule: sch.Schedule
    ladder_ratio: Array = 10.0


def default_params(n_steps: int = 2000, T0: float = 1.0, T_end: float = 1e-3) -> AnnealParams:
    """Geometric cooling from T0 to T_end in ``n_steps`` steps, ladder ratio 10."""
    return AnnealParams(sch.geometric(T0, T_end=T_end, n_steps=n_steps), 10.0)


class ChainState(NamedTuple):
    """State of C chains (leading axis C on every leaf).

    V (C,n,k) int32; energy (C,); aux (C,...) pytree; best_V (C,n,k) int32;
    best_energy (C,); step (C,) int32 steps taken; accepted (C,) int32 accepted moves;
    evaluations (C,) int32 energy evaluations (incl. the initial one);
    sched: SchedState with (C,) leaves; rung (C,) int32 tempering slot (0 = coldest);
    swaps_accepted, swaps_tried (C,) int32 per slot (counted at the lower slot of a pair).
    """

    V: Array
    energy: Array
    aux: Any
    best_V: Array
    best_energy: Array
    step: Array
    accepted: Array
    evaluations: Array
    sched: sch.SchedState
    rung: Array
    swaps_accepted: Array
    swaps_tried: Array


class StepInfo(NamedTuple):
    """Per-chain result of one step: accepted (C,) bool, active (C,) bool,
    proposal_energy (C,), T (C,) temperature used, T_base (C,) schedule temperature,
    swap_accepted (C,) bool, swap_tried (C,) bool."""

    accepted: Array
    active: Array
    proposal_energy: Array
    T: Array
    T_base: Array
    swap_accepted: Array
    swap_tried: Array


class ChunkStats(NamedTuple):
    """Unbatched per-step traces of a chunk (reduced across chains), leading axis L.

    step (L,) int32 global step index of the step; best (L,) min best energy;
    quantiles (L,Q) current energy; accept_rate (L,) accepted / active chains;
    temperature (L,) median temperature used (coldest rung in tempering; 0 for greedy
    and random);
    active (L,) fraction of active chains; swap_accepted, swap_tried (L,) int32 counts.
    """

    step: Array
    best: Array
    quantiles: Array
    accept_rate: Array
    temperature: Array
    active: Array
    swap_accepted: Array
    swap_tried: Array


class Problem(NamedTuple):
    """What ``run`` needs: energy_fn, sizes, optional unbatched aux template."""

    energy_fn: Callable
    n: int
    k: int
    n_symbols: int
    aux0: Any = None


def _as_partial(fn: Callable) -> Partial:
    return fn if isinstance(fn, Partial) else Partial(fn)


def accepts_changed(fn: Callable) -> bool:
    """Whether ``fn`` takes the incremental hint keyword ``changed``."""
    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):
        return False
    return "changed" in sig.parameters


def _energy(fn: Callable, V: Array, aux: Any, changed: Any, incremental: bool):
    if incremental:
        E, aux = fn(V, aux, changed=changed)
    else:
        E, aux = fn(V, aux)
    E = jnp.asarray(E)
    if not jnp.issubdtype(E.dtype, jnp.floating):
        E = E.astype(jnp.result_type(float))
    return jnp.where(jnp.isnan(E), jnp.inf, E), aux


def _check_mode(mode: str, n_chains: int, replicas: int, n_symbols: int = 2) -> None:
    if n_symbols < 2:
        raise ValueError(f"n_symbols = {n_symbols}: expected at least 2")
    if mode not in MODES:
        raise ValueError(f"mode = {mode!r}: expected one of {MODES}")
    if mode == "single" and n_chains != 1:
        raise ValueError(f"mode 'single' needs n_chains = 1, got {n_chains}")
    if mode == "tempering" and (replicas < 2 or n_chains % replicas):
        raise ValueError(
            f"mode 'tempering' needs replicas >= 2 dividing n_chains, got {replicas}, {n_chains}"
        )


def swap_log_accept(E_lo: Array, E_hi: Array, T_lo: Array, T_hi: Array) -> Array:
    """log of the replica-exchange acceptance probability, min(0, (b_lo - b_hi)(E_lo - E_hi)).

    b = 1/T. Equal energies (incl. both inf) or equal temperatures give 0 (always swap).
    """
    tiny = jnp.finfo(jnp.result_type(T_lo)).tiny
    b_lo = 1.0 / jnp.maximum(T_lo, tiny)
    b_hi = 1.0 / jnp.maximum(T_hi, tiny)
    dE = jnp.where(E_lo == E_hi, 0.0, E_lo - E_hi)
    arg = (b_lo - b_hi) * dE
    arg = jnp.where(jnp.isnan(arg), 0.0, arg)
    return jnp.minimum(arg, 0.0)


@partial(jax.jit, static_argnames=("n", "k", "n_symbols", "n_chains"))
def _init(key, energy_fn, params, aux0, V0, rung, *, n, k, n_symbols, n_chains):
    if V0 is None:
        V = jax.random.randint(key, (n_chains, n, k), 0, n_symbols, dtype=jnp.int32)
    else:
        V = jnp.broadcast_to(jnp.asarray(V0, jnp.int32), (n_chains, n, k))
    aux = jax.tree_util.tree_map(
        lambda a: jnp.broadcast_to(jnp.asarray(a), (n_chains, *jnp.shape(a))), aux0
    )
    E, aux = jax.vmap(lambda v, a: _energy(energy_fn, v, a, None, False))(V, aux)
    sstate = params.schedule.init(E.dtype)
    sstate = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (n_chains,)), sstate)
    zi = jnp.zeros((n_chains,), jnp.int32)
    return ChainState(V, E, aux, V, E, zi, zi, zi + 1, sstate, rung, zi, zi)


def init(
    key: Array,
    energy_fn: Callable,
    n: int,
    k: int,
    n_symbols: int,
    n_chains: int,
    params: AnnealParams | None = None,
    *,
    aux0: Any = None,
    V0: Array | None = None,
    mode: str = "chains",
    replicas: int = 1,
) -> ChainState:
    """Random V per chain (uniform symbols) or ``V0`` ((n,k) or (C,n,k)), evaluated once.

    ``aux0``: unbatched aux template broadcast to every chain (None = no cache).
    """
    _check_mode(mode, n_chains, replicas, n_symbols)
    params = default_params() if params is None else params
    r = replicas if mode == "tempering" else 1
    rung = jnp.asarray(np.arange(n_chains, dtype=np.int32) % r)
    return _init(
        key, _as_partial(energy_fn), params, aux0, V0, rung,
        n=n, k=k, n_symbols=n_symbols, n_chains=n_chains,
    )


def _uniform01(bits: Array, dtype: Any) -> Array:
    """u in (0, 1] from uint32 bits."""
    return (bits.astype(dtype) + 0.5) * jnp.asarray(2.0**-32, dtype)


def _chain_step(draw, row, st, T, T_base, T_end, max_steps, energy_fn, params, n_symbols,
                mode):
    """One step of one chain (no leading axis).

    draw: (3,) uint32 random bits (agent, symbol offset, acceptance), or the proposal
    (n,k) int32 in random mode. row: () int32 the phase (row of V) proposed in this step,
    the same for every chain (so an incremental energy re-solves the same phase blocks
    in all chains; each chain's proposal is still uniform over the sites).
    """
    n, k = st.V.shape
    active = st.step < max_steps
    if mode not in ("random", "greedy"):
        active = active & (T_base > T_end)
    if mode == "random":
        Vp = draw
        Ep, auxp = _energy(energy_fn, Vp, st.aux, None, False)
        acc = jnp.ones((), bool)
    else:
        # modulo bias <= n k / 2**32: negligible for V matrices
        j, i = row, (draw[0] % jnp.uint32(k)).astype(jnp.int32)
        off = 1 + (draw[1] % jnp.uint32(n_symbols - 1)).astype(jnp.int32)
        site = (jnp.arange(n)[:, None] == j) & (jnp.arange(k)[None, :] == i)
        Vp = jnp.where(site, (st.V + off) % n_symbols, st.V).astype(jnp.int32)
        changed = (j, i)
        Ep, auxp = _energy(energy_fn, Vp, st.aux, changed, accepts_changed(energy_fn))
        logu = jnp.log(_uniform01(draw[2], Ep.dtype))
        acc = (Ep <= st.energy) | (logu * T < st.energy - Ep)
    acc = acc & active
    improved = acc & (Ep < st.best_energy)
    sel = lambda a, b: jnp.where(acc, a, b)  # noqa: E731
    sstate = params.schedule.update(st.sched, st.step, acc, improved)
    sstate = jax.tree_util.tree_map(lambda a, b: jnp.where(active, a, b), sstate, st.sched)
    new = st._replace(
        V=sel(Vp, st.V),
        energy=sel(Ep, st.energy),
        aux=jax.tree_util.tree_map(sel, auxp, st.aux),
        best_V=jnp.where(improved, Vp, st.best_V),
        best_energy=jnp.where(improved, Ep, st.best_energy),
        step=st.step + active,
        accepted=st.accepted + acc,
        evaluations=st.evaluations + active,
        sched=sstate,
    )
    return new, acc, active, Ep


def _temperatures(state, params, mode, replicas, dtype):
    sched = params.schedule
    T_base = jax.vmap(sched.temperature)(state.sched, state.step).astype(dtype)
    if mode == "tempering":
        expo = state.rung.astype(dtype) / (replicas - 1)
        T = T_base * jnp.asarray(params.ladder_ratio, dtype) ** expo
    elif mode in ("greedy", "random"):
        T = jnp.zeros_like(T_base)
    else:
        T = T_base
    return T, T_base


def _swap(key, state, T, replicas, parity):
    """Replica exchange between neighbouring slots (lower slot r with r % 2 == parity)."""
    C = state.energy.shape[0]
    G, R = C // replicas, replicas
    r = jnp.arange(R)
    is_lo = ((r - parity) % 2 == 0) & (r + 1 < R)
    is_hi = ((r - parity) % 2 == 1) & (r >= 1)
    partner = jnp.where(is_lo, r + 1, jnp.where(is_hi, r - 1, r))
    lo = jnp.minimum(r, partner)
    hi = jnp.minimum(lo + 1, R - 1)
    E = state.energy.reshape(G, R)
    TT = T.reshape(G, R)
    logp = swap_log_accept(E[:, lo], E[:, hi], TT[:, lo], TT[:, hi])
    logu = jnp.log(jax.random.uniform(key, (G, R), dtype=E.dtype))[:, lo]
    acc = (logu < logp) | (logp >= 0.0)
    acc = acc & (partner != r)[None, :]
    src = jnp.where(acc, partner[None, :], r[None, :])  # (G, R)
    gidx = jnp.arange(G)[:, None]

    def gather(a):
        b = a.reshape(G, R, *a.shape[1:])[gidx, src]
        return b.reshape(a.shape)

    new = state._replace(
        V=gather(state.V),
        energy=gather(state.energy),
        aux=jax.tree_util.tree_map(gather, state.aux),
    )
    acc_lo = (acc & is_lo[None, :]).reshape(C)
    tried = jnp.broadcast_to(is_lo[None, :], (G, R)).reshape(C)
    return new, acc_lo, tried


def _local(x: Array, axis: str | None) -> Array:
    """This device's rows of an array over all chains (leading axis; identity unsharded)."""
    if axis is None:
        return x
    C = x.shape[0] // jax.lax.axis_size(axis)
    return jax.lax.dynamic_slice_in_dim(x, jax.lax.axis_index(axis) * C, C)


def _every(x: Array, axis: str | None) -> Array:
    """All chains' values of a per-chain array (the inverse of :func:`_local`)."""
    return x if axis is None else jax.lax.all_gather(x, axis, tiled=True)


def _step(key, state, params, energy_fn, max_steps, t, n_symbols, mode, replicas, swap_every,
          axis=None):
    """One step of the C chains in ``state``; under ``shard_map`` over ``axis`` these are
    one device's chains, and the random draws are those of the same chains unsharded."""
    C = state.energy.shape[0]
    C_all = C if axis is None else C * jax.lax.axis_size(axis)
    dtype = state.energy.dtype
    kc, kswap, krow = jax.random.split(key, 3)
    row = jax.random.randint(krow, (), 0, state.V.shape[1], dtype=jnp.int32)
    if mode == "random":
        n, k = state.V.shape[1:]
        draws = jax.random.randint(kc, (C_all, n, k), 0, n_symbols, dtype=jnp.int32)
    else:
        draws = jax.random.bits(kc, (C_all, 3), jnp.uint32)
    draws = _local(draws, axis)
    T, T_base = _temperatures(state, params, mode, replicas, dtype)
    T_end = jnp.asarray(params.schedule.T_end, dtype)
    chains = jax.vmap(
        lambda dr, st, tt, tb: _chain_step(
            dr, row, st, tt, tb, T_end, max_steps, energy_fn, params, n_symbols, mode
        )
    )
    xs = (draws, state, T, T_base)
    blk = CHAIN_BLOCK if cpu_share() else 0
    if blk and C > blk and C % blk == 0:  # blocks of chains one after another (cache)
        xs = jax.tree_util.tree_map(lambda a: a.reshape(C // blk, blk, *a.shape[1:]), xs)
        out = jax.lax.map(lambda x: chains(*x), xs)
        new, acc, active, Ep = jax.tree_util.tree_map(
            lambda a: a.reshape(C, *a.shape[2:]), out)
    else:
        new, acc, active, Ep = chains(*xs)
    swap_acc = jnp.zeros((C,), bool)
    swap_tried = jnp.zeros((C,), bool)
    if mode == "tempering":
        t1 = t + 1
        do = (t1 % swap_every == 0) & jnp.any(active)
        # alternate even / odd pairs (with 2 replicas there is only the even pair)
        parity = (t1 // swap_every) % 2 if replicas > 2 else jnp.zeros((), t1.dtype)
        T1, _ = _temperatures(new, params, mode, replicas, dtype)

        def yes(s):
            return _swap(kswap, s, T1, replicas, parity)

        def no(s):
            return s, swap_acc, swap_tried

        new, swap_acc, swap_tried = jax.lax.cond(do, yes, no, new)
        new = new._replace(
            swaps_accepted=new.swaps_accepted + swap_acc,
            swaps_tried=new.swaps_tried + swap_tried,
        )
    info = StepInfo(acc, active, Ep, T, T_base, swap_acc, swap_tried)
    return new, info


_STEP_STATIC = ("n_symbols", "mode", "replicas", "swap_every")


@partial(jax.jit, static_argnames=_STEP_STATIC)
def _step_jit(key, state, params, energy_fn, max_steps, *, n_symbols, mode, replicas, swap_every):
    t = jnp.max(state.step)
    return _step(key, state, params, energy_fn, max_steps, t, n_symbols, mode, replicas,
                 swap_every)


def step(
    key: Array,
    state: ChainState,
    params: AnnealParams,
    *,
    energy_fn: Callable,
    n_symbols: int,
    mode: str = "chains",
    replicas: int = 1,
    swap_every: int = 10,
    max_steps: int | Array = _BIG,
) -> tuple[ChainState, StepInfo]:
    """One annealing step of all chains (jitted). Swaps use global step max(state.step)."""
    _check_mode(mode, state.energy.shape[0], replicas, n_symbols)
    return _step_jit(
        key, state, params, _as_partial(energy_fn), jnp.asarray(max_steps, jnp.int32),
        n_symbols=n_symbols, mode=mode, replicas=replicas, swap_every=swap_every,
    )


def _reduce(state, info, t, axis=None):
    """ChunkStats row of one step over all chains (gathered across ``axis`` if sharded)."""
    E = jnp.sort(_every(state.energy, axis))
    C = E.shape[0]
    idx = jnp.asarray([round(q * (C - 1)) for q in QUANTILES])
    n_active = jnp.sum(_every(info.active, axis))
    rate = jnp.sum(_every(info.accepted, axis)) / jnp.maximum(n_active, 1)
    T_med = jnp.nanmedian(_every(jnp.where(state.rung == 0, info.T, jnp.nan), axis))
    return ChunkStats(
        step=t.astype(jnp.int32),
        best=jnp.min(_every(state.best_energy, axis)),
        quantiles=E[idx],
        accept_rate=rate.astype(E.dtype),
        temperature=T_med,
        active=(n_active / C).astype(E.dtype),
        swap_accepted=jnp.sum(_every(info.swap_accepted, axis)).astype(jnp.int32),
        swap_tried=jnp.sum(_every(info.swap_tried, axis)).astype(jnp.int32),
    )


def _chunk(key, state, params, energy_fn, max_steps, *, n_symbols, mode, replicas,
           swap_every, steps, axis=None):
    t0 = jnp.max(state.step)
    if axis is not None:
        t0 = jax.lax.pmax(t0, axis)

    def body(st, dt):
        t = t0 + dt
        st, info = _step(jax.random.fold_in(key, t), st, params, energy_fn, max_steps, t,
                         n_symbols, mode, replicas, swap_every, axis)
        return st, _reduce(st, info, t, axis)

    return jax.lax.scan(body, state, jnp.arange(steps))


@partial(jax.jit, static_argnames=(*_STEP_STATIC, "steps", "devices"))
def _chunk_jit(key, state, params, energy_fn, max_steps, *, n_symbols, mode, replicas,
               swap_every, steps, devices=1):
    """``steps`` steps; ``devices`` > 1: ``shard_map`` over the first ``devices`` local
    devices, each running its own chains (C / devices) as one single-device program;
    only the step's per-chain statistics are gathered (same draws as unsharded)."""
    kw = dict(n_symbols=n_symbols, mode=mode, replicas=replicas, swap_every=swap_every,
              steps=steps)
    if devices == 1:
        return _chunk(key, state, params, energy_fn, max_steps, **kw)
    mesh = local_mesh(devices, SHARD_AXIS)
    per = P(SHARD_AXIS)
    f = jax.shard_map(
        partial(_chunk, **kw, axis=SHARD_AXIS), mesh=mesh,
        in_specs=(P(), per, P(), P(), P() if jnp.ndim(max_steps) == 0 else per),
        out_specs=(per, P()), check_vma=False,
    )
    return f(key, state, params, energy_fn, max_steps)


def run_chunk(
    key: Array,
    state: ChainState,
    params: AnnealParams,
    steps: int,
    *,
    energy_fn: Callable,
    n_symbols: int,
    mode: str = "chains",
    replicas: int = 1,
    swap_every: int = 10,
    max_steps: int | Array = _BIG,
    devices: int = 1,
) -> tuple[ChainState, ChunkStats]:
    """``steps`` (static) steps via lax.scan; step t uses ``fold_in(key, t)``.

    ``devices`` (static): run the chains on that many local devices, C / devices each
    (see :func:`shard_devices`). Returns the new state and ChunkStats with leading axis
    ``steps``.
    """
    _check_mode(mode, state.energy.shape[0], replicas, n_symbols)
    return _chunk_jit(
        key, state, params, _as_partial(energy_fn), jnp.asarray(max_steps, jnp.int32),
        n_symbols=n_symbols, mode=mode, replicas=replicas, swap_every=swap_every, steps=steps,
        devices=devices,
    )


def shard_devices(n_chains: int, mode: str = "chains") -> int:
    """How many local devices a sharded run uses: the most (<= the local count) that
    divide ``n_chains``; 1 in tempering mode (its swaps pair chains across devices)."""
    return 1 if mode == "tempering" else dividing_devices(n_chains)


_COMPILED: dict = {}


def _compiled_chunk(key, state, params, fn, max_steps, static):
    """AOT-compiled chunk function, cached on (structure, avals, shardings, statics)."""
    leaves, tree = jax.tree_util.tree_flatten((key, state, params, fn, max_steps))
    sig = (
        tree,
        tuple(jax.typeof(x) for x in leaves),
        tuple(str(getattr(x, "sharding", None)) for x in leaves),
        tuple(sorted(static.items())),
    )
    hit = _COMPILED.get(sig)
    if hit is not None:
        return hit, 0.0
    t = time.perf_counter()
    compiled = _chunk_jit.lower(key, state, params, fn, max_steps, **static).compile()
    if len(_COMPILED) > 64:
        _COMPILED.clear()
    _COMPILED[sig] = compiled
    return compiled, time.perf_counter() - t


class Progress(NamedTuple):
    """What a ``run`` callback receives after each chunk (host values, unbatched)."""

    chunk: int
    step: int
    n_steps: int
    best_energy: float
    evaluations: int
    elapsed_s: float
    stats: ChunkStats


class RunResult(NamedTuple):
    """Result of ``run``.

    state: final ChainState (device arrays); stats: ChunkStats (numpy) of all steps run;
    best_V (n,k) and best_energy of the best chain (best_chain); steps: steps taken;
    evaluations: total energy evaluations; compile_s: compile time of the chunk function
    (0 when cached); run_s: wall time of the chunks excluding compilation.
    """

    state: ChainState
    stats: ChunkStats
    best_V: np.ndarray
    best_energy: float
    best_chain: int
    steps: int
    evaluations: int
    compile_s: float
    run_s: float
    interrupted: bool = False


def run(
    key: Array,
    problem: Problem,
    n_chains: int,
    n_steps: int | None = None,
    chunk: int = 100,
    params: AnnealParams | None = None,
    mode: str = "chains",
    callback: Callable[[Progress], Any] | None = None,
    *,
    replicas: int = 1,
    swap_every: int = 10,
    state: ChainState | None = None,
    V0: Array | None = None,
    shard: bool = False,
    catch_interrupt: bool = False,
) -> RunResult:
    """Python driver: init (unless ``state`` is given, e.g. to resume), then chunks.

    ``n_steps``: total steps per chain (default: ``params.schedule.n_steps()``, the
    thesis T_end rule). Steps beyond n_steps in the last chunk are masked (no
    recompilation for a short last chunk). Stops early when all chains are inactive
    or when ``callback(progress)`` returns True. ``shard=True`` splits the chains over
    the local devices (:func:`shard_devices`; each device runs its share as its own
    program, ``shard_map``; tempering: GSPMD over ``jaxdex.sharding``).
    ``catch_interrupt=True``: Ctrl-C between or during chunks returns the result so
    far (``interrupted=True``; a chunk in flight is discarded) instead of raising
    KeyboardInterrupt.
    """
    params = default_params() if params is None else params
    if n_steps is None:
        n_steps = params.schedule.n_steps()
        if n_steps is None:
            raise ValueError("run: the schedule has no T_end step count; give n_steps")
    _check_mode(mode, n_chains, replicas, problem.n_symbols)
    fn = _as_partial(problem.energy_fn)
    k_init, k_run = jax.random.split(key)
    if state is None:
        state = init(k_init, fn, problem.n, problem.k, problem.n_symbols, n_chains, params,
                     aux0=problem.aux0, V0=V0, mode=mode, replicas=replicas)
    static = dict(n_symbols=problem.n_symbols, mode=mode, replicas=replicas,
                  swap_every=swap_every, steps=chunk)
    if shard:
        from jaxdex.sharding import chain_mesh, shard_chains

        d = static["devices"] = shard_devices(n_chains, mode)
        # one device per share (shard_map); tempering: GSPMD over the chain mesh
        mesh = local_mesh(d, SHARD_AXIS) if d > 1 else chain_mesh(n_chains)
        state = shard_chains(state, mesh)
    max_steps = jnp.asarray(n_steps, jnp.int32)
    compiled, compile_s = _compiled_chunk(k_run, state, params, fn, max_steps, static)
    stats_all: list[ChunkStats] = []
    t_start = time.perf_counter()
    done = int(jnp.max(state.step))
    i = 0
    interrupted = False
    while done < n_steps:
        try:
            new_state, stats = compiled(k_run, state, params, fn, max_steps)
            stats = jax.tree_util.tree_map(np.asarray, stats)
        except KeyboardInterrupt:
            if not catch_interrupt:
                raise
            interrupted = True
            break
        state = new_state
        before, done = done, int(jnp.max(state.step))
        take = done - before  # < chunk: budget reached or every chain stopped (T_end)
        if take <= 0:
            break
        stats = jax.tree_util.tree_map(lambda a, take=take: a[:take], stats)
        stats_all.append(stats)
        prog = Progress(i, done, n_steps, float(stats.best[-1]),
                        int(jnp.sum(state.evaluations)), time.perf_counter() - t_start, stats)
        i += 1
        try:
            if callback is not None and callback(prog) is True:
                break
        except KeyboardInterrupt:
            if not catch_interrupt:
                raise
            interrupted = True
            break
        if take < chunk:
            break
    run_s = time.perf_counter() - t_start
    if stats_all:
        stats = jax.tree_util.tree_map(lambda *a: np.concatenate(a), *stats_all)
    else:
        stats = None
    best = np.asarray(state.best_energy)
    c = int(np.argmin(best))
    return RunResult(state, stats, np.asarray(state.best_V[c]), float(best[c]), c, done,
                     int(jnp.sum(state.evaluations)), compile_s, run_s, interrupted)
