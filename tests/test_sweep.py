"""jaxdex.sweep / jaxdex.tables: parsing, batching, results vs the unbatched engine, resume."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest
from jaxdex.kernels import anneal

from jaxdex import sweep as sw
from jaxdex import tables
from jaxdex.errors import UserError
from jaxdex.schedules_config import parse_schedule

ROOT = Path(__file__).resolve().parents[1]

# One static group (mode chains, 8 chains, chunk 20): every in-process run shares one
# compiled program; the CLI subprocesses use the same float64 programs (compile cache).
TOY = """
name = "toy"
dtype = "float64"
scenes = [{toy = "pattern", name = "toyA", n = 4, k = 2, symbols = 3}]
seeds = 3
batch = 2
[base]
schedule = "default"
chains = 8
n_steps = 60
chunk = 20
[[configs]]
name = "geo"
grid = {"schedule.T0" = [0.3, 2.0]}
"""


def _toy(tmp_path, text=TOY):
    p = tmp_path / "toy.toml"
    p.write_text(text)
    return p


def _parse(text):
    import tomllib

    return sw.parse_sweep(tomllib.loads(text), "s.toml")


@pytest.mark.parametrize(
    "text, needle",
    [
        ('scenes = []', "scenes"),
        ('scenes = ["planar_disk_2f"]\nseeds = 0', "seeds"),
        ('scenes = ["nope"]', "scenes[0].path"),
        ('scenes = ["planar_disk_2f"]\nbogus = 1', "bogus"),
        ('scenes = ["planar_disk_2f"]\n[base]\nn_steps = 10\nmode = "hot"', "mode"),
        ('scenes = ["planar_disk_2f"]\n[base]\nchains = 4', "n_steps"),
        ('scenes = ["planar_disk_2f"]\n[base]\nn_steps = 10\n[[configs]]\ngrid = {T0 = 1}',
         "grid.T0"),
        ('scenes = ["planar_disk_2f"]\n[base]\nn_steps = 10\nschedule = "nosuch"', "schedule"),
        ('scenes = ["planar_disk_2f"]\n[base]\nn_steps = 10\nschedule = {kind = "geometric",'
         ' T0 = 1.0, T_end = 2.0}', "T_end"),
        ('scenes = [{toy = "pattern", symbols = 1}]\n[base]\nn_steps = 5', "symbols"),
        ('scenes = ["planar_disk_2f"]\n[base]\nn_steps = 10\n[[configs]]\nname = "a"\n'
         '[[configs]]\nname = "a"', "distinct"),
        ('scenes = ["planar_disk_2f"]\n[base]\nn_steps = 10\n[[configs]]\n'
         'random = {samples = 2, axes = {"schedule.T0" = {low = 2, high = 1}}}', "low < high"),
    ],
)
def test_bad_sweeps_raise_one_line_user_errors(text, needle):
    with pytest.raises(UserError) as e:
        _parse(text)
    msg = str(e.value)
    assert needle in msg and "\n" not in msg and msg.startswith("s.toml")


def test_expansion_presets_and_batches():
    s = _parse(TOY + """
