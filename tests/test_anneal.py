"""Tests of the annealing engine on toy problems with brute-force / closed-form answers."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jaxdex.kernels import anneal
from jaxdex.kernels import schedules as sch

# --- toy 1: unary + pairwise (temporal and cross-agent) Potts-like energy -------------
N, K, S = 3, 3, 4
_rng = np.random.default_rng(7)
UNARY = _rng.normal(size=(N, K, S))
TIME = _rng.normal(size=(K, S, S))  # coupling of (j, i) with (j + 1, i)
CROSS = _rng.normal(size=(S, S))  # coupling of (j, i) with (j, i + 1)


def toy_energy(V, aux):
    """E = sum unary + sum temporal pairs + sum cross-agent pairs; V (N,K) int32."""
    U = jnp.asarray(UNARY)[jnp.arange(N)[:, None], jnp.arange(K)[None, :], V].sum()
    Tm = jnp.asarray(TIME)[jnp.arange(K)[None, :], V[:-1], V[1:]].sum()
    Cr = jnp.asarray(CROSS)[V[:, :-1], V[:, 1:]].sum()
    return U + Tm + Cr, aux


def _brute_force():
    """Global minimum of toy_energy over all S**(N*K) matrices, in NumPy."""
    allV = np.array(list(itertools.product(range(S), repeat=N * K)), dtype=np.int64)
    allV = allV.reshape(-1, N, K)
    jj, ii = np.arange(N)[None, :, None], np.arange(K)[None, None, :]
    E = UNARY[jj, ii, allV].sum((1, 2))
    E += TIME[np.arange(K)[None, None, :], allV[:, :-1], allV[:, 1:]].sum((1, 2))
    E += CROSS[allV[:, :, :-1], allV[:, :, 1:]].sum((1, 2))
    b = int(np.argmin(E))
    return E[b], allV[b], np.sort(E)[1]


E_OPT, V_OPT, E_SECOND = _brute_force()
TOY = anneal.Problem(toy_energy, N, K, S)
C = 16
CHUNK = 50
PARAMS = anneal.AnnealParams(sch.geometric(3.0, T_end=0.02, n_steps=1500), 4.0)


def _run(mode, seed=0, params=PARAMS, replicas=1, n_chains=C, problem=TOY, **kw):
    return anneal.run(jax.random.key(seed), problem, n_chains, chunk=CHUNK, params=params,
                      mode=mode, replicas=replicas, **kw)


@pytest.fixture(scope="module")
def sa_result():
    return _run("chains")


def test_sa_finds_brute_force_optimum(sa_result):
    r = sa_result
    assert E_SECOND - E_OPT > 1e-6  # the optimum is unique
    assert r.best_energy == pytest.approx(E_OPT, abs=1e-9)
    np.testing.assert_array_equal(r.best_V, V_OPT)
    hit = np.isclose(np.asarray(r.state.best_energy), E_OPT, atol=1e-9)
    assert hit.mean() >= 0.8, hit.mean()
    # best energy is the true energy of best V, chain by chain
    E_best = jax.vmap(lambda v: toy_energy(v, None)[0])(r.state.best_V)
    np.testing.assert_allclose(E_best, r.state.best_energy, atol=1e-12)
    assert r.steps == PARAMS.schedule.n_steps() == 1500
    assert r.evaluations == C * (1500 + 1)
    assert r.stats.best.shape == (1500,)
    assert np.all(np.diff(r.stats.best) <= 0)  # best-so-far is monotone
    # the temperature trace is the schedule
    np.testing.assert_allclose(r.stats.temperature, PARAMS.schedule(np.arange(1500)), rtol=1e-12)
    # a larger step budget does not go on below T_end (thesis stopping rule)
    longer = _run("chains", n_steps=2000)
    assert longer.steps == 1500 and longer.stats.best.shape == (1500,)
    assert longer.evaluations == r.evaluations
    np.testing.assert_array_equal(longer.state.best_V, r.state.best_V)


def test_acceptance_falls_as_it_cools(sa_result):
    acc = sa_result.stats.accept_rate
    assert acc[:100].mean() > 0.4 and acc[-200:].mean() < 0.05


def test_same_seed_same_result(sa_result):
    again = _run("chains", seed=0)
    for a, b in zip(jax.tree_util.tree_leaves(sa_result.state),
                    jax.tree_util.tree_leaves(again.state), strict=True):
        np.testing.assert_array_equal(a, b)
    other = _run("chains", seed=1)
    assert not np.array_equal(other.state.V, sa_result.state.V)


def test_single_mode_is_one_chain_of_the_same_loop():
    with pytest.raises(ValueError):
        anneal.init(jax.random.key(0), toy_energy, N, K, S, 2, PARAMS, mode="single")
    r = _run("single", n_chains=1)
    assert r.state.V.shape == (1, N, K)
    assert r.evaluations == 1501
    E_best = toy_energy(jnp.asarray(r.best_V), None)[0]
    assert float(E_best) == pytest.approx(r.best_energy)
    assert r.best_energy <= E_OPT + 1.5  # a single chain gets close


# --- loop versus scan ----------------------------------------------------------------------
@pytest.mark.parametrize("mode,replicas", [("chains", 1), ("tempering", 4)])
def test_loop_of_step_equals_run_chunk(mode, replicas):
    key = jax.random.key(3)
    st0 = anneal.init(jax.random.key(4), toy_energy, N, K, S, C, PARAMS, mode=mode,
                      replicas=replicas)
    kw = dict(energy_fn=toy_energy, n_symbols=S, mode=mode, replicas=replicas, swap_every=3)
    scanned, stats = anneal.run_chunk(key, st0, PARAMS, CHUNK, **kw)
    st = st0
    n_acc = []
    for t in range(CHUNK):
        st, info = anneal.step(jax.random.fold_in(key, t), st, PARAMS, **kw)
        n_acc.append(int(info.accepted.sum()))
    for a, b in zip(jax.tree_util.tree_leaves(scanned), jax.tree_util.tree_leaves(st),
                    strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(stats.accept_rate, np.array(n_acc) / C)
    np.testing.assert_array_equal(stats.step, np.arange(CHUNK))
    if mode == "tempering":
        assert int(stats.swap_tried.sum()) > 0


def test_chunking_does_not_change_the_result(sa_result):
    r = anneal.run(jax.random.key(0), TOY, C, chunk=300, params=PARAMS, mode="chains")
    np.testing.assert_array_equal(r.state.best_V, sa_result.state.best_V)
    np.testing.assert_array_equal(r.state.V, sa_result.state.V)


def test_resume_from_state_equals_one_run(sa_result):
    """Interrupt after 300 steps (callback stop), resume from the state: same as one run."""
    seen = []

    def stop_early(p):
        seen.append((p.chunk, p.step, p.best_energy))
        return p.step >= 300

    part = _run("chains", callback=stop_early)
    assert part.steps == 300 and [s[1] for s in seen] == list(range(50, 301, 50))
    assert seen[-1][2] == pytest.approx(float(part.stats.best[-1]))
    rest = _run("chains", state=part.state)
    assert rest.steps == 1500 and rest.stats.best.shape == (1200,)
    for a, b in zip(jax.tree_util.tree_leaves(rest.state),
                    jax.tree_util.tree_leaves(sa_result.state), strict=True):
        np.testing.assert_array_equal(a, b)


def test_sweep_is_a_vmap_over_params():
    ps = [PARAMS, anneal.AnnealParams(PARAMS.schedule.replace(T0=0.01), 4.0)]
    stack = jax.tree_util.tree_map(lambda *x: jnp.asarray(x), *ps)
    st = anneal.init(jax.random.key(0), toy_energy, N, K, S, C, PARAMS)
    sts = jax.tree_util.tree_map(lambda a: jnp.stack([a, a]), st)
    run = jax.vmap(lambda s, p: anneal.run_chunk(jax.random.key(1), s, p, CHUNK,
                                                 energy_fn=toy_energy, n_symbols=S))
    out, stats = run(sts, stack)
    for b, p in enumerate(ps):
        one, one_stats = anneal.run_chunk(jax.random.key(1), st, p, CHUNK,
                                          energy_fn=toy_energy, n_symbols=S)
        np.testing.assert_array_equal(out.V[b], one.V)
        np.testing.assert_allclose(stats.accept_rate[b], one_stats.accept_rate)
    # the cold member accepts far fewer uphill moves
    assert stats.accept_rate[1].mean() < stats.accept_rate[0].mean()


def test_no_recompile_across_chunks_and_new_params():
    st = anneal.init(jax.random.key(0), toy_energy, N, K, S, C, PARAMS)
    kw = dict(energy_fn=toy_energy, n_symbols=S)
    st, _ = anneal.run_chunk(jax.random.key(1), st, PARAMS, CHUNK, **kw)
    size = anneal._chunk_jit._cache_size()
    p2 = anneal.AnnealParams(PARAMS.schedule.replace(T0=1.7, alpha=0.99), 2.5)
    for p in (PARAMS, p2, PARAMS):
        st, _ = anneal.run_chunk(jax.random.key(1), st, p, CHUNK, **kw)
    assert anneal._chunk_jit._cache_size() == size
    # the driver reuses its compiled chunk across calls with new tunable floats
    r1 = _run("chains", params=p2)
    r2 = _run("chains", params=p2._replace(schedule=p2.schedule.replace(T0=5.0)))
    assert r1.compile_s >= 0.0 and r2.compile_s == 0.0
    assert r1.steps != r2.steps  # the new T0 was used


def weighted_energy(W, V, aux):
    return jnp.take_along_axis(W, V[..., None], -1).sum(), aux


def test_partial_energy_data_is_dynamic():
    """Arrays bound with jax.tree_util.Partial are arguments, not constants: no recompile."""
    W1 = jnp.asarray(UNARY)
    fns = [jax.tree_util.Partial(weighted_energy, W) for W in (W1, -W1, W1)]
    outs = []
    for i, fn in enumerate(fns):
        st = anneal.init(jax.random.key(0), fn, N, K, S, C, PARAMS)
        out, stats = anneal.run_chunk(jax.random.key(1), st, PARAMS, CHUNK, energy_fn=fn,
                                      n_symbols=S)
        if i == 0:
            size = anneal._chunk_jit._cache_size()
        outs.append(out)
    assert anneal._chunk_jit._cache_size() == size
    assert not np.array_equal(outs[0].energy, outs[1].energy)
    np.testing.assert_array_equal(outs[0].V, outs[2].V)
    E = jax.vmap(lambda v: weighted_energy(-W1, v, None)[0])(outs[1].V)
    np.testing.assert_allclose(outs[1].energy, E, rtol=1e-12)


# --- greedy gets stuck on a deceptive instance; SA does not --------------------------------
S_D = 5


def _pair_energy(a, b):
    """Per pair of entries: global min (1,1) = -2, local min (0,0) = -1, one zero -0.5."""
    both1 = (a == 1) & (b == 1)
    both0 = (a == 0) & (b == 0)
    one0 = (a == 0) ^ (b == 0)
    return jnp.where(both1, -2.0, jnp.where(both0, -1.0, jnp.where(one0, -0.5, 0.0)))


def deceptive_energy(V, aux):
    """Sum over the 6 disjoint pairs of consecutive entries of the flattened 4x3 V."""
    flat = V.reshape(-1)
    return _pair_energy(flat[0::2], flat[1::2]).sum(), aux


DECEPTIVE = anneal.Problem(deceptive_energy, 4, 3, S_D)


def test_greedy_stuck_sa_escapes():
    # brute force per pair (pairs are independent): optimum -2 per pair, 6 pairs
    grid = np.array([[float(_pair_energy(a, b)) for b in range(S_D)] for a in range(S_D)])
    assert grid.min() == -2.0 and np.argwhere(grid == grid.min()).tolist() == [[1, 1]]
    e_opt = 6 * grid.min()
    p = anneal.AnnealParams(sch.geometric(0.6, T_end=0.1, n_steps=3000), 4.0)
    g = _run("greedy", params=p, problem=DECEPTIVE)
    sa = _run("chains", params=p, problem=DECEPTIVE)
    hit_g = np.isclose(np.asarray(g.state.best_energy), e_opt).mean()
    hit_sa = np.isclose(np.asarray(sa.state.best_energy), e_opt).mean()
    assert hit_g <= 0.1, hit_g
    assert hit_sa >= 0.75, hit_sa
    # greedy never goes uphill: the current energy of each chain never increases
    assert np.all(np.diff(g.stats.quantiles[:, 0]) <= 1e-12)
    np.testing.assert_array_equal(g.stats.temperature, 0.0)  # T = 0 descent
    assert g.evaluations == sa.evaluations  # equal evaluation budget


def test_random_search_equal_budget():
    r = _run("random")
    assert r.evaluations == C * 1501
    assert np.all(r.stats.accept_rate == 1.0)
    E_best = jax.vmap(lambda v: toy_energy(v, None)[0])(r.state.best_V)
    np.testing.assert_allclose(E_best, r.state.best_energy, atol=1e-12)
    # 1500 uniform samples of 4**9 states: rarely the optimum, never below it
    assert r.best_energy >= E_OPT - 1e-12


# --- aux cache and incremental hint --------------------------------------------------------
def cached_energy(V, aux, changed=None):
    """aux = (V of the state it was computed for, violation count).

    With a hint, the proposal differs from the cached V only at ``changed``; a violation
    is rewarded with a huge negative energy so that it would surely be accepted.
    """
    prev, bad = aux
    diff = V != prev
    if changed is not None:
        j, i = changed
        ok = (jnp.sum(diff) <= 1) & jnp.all(jnp.where(diff, False, True).at[j, i].set(True))
        bad = bad + (~ok).astype(jnp.int32)
        E = toy_energy(V, None)[0] - 1e9 * (~ok)
    else:
        E = toy_energy(V, None)[0]
    return E, (V, bad)


def test_aux_of_accepted_state_is_carried_and_hint_is_correct():
    assert anneal.accepts_changed(cached_energy) and not anneal.accepts_changed(toy_energy)
    aux0 = (jnp.zeros((N, K), jnp.int32), jnp.zeros((), jnp.int32))
    prob = anneal.Problem(cached_energy, N, K, S, aux0)
    r = anneal.run(jax.random.key(5), prob, C, n_steps=200, chunk=CHUNK, params=PARAMS)
    prevV, bad = r.state.aux
    assert prevV.shape == (C, N, K) and bad.shape == (C,)
    np.testing.assert_array_equal(prevV, r.state.V)
    np.testing.assert_array_equal(bad, 0)
    assert r.best_energy > -1e8


def test_nan_energy_counts_as_inf():
    def nan_energy(V, aux):
        E, _ = toy_energy(V, None)
        return jnp.where(V[0, 0] == 0, jnp.nan, E), aux

    r = anneal.run(jax.random.key(2), anneal.Problem(nan_energy, N, K, S), C, n_steps=200,
                   chunk=CHUNK, params=PARAMS)
    E = np.asarray(r.state.energy)
    assert np.all(np.isfinite(np.asarray(r.state.best_energy)))
    assert np.all(np.asarray(r.state.V)[np.isfinite(E), 0, 0] != 0)
    assert not np.any(np.isnan(r.stats.quantiles))


def test_bad_mode_and_missing_steps():
    with pytest.raises(ValueError):
        anneal.init(jax.random.key(0), toy_energy, N, K, S, 8, PARAMS, mode="nope")
    with pytest.raises(ValueError):
        anneal.init(jax.random.key(0), toy_energy, N, K, S, 6, PARAMS, mode="tempering",
                    replicas=4)
    p = anneal.AnnealParams(sch.adaptive())
    with pytest.raises(ValueError):
        anneal.run(jax.random.key(0), TOY, 8, params=p)


# --- parallel tempering: detailed balance of the swap move ---------------------------------
E_TINY = np.array([0.0, 0.5, 1.5, 3.0])
T_LADDER = (1.0, 3.0)


def tiny_energy(V, aux):
    return jnp.asarray(E_TINY)[V[0, 0]], aux


def _boltzmann(T):
    w = np.exp(-E_TINY / T)
    return w / w.sum()


@pytest.mark.parametrize("replicas,parity", [(2, 0), (3, 1)])
def test_swap_move_preserves_product_boltzmann(replicas, parity):
    """Exact samples of prod_r pi_{T_r} stay distributed so after one swap sweep.

    Ladder T_r = ratio**(r / (R - 1)); with R = 3 and parity 1 only the pair (1, 2)
    may swap (rung 0 must not change at all)."""
    G = 30000
    ratio = 3.0
    Ts = ratio ** (np.arange(replicas) / (replicas - 1))
    rng = np.random.default_rng(replicas)
    x = np.stack([rng.choice(4, size=G, p=_boltzmann(T)) for T in Ts], 1)
    V = x.reshape(replicas * G, 1, 1).astype(np.int32)
    params = anneal.AnnealParams(sch.constant(1.0), ratio)
    st = anneal.init(jax.random.key(0), tiny_energy, 1, 1, 4, replicas * G, params,
                     V0=jnp.asarray(V), mode="tempering", replicas=replicas)
    T, _ = anneal._temperatures(st, params, "tempering", replicas, st.energy.dtype)
    np.testing.assert_allclose(T[:replicas], Ts)
    swap = jax.jit(anneal._swap, static_argnums=(3, 4))
    new, acc, tried = swap(jax.random.key(1), st, T, replicas, parity)
    y = np.asarray(new.V).reshape(G, replicas)
    lo = parity
    a, b = lo, lo + 1
    joint = np.zeros((4, 4))
    np.add.at(joint, (y[:, a], y[:, b]), 1.0 / G)
    expect = np.outer(_boltzmann(Ts[a]), _boltzmann(Ts[b]))
    assert np.abs(joint - expect).max() < 0.01
    for r in range(replicas):
        if r not in (a, b):
            np.testing.assert_array_equal(y[:, r], x[:, r])
    frac = float(acc.sum()) / G
    # exact mean swap probability under pi_a x pi_b
    Ei, Ej = np.meshgrid(E_TINY, E_TINY, indexing="ij")
    p_swap = np.minimum(1, np.exp((1 / Ts[a] - 1 / Ts[b]) * (Ei - Ej)))
    assert frac == pytest.approx((expect * p_swap).sum(), abs=0.01)
    assert int(tried.sum()) == G
    # swapped pairs really exchanged their states
    moved = np.asarray(acc).reshape(G, replicas)[:, a]
    np.testing.assert_array_equal(y[moved, a], x[moved, b])
    np.testing.assert_array_equal(y[moved, b], x[moved, a])


def test_tempering_samples_boltzmann_at_each_rung():
    """Metropolis moves + swaps every step: each rung samples its own Boltzmann law."""
    G = 4000
    params = anneal.AnnealParams(sch.constant(T_LADDER[0]), T_LADDER[1] / T_LADDER[0])
    prob = anneal.Problem(tiny_energy, 1, 1, 4)
    r = anneal.run(jax.random.key(9), prob, 2 * G, n_steps=60, chunk=CHUNK, params=params,
                   mode="tempering", replicas=2, swap_every=1, V0=jnp.zeros((1, 1), jnp.int32))
    y = np.asarray(r.state.V).reshape(G, 2)
    for rung in (0, 1):
        hist = np.bincount(y[:, rung], minlength=4) / G
        np.testing.assert_allclose(hist, _boltzmann(T_LADDER[rung]), atol=0.03)
    assert int(r.stats.swap_accepted.sum()) > 0
    np.testing.assert_array_equal(r.stats.swap_tried, G)  # the one pair, every step


def test_interrupt_returns_partial_result():
    def ctrl_c(p):
        if p.chunk == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        _run("chains", callback=ctrl_c)
    r = _run("chains", callback=ctrl_c, catch_interrupt=True)
    assert r.interrupted and r.steps == 2 * CHUNK and r.stats.best.shape == (2 * CHUNK,)


def test_chain_blocks_do_not_change_the_result(monkeypatch):
    """In a CPU device's share, chains beyond CHAIN_BLOCK run in lax.map blocks: the same
    states as one vmap."""
    out, loops = {}, {}
    monkeypatch.setattr(anneal, "cpu_share", lambda: True)  # as in a device's share
    for blk in (0, 8):
        monkeypatch.setattr(anneal, "CHAIN_BLOCK", blk)
        jax.clear_caches()  # the block size is read at trace time
        st = anneal.init(jax.random.key(3), toy_energy, N, K, S, 32, PARAMS)
        out[blk] = anneal.run_chunk(jax.random.key(4), st, PARAMS, 20, energy_fn=toy_energy,
                                    n_symbols=S)
        loops[blk] = str(jax.make_jaxpr(lambda s: anneal._step(
            jax.random.key(0), s, PARAMS, toy_energy, 10**6, 0, S, "chains", 1, 10))(st))
    jax.clear_caches()
    assert loops[8].count("scan") > loops[0].count("scan")  # the blocks are a lax.map
    (a, sa), (b, sb) = out[0], out[8]
    assert np.array_equal(a.V, b.V) and np.array_equal(a.best_V, b.best_V)
    assert np.array_equal(a.energy, b.energy) and np.array_equal(sa.quantiles, sb.quantiles)
    assert int(jnp.sum(a.accepted)) > 0