[[configs]]
name = "rnd"
scenes = ["toyA"]
schedule = "tempering"
[configs.random]
samples = 3
seed = 1
[configs.random.axes]
"schedule.T0" = {low = 0.1, high = 10, log = true}
ladder_ratio = [2.0, 5.0]
""")
    ids = [c.config_id for c in s.configs]
    assert ids[:2] == ["geo[T0=0.3]", "geo[T0=2]"] and len(ids) == 5
    geo = s.config("geo[T0=0.3]").settings
    # the preset's schedule is fitted to the sweep's budget: T(60) <= T_end, T(59) > T_end
    sched = parse_schedule(geo["schedule"])
    assert sched.n_steps() == 60 and float(sched.params.T0) == 0.3
    rnd = [s.config(i).settings for i in ids[2:]]
    assert all(r["mode"] == "tempering" and r["replicas"] == 8 for r in rnd)
    assert all(0.1 <= r["schedule"]["T0"] <= 10 for r in rnd)
    assert {r["ladder_ratio"] for r in rnd} <= {2.0, 5.0}
    # random points are reproducible
    assert [c.config_id for c in _parse(TOY).configs] == ids[:2]
    cells = s.cells()
    assert len(cells) == 5 * 3
    batches = sw.plan_batches(s)
    # geo: 6 cells in one static group -> 3 batches of 2; tempering: 9 cells -> 2,2,2,2,1
    assert [len(b.cells) for b in batches] == [2, 2, 2, 2, 2, 2, 2, 1]
    assert {b.size for b in batches} == {2}  # the last is padded, not recompiled
    assert sorted((c.config_id, c.seed) for b in batches for c in b.cells) == sorted(
        (c.config_id, c.seed) for c in cells)
    assert [b.batch_id for b in batches] == [b.batch_id for b in sw.plan_batches(s)]


def test_tables_roundtrip_and_dedup(tmp_path):
    t = tables.from_rows([
        {"scene": "a", "config_id": "x", "seed": 1, "v": 1.5, "ok": True},
        {"scene": "a", "config_id": "x", "seed": 0, "v": np.inf, "ok": False},
    ])
    tables.write_batch(tmp_path, "b1", t)
    t2 = tables.from_rows([{"scene": "a", "config_id": "x", "seed": 1, "v": 2.5, "ok": True}])
    tables.write_batch(tmp_path, "b2", t2)
    m = tables.merge(tmp_path)
    assert list(m["seed"]) == [0, 1] and list(m["v"]) == [np.inf, 2.5]
    c = tables.read_csv(tmp_path / "results.csv")
    assert list(c["seed"]) == [0, 1] and list(c["v"]) == [np.inf, 2.5]
    assert list(c["ok"]) == [False, True] and list(c["scene"]) == ["a", "a"]
    assert not list(tmp_path.glob("rows/.*"))  # no temporary files left behind


@pytest.fixture(scope="module")
def toy_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("toy")
    s = sw.load_sweep(_toy(d))
    return s, sw.run_sweep(s, d / "out", progress=False), d


def test_cells_equal_the_unbatched_engine(toy_run):
    s, t, _ = toy_run
    assert tables.n_rows(t) == 6
    sp = sw.toy_problem(n=4, k=2, symbols=3, dtype="float64")
    target = np.random.default_rng(0).integers(0, 3, size=(4, 2))
    for i in (0, 4):  # two cells: one per config
        cfg = s.config(str(t["config_id"][i])).settings
        params = anneal.AnnealParams(parse_schedule(cfg["schedule"]), cfg["ladder_ratio"])
        seed = int(t["seed"][i])
        ref = anneal.run(jax.random.PRNGKey(seed), sp.problem, 8, n_steps=60, chunk=20,
                         params=params)
        assert t["best_energy"][i] == pytest.approx(ref.best_energy)
        assert t["evaluations"][i] == ref.evaluations
        assert t["steps"][i] == ref.steps == 60
        # feasibility of the toy is V == V* (independent of the energy code)
        Vb = np.asarray(ref.state.best_V)
        exact = (Vb == target[None]).all(axis=(1, 2))
        assert bool(t["feasible"][i]) == bool(exact.any())
        if exact.any():
            first = int(np.nonzero(ref.stats.best < 0.5)[0][0])
            assert t["evaluations_to_feasible"][i] == 8 * (first + 2)
        else:
            assert np.isinf(t["evaluations_to_feasible"][i])
    assert set(t) >= set(sw.COLUMNS)


def test_sweep_outputs(toy_run):
    s, t, d = toy_run
    out = d / "out"
    assert (out / "sweep.json").is_file() and (out / "results.csv").is_file()
    tr = tables.read_parquet(out / "traces.parquet")
    assert set(tr["config_id"]) == set(t["config_id"])
    assert np.all(np.diff(tr["step"][(tr["config_id"] == "geo[T0=2]") & (tr["seed"] == 0)]) > 0)
    # a rerun finds every batch done and gives the same table
    again = sw.run_sweep(s, out, progress=False)
    for k in ("scene", "config_id", "seed", "best_energy", "compile_s"):
        assert list(again[k]) == list(t[k])


DET = ("scene", "config_id", "seed", "best_energy", "feasible", "evaluations_to_feasible",
       "steps_to_feasible", "acceptance", "evaluations", "steps", "batch_id")


@pytest.mark.slow
def test_sigkill_and_resume_gives_the_uninterrupted_rows(toy_run, tmp_path):
    _, ref, d = toy_run
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "jaxdex.cli", "sweep", str(_toy(d)), "--out", str(out),
           "--quiet"]
    env = {**os.environ, "JAXDEX_SWEEP_PAUSE_S": "3"}
    p = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    t0 = time.monotonic()
    while not list((out / "rows").glob("*.parquet")) and time.monotonic() - t0 < 240:
        time.sleep(0.05)
    p.send_signal(signal.SIGKILL)
    p.wait()
    first = tables.done_batches(out)
    assert 1 <= len(first) < 3, "the kill came too late to test resuming"
    assert not (out / "results.parquet").exists()
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    t = tables.read_results(out)
    assert tables.n_rows(t) == tables.n_rows(ref) == 6
    for k in DET:
        assert list(t[k]) == list(ref[k]), k
    c = tables.read_csv(out / "results.csv")
    assert list(c["best_energy"]) == list(ref["best_energy"])


def test_docstring_example_and_shipped_sweeps_parse():
    import tomllib

    block = sw.__doc__.split("::\n\n", 1)[1].split("\n\nA schedule", 1)[0]
    s = sw.parse_sweep(tomllib.loads("\n".join(ln[4:] for ln in block.splitlines())),
                       str(sw.SWEEP_DIR / "doc.toml"))
    assert len(s.configs) == 6 and len(s.cells()) == 3 * (2 * 3) + 4 * 3
    sched = sw.load_sweep("schedules")
    assert len(sched.scenes) >= 3 and len(sched.seeds) == 20 and len(sched.configs) >= 5
    assert len({c.settings["schedule"]["kind"] + c.settings["mode"]
                for c in sched.configs}) >= 5
    assert all(c.settings["chains"] * c.settings["n_steps"] == 16 * 150
               for c in sched.configs)  # equal budget
    assert sw.load_sweep("smoke").cells()


MIXED = """
name = "mixed"
dtype = "float64"
scenes = [{toy = "pattern", name = "toyM", n = 3, k = 2, symbols = 3, seed = 2}]
seeds = [0, 7]
batch = 2
[base]
chains = 8
n_steps = 40
chunk = 20
[[configs]]
name = "geo"
schedule = {kind = "geometric", T0 = 0.5, T_end = 1e-3}
[[configs]]
name = "lin"
schedule = {kind = "linear", T0 = 2.0, T_end = 1e-3}
[[configs]]
name = "adaptive"
schedule = {kind = "adaptive", T0 = 1.0, target0 = 0.6, target_decay = 0.95, gain = 0.3}
[[configs]]
name = "reheat"
schedule = "reheat"
[[configs]]
name = "tempering"
schedule = "tempering"
replicas = 4
"""


def test_schedule_kinds_share_one_program_and_equal_the_engine(tmp_path):
    """4 schedule kinds in one mode: one chunk program (+1 for tempering, +1 shared init);
    every cell equals anneal.run with its own (unmixed) schedule."""
    s = sw.load_sweep(_toy(tmp_path, MIXED))
    batches = sw.plan_batches(s)
    assert len(batches) == 5 and len({b.static for b in batches}) == 2
    n0 = len(sw.COMPILED)
    t = sw.run_sweep(s, tmp_path / "out", progress=False)
    assert sorted(sw.COMPILED[n0:]) == ["chunk", "chunk", "init"]
    sp = sw.toy_problem(n=3, k=2, symbols=3, seed=2, dtype="float64")
    for i in range(tables.n_rows(t)):
        cfg = s.config(str(t["config_id"][i])).settings
        params = anneal.AnnealParams(parse_schedule(cfg["schedule"]), cfg["ladder_ratio"])
        ref = anneal.run(jax.random.PRNGKey(int(t["seed"][i])), sp.problem, 8, n_steps=40,
                         chunk=20, params=params, mode=cfg["mode"], replicas=cfg["replicas"],
                         swap_every=cfg["swap_every"])
        got = {k: t[k][i] for k in ("best_energy", "evaluations", "steps", "acceptance")}
        want = {"best_energy": ref.best_energy, "evaluations": ref.evaluations,
                "steps": ref.steps,
                "acceptance": float(np.sum(np.asarray(ref.state.accepted))
                                    / max(int(np.sum(np.asarray(ref.state.step))), 1))}
        assert got == pytest.approx(want), (t["config_id"][i], t["seed"][i])
    # the kinds really differ (the selection is not stuck on one member)
    tr = tables.read_parquet(tmp_path / "out" / "traces.parquet")
    last = {c: tr["temperature"][(tr["config_id"] == c) & (tr["seed"] == 0)][-1]
            for c in ("geo", "lin", "adaptive")}
    assert len({round(float(v), 9) for v in last.values()}) == 3


def test_live_programs_are_bounded(tmp_path, monkeypatch):
    """With at most one compiled program alive, the sweep compiles again what it dropped
    and gives the same rows."""
    s = sw.load_sweep(_toy(tmp_path, MIXED))
    ref = sw.run_sweep(s, tmp_path / "ref", progress=False)
    monkeypatch.setattr(sw, "LIVE_PROGRAMS", 1)
    monkeypatch.setattr(sw, "_PROGRAMS", {})  # as a new process
    monkeypatch.setattr(sw, "_LIVE", sw.OrderedDict())
    n0 = len(sw.COMPILED)
    t = sw.run_sweep(s, tmp_path / "out", progress=False)
    assert len(sw.COMPILED) - n0 > 3  # dropped programs were compiled again
    alive = [c for v in sw._PROGRAMS.values() for c in v if isinstance(c, dict)]
    assert sum(len(c) for c in alive) <= 1 and len(sw._LIVE) <= 1
    for col in ("config_id", "seed", "best_energy", "evaluations", "acceptance"):
        assert list(t[col]) == list(ref[col]), col


def test_auto_dtype_is_float64_for_2d_scenes_only():
    s = _parse('dtype = "auto"\nscenes = ["planar_disk_2f", {toy = "pattern"}]\n'
               '[base]\nn_steps = 10')
    assert sw.needs_x64(s) and not sw.needs_x64(_parse(
        'dtype = "auto"\nscenes = ["sphere_3f_roll"]\n[base]\nn_steps = 10'))
    disk = sw.build_sweep_problem(s.scenes[0], "auto")  # the suite runs with x64 on
    assert disk.dtype == "float64" and disk.problem.k == 2
    assert sw.build_sweep_problem(s.scenes[1], "auto").dtype == "float32"
    with pytest.raises(UserError, match="auto"):
        _parse('dtype = "half"\nscenes = ["planar_disk_2f"]\n[base]\nn_steps = 10')
