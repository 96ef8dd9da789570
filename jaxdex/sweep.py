"""Batch sweeps: scenes x configs x seeds, run in few compiled programs, resumable.

Sweep TOML (``configs/sweeps/*.toml``)::

    name = "smoke"
    scenes = ["planar_disk_2f",                       # configs/scenes/<name>.toml, or a path,
              {path = "planar_box_3f", name = "box8", planner = {phases = 8}},  # + overrides
              {toy = "pattern", n = 6, k = 3, symbols = 5}]  # synthetic (tests, smoke)
    seeds = 3                 # 0..2, or a list [0, 5, 9]
    batch = 32                # most cells per compiled batch (the last one is padded)
    dtype = "float32"         # or "float64", or "auto": float64 for 2D scenes, else float32

    [base]                    # defaults of every config
    schedule = "default"      # preset name (configs/schedules) or an inline table
    mode = "chains"           # single | chains | tempering | random | greedy
    chains = 32
    n_steps = 200             # steps per chain (the budget)
    chunk = 50
    replicas = 4              # tempering slots per group
    swap_every = 10
    ladder_ratio = 10.0

    [[configs]]               # optional (default: one config = base)
    name = "geo"
    schedule = {kind = "geometric", T0 = 3.0, T_end = 1e-2}
    grid = {"schedule.T0" = [1.0, 3.0]}     # cartesian product over these values

    [[configs]]
    name = "rnd"
    scenes = ["box8"]         # optional: only these scenes
    [configs.random]          # random sampler: ranges (log or linear) or choices
    samples = 4
    seed = 0
    [configs.random.axes]
    "schedule.T0" = {low = 0.1, high = 10, log = true}
    chains = [16, 32]

A schedule given by a step count (geometric/linear without alpha/delta, or a preset)
is fitted to the config's ``n_steps`` (for ``reheating`` presets, the base step count,
period and patience are scaled by the same factor).

Running: cells with the same scene and static settings (mode, chains, replicas,
swap_every, chunk) form a group; a group is split into batches of at most ``batch``
cells, each batch is one ``jax.vmap`` over (key, AnnealParams) of the engine's ``init``
and ``run_chunk`` (seeds and schedule floats are batch axes), so a group compiles one
chunk program. Schedule kinds are not static here: when a scene's configs use several
kinds, every cell runs a :class:`MixedSchedule` (all kinds' floats plus an index) whose
numbers equal those of the cell's own schedule. The init program does not depend on the
mode, so a scene compiles 1 init program per chain count and batch size plus 1 chunk
program per static group (``COMPILED`` lists the compiles of the process).
Cell key: ``PRNGKey(seed)``, split as ``anneal.run`` does, so a
cell reproduces ``anneal.run(PRNGKey(seed), ...)`` and ``jaxdex plan --seed`` (the same
seed gives the same random numbers in every config: common random numbers).

Table (one row per scene x config x seed; see :data:`COLUMNS`): ``feasible`` means the
best energy found is below ``feasible_threshold`` = the smallest active indicator weight
(min of Kc, Ke and Kw when workspaces exist): then every collision, equilibrium and
workspace indicator term of that V is zero (relaxed force solve of the energy; all
other terms are >= 0). It is a sufficient condition; a plan whose force/change terms
alone exceed the threshold counts as infeasible, and the goal-contact distance is not
part of it. ``evaluations_to_feasible``: energy evaluations of all chains of the cell
(initial ones included) until the first chain was feasible (inf if never);
``time_to_feasible``: the cell's share of the batch wall time (batch time / batch size)
up to that step (inf if never); ``compile_s``: compile time of the batch's programs
(0 when reused); ``run_s``: the cell's share of the batch's run time.

Resume / scale-out: each batch writes ``DIR/rows/<batch_id>.parquet`` (and its traces)
atomically; a rerun skips finished batches, so killed at any moment and rerun it ends
with exactly the rows of an uninterrupted run. With several processes, process p runs
batches i with i % P == p, writes ``DIR/done/<p>``, and process 0 merges when all
processes are done. (``JAXDEX_SWEEP_PAUSE_S``: seconds to sleep after each batch, a
testing aid for kill-and-resume tests.)
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import os
import time
import tomllib
from collections import OrderedDict
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from jaxdex import tables
from jaxdex.errors import UserError, user_error

ROOT = Path(__file__).resolve().parents[1]
DTYPES = ("float32", "float64", "auto")  # auto: float64 for 2D scenes (as jaxdex.plan)
SCENE_DIR = ROOT / "configs" / "scenes"
SWEEP_DIR = ROOT / "configs" / "sweeps"
CONFIG_KEYS = ("schedule", "mode", "chains", "n_steps", "chunk", "replicas", "swap_every",
               "ladder_ratio")
_TOP = ("name", "description", "scenes", "seeds", "batch", "dtype", "base", "configs",
        "grid", "random", "problem")
_ENTRY = (*CONFIG_KEYS, "name", "grid", "random", "scenes")
FEASIBLE_NOTE = (
    "feasible: best energy < feasible_threshold = min of the active indicator weights "
    "(Kc, Ke, Kw); then every collision, equilibrium and workspace indicator of that V is "
    "zero (relaxed force solve). Sufficient, not necessary; goal distance not included. "
    "evaluations_to_feasible: energy evaluations of all chains of the run until the first "
    "feasible chain (inf: never)."
)
COLUMNS = (
    "scene", "config_id", "seed", "mode", "schedule", "chains", "n_steps",
    "evaluations_to_feasible", "time_to_feasible", "steps_to_feasible", "best_energy",
    "feasible", "feasible_threshold", "acceptance", "evaluations", "steps", "compile_s",
    "run_s", "batch_id", "batch_size",
)


# --------------------------------------------------------------------------- parsing


@dataclass(frozen=True)
class SceneEntry:
    """A scene of the sweep: ``label`` (the table's ``scene``), where it comes from."""

    label: str
    path: str | None = None
    overrides: Mapping[str, Any] = field(default_factory=dict)
    toy: Mapping[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        if self.toy is not None:
            return {"name": self.label, "toy": dict(self.toy)}
        return {"name": self.label, "path": self.path, **dict(self.overrides)}


@dataclass(frozen=True)
class ConfigEntry:
    """A resolved config: id, plain settings (JSON-ready), axis values."""

    config_id: str
    settings: Mapping[str, Any]
    axes: Mapping[str, Any] = field(default_factory=dict)
    scenes: tuple[str, ...] | None = None  # None = every scene


@dataclass(frozen=True)
class Cell:
    """One run: a scene label, a config id and a seed."""

    scene: str
    config_id: str
    seed: int


@dataclass(frozen=True)
class Sweep:
    """A parsed sweep (see module docstring)."""

    name: str
    where: str
    scenes: tuple[SceneEntry, ...]
    configs: tuple[ConfigEntry, ...]
    seeds: tuple[int, ...]
    batch: int = 32
    dtype: str = "float32"
    problem: Mapping[str, Any] = field(default_factory=dict)
    description: str = ""
    pad_to_batch: bool = False  # every batch padded to ``batch`` cells (one compile)

    def cells(self) -> list[Cell]:
        """Every scene x config x seed, in that order."""
        return [Cell(s.label, c.config_id, int(seed)) for s in self.scenes for c in self.configs
                if c.scenes is None or s.label in c.scenes for seed in self.seeds]

    def config(self, config_id: str) -> ConfigEntry:
        return next(c for c in self.configs if c.config_id == config_id)

    def scene(self, label: str) -> SceneEntry:
        return next(s for s in self.scenes if s.label == label)

    def to_dict(self) -> dict[str, Any]:
        """The resolved sweep, JSON-ready."""
        return {
            "name": self.name, "source": self.where, "description": self.description,
            "scenes": [s.to_dict() for s in self.scenes],
            "configs": [{"config_id": c.config_id, "axes": dict(c.axes),
                         "scenes": list(c.scenes) if c.scenes is not None else "all",
                         **c.settings} for c in self.configs],
            "seeds": list(self.seeds), "batch": self.batch, "dtype": self.dtype,
            "problem": dict(self.problem), "cells": len(self.cells()),
            "feasible": FEASIBLE_NOTE,
        }


def _deep_merge(a: Mapping[str, Any], b: Mapping[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(dict(a))
    for k, v in b.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _set_dotted(d: dict[str, Any], key: str, value: Any) -> None:
    parts = key.split(".")
    for p in parts[:-1]:
        if not isinstance(d.get(p), dict):
            d[p] = {}
        d = d[p]
    d[parts[-1]] = value


def _preset(name: str, where: str, key: str) -> dict[str, Any]:
    from jaxdex.schedules_config import PRESET_DIR, preset_names

    p = Path(name)
    if not p.suffix:
        p = PRESET_DIR / f"{name}.toml"
    elif not p.is_absolute() and not p.is_file():
        p = Path(where).parent / p
    if not p.is_file():
        raise user_error(where, key, name, "a schedule preset (" + ", ".join(preset_names())
                         + ") or a schedule TOML file")
    try:
        return tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{p}: TOML syntax error: {' '.join(str(exc).split())}") from None


def _fit_steps(table: dict[str, Any], n_to: int, n_ref: int | None) -> dict[str, Any]:
    """Fit a step-count schedule table to ``n_to`` steps (see module docstring)."""
    t = copy.deepcopy(table)
    kind = t.get("kind")
    if kind in ("geometric", "linear"):
        rate = "alpha" if kind == "geometric" else "delta"
        if rate not in t:
            t["n_steps"] = int(n_to)
    elif kind == "reheating" and n_ref and isinstance(t.get("base"), dict):
        f = n_to / n_ref
        b = t["base"]
        if b.get("kind") in ("geometric", "linear") and "n_steps" in b:
            b["n_steps"] = max(1, int(round(b["n_steps"] * f)))
        for k in ("period", "patience"):
            if isinstance(t.get(k), int | float) and math.isfinite(t[k]):
                t[k] = max(1, int(round(t[k] * f)))
    return t


def resolve_settings(raw: Mapping[str, Any], where: str, key: str,
                     schedule_overrides: Mapping[str, Any] | None = None,
                     explicit: Sequence[str] | None = None) -> dict[str, Any]:
    """Plain config settings (schedule table + engine settings), validated.

    ``raw``: merged base/config/axes keys; ``schedule_overrides``: dotted keys inside the
    schedule table (e.g. ``{"T0": 2.0, "base.n_steps": 100}``) applied after the preset
    is loaded; ``explicit``: keys set by the config itself (they beat a preset's
    mode/replicas/swap_every/ladder_ratio; base keys do not). Returns a dict with every
    key of CONFIG_KEYS (schedule as a table) plus ``preset`` (name or None).
    """
    from jaxdex.schedules_config import parse_anneal

    for k in raw:
        if k not in CONFIG_KEYS:
            raise user_error(where, f"{key}.{k}", raw[k], "one of the keys " + ", ".join(
                CONFIG_KEYS))
    from jaxdex.kernels.anneal import MODES

    if "mode" in raw and raw["mode"] not in MODES:
        raise user_error(where, f"{key}.mode", raw["mode"], "one of " + ", ".join(MODES))
    sched = raw.get("schedule", "default")
    anneal: dict[str, Any] = {}
    preset = None
    n_ref = None
    if isinstance(sched, str):
        preset = sched
        data = _preset(sched, where, f"{key}.schedule")
        sched = data.get("schedule", {})
        a = dict(data.get("anneal", {}))
        n_ref = a.get("n_steps") or (sched.get("n_steps") if isinstance(sched, dict) else None)
        for k in ("mode", "replicas", "swap_every", "ladder_ratio"):
            if k in a:
                anneal[k] = a[k]
    elif not isinstance(sched, Mapping):
        raise user_error(where, f"{key}.schedule", sched, "a preset name or a table")
    sched = copy.deepcopy(dict(sched))
    fit = preset is not None or "n_steps" not in sched
    for k, v in (schedule_overrides or {}).items():
        _set_dotted(sched, k, v)
        if k == "n_steps":
            fit = False
    for k in ("mode", "chains", "n_steps", "chunk", "replicas", "swap_every", "ladder_ratio"):
        if k in raw and (k not in anneal or explicit is None or k in explicit):
            anneal[k] = raw[k]
    n_steps = anneal.get("n_steps")
    if n_steps is None:
        raise user_error(where, f"{key}.n_steps", None, "a step count per chain")
    if isinstance(n_steps, bool) or not isinstance(n_steps, int) or n_steps < 1:
        raise user_error(where, f"{key}.n_steps", n_steps, "an integer >= 1")
    sched = _fit_steps(sched, n_steps, n_ref) if fit else sched
    mode = anneal.get("mode", "chains")
    if mode == "single":
        anneal["chains"] = 1
    if mode == "tempering":
        anneal.setdefault("replicas", 4)
    cfg = parse_anneal({"schedule": sched, "anneal": anneal}, where)
    chunk = min(cfg.chunk, n_steps)
    return {
        "schedule": sched,
        "preset": preset,
        "mode": cfg.mode,
        "chains": int(cfg.chains or 1),
        "n_steps": int(n_steps),
        "chunk": int(chunk),
        "replicas": int(cfg.replicas if cfg.mode == "tempering" else 1),
        "swap_every": int(cfg.swap_every),
        "ladder_ratio": float(cfg.params.ladder_ratio),
    }


def _axes_points(spec: Any, kind: str, where: str, key: str) -> list[dict[str, Any]]:
    if not isinstance(spec, Mapping):
        raise user_error(where, key, spec, "a table")
    if kind == "grid":
        axes = spec
        for k, v in axes.items():
            if not isinstance(v, list) or not v:
                raise user_error(where, f"{key}.{k}", v, "a non-empty list of values")
        names = list(axes)
        return [dict(zip(names, combo, strict=True))
                for combo in itertools.product(*(axes[n] for n in names))]
    for k in spec:
        if k not in ("samples", "seed", "axes"):
            raise user_error(where, f"{key}.{k}", spec[k], "one of samples, seed, axes")
    m = spec.get("samples")
    if isinstance(m, bool) or not isinstance(m, int) or m < 1:
        raise user_error(where, f"{key}.samples", m, "an integer >= 1")
    axes = spec.get("axes")
    if not isinstance(axes, Mapping) or not axes:
        raise user_error(where, f"{key}.axes", axes, "a non-empty table of axes")
    rng = np.random.default_rng(int(spec.get("seed", 0)))
    pts: list[dict[str, Any]] = [{} for _ in range(m)]
    for k, v in axes.items():
        if isinstance(v, list) and v:
            idx = rng.integers(0, len(v), size=m)
            for p, i in zip(pts, idx, strict=True):
                p[k] = v[int(i)]
        elif isinstance(v, Mapping) and {"low", "high"} <= set(v):
            lo, hi = float(v["low"]), float(v["high"])
            log = bool(v.get("log", False))
            if not hi > lo or (log and lo <= 0):
                raise user_error(where, f"{key}.axes.{k}", dict(v),
                                 "low < high (and low > 0 with log = true)")
            u = rng.uniform(0.0, 1.0, size=m)
            x = np.exp(np.log(lo) + u * (np.log(hi) - np.log(lo))) if log else lo + u * (hi - lo)
            integer = bool(v.get("integer", False))
            for p, xi in zip(pts, x, strict=True):
                p[k] = int(round(xi)) if integer else float(f"{xi:.6g}")
        else:
            raise user_error(where, f"{key}.axes.{k}", v,
                             "a list of choices or a table {low, high, log}")
    return pts


def _fmt_axis(v: Any) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def _scene_entry(raw: Any, i: int, where: str) -> SceneEntry:
    key = f"scenes[{i}]"
    if isinstance(raw, str):
        raw = {"path": raw}
    if not isinstance(raw, Mapping):
        raise user_error(where, key, raw, "a scene name, a path or a table")
    raw = dict(raw)
    if "toy" in raw:
        toy = {**TOY_DEFAULTS, **{k: v for k, v in raw.items() if k != "name"}}
        for k, v in toy.items():
            if k == "toy":
                if v != "pattern":
                    raise user_error(where, f"{key}.toy", v, "'pattern'")
            elif k not in TOY_DEFAULTS or isinstance(v, bool) or not isinstance(
                    v, int) or v < (2 if k == "symbols" else 0 if k == "seed" else 1):
                raise user_error(where, f"{key}.{k}", v, "an integer toy setting (n, k, "
                                 "symbols >= 2, seed)")
        label = str(raw.get("name", f"toy{i}"))
        return SceneEntry(label, toy=toy)
    path = raw.pop("path", None)
    if not isinstance(path, str):
        raise user_error(where, f"{key}.path", path, "a scene name or a TOML path")
    label = str(raw.pop("name", Path(path).stem))
    p = Path(path)
    if not p.suffix:
        p = SCENE_DIR / f"{path}.toml"
    elif not p.is_absolute() and not p.is_file():
        p = Path(where).parent / p
    if not p.is_file():
        names = ", ".join(sorted(q.stem for q in SCENE_DIR.glob("*.toml")))
        raise user_error(where, f"{key}.path", path, f"a scene TOML file or one of {names}")
    return SceneEntry(label, str(p), raw)


def parse_sweep(data: Mapping[str, Any], where: str = "<sweep>") -> Sweep:
    """Validate a sweep document and expand its configs (see module docstring)."""
    if not isinstance(data, Mapping):
        raise user_error(where, "sweep", data, "a table")
    for k in data:
        if k not in _TOP:
            raise user_error(where, k, data[k], "one of the keys " + ", ".join(_TOP))
    raw_scenes = data.get("scenes")
    if not isinstance(raw_scenes, list) or not raw_scenes:
        raise user_error(where, "scenes", raw_scenes, "a non-empty list of scenes")
    scenes = tuple(_scene_entry(s, i, where) for i, s in enumerate(raw_scenes))
    labels = [s.label for s in scenes]
    if len(set(labels)) != len(labels):
        raise user_error(where, "scenes", labels, "distinct scene names")
    seeds_raw = data.get("seeds", 1)
    if isinstance(seeds_raw, int) and not isinstance(seeds_raw, bool) and seeds_raw >= 1:
        seeds = tuple(range(seeds_raw))
    elif (isinstance(seeds_raw, list) and seeds_raw and all(
            isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds_raw)
          and len(set(seeds_raw)) == len(seeds_raw)):
        seeds = tuple(int(s) for s in seeds_raw)
    else:
        raise user_error(where, "seeds", seeds_raw,
                         "a count >= 1 or a list of distinct integers >= 0")
    batch = data.get("batch", 32)
    if isinstance(batch, bool) or not isinstance(batch, int) or batch < 1:
        raise user_error(where, "batch", batch, "an integer >= 1")
    dtype = data.get("dtype", "float32")
    if dtype not in DTYPES:
        raise user_error(where, "dtype", dtype, "'float32', 'float64' or 'auto'")
    base = data.get("base", {})
    if not isinstance(base, Mapping):
        raise user_error(where, "base", base, "a table")
    problem = data.get("problem", {})
    if not isinstance(problem, Mapping):
        raise user_error(where, "problem", problem, "a table of build_problem options")
    entries = data.get("configs", [{}])
    if not isinstance(entries, list) or not entries:
        raise user_error(where, "configs", entries, "a non-empty list of config tables")
    configs: list[ConfigEntry] = []
    for i, e in enumerate(entries):
        key = f"configs[{i}]"
        if not isinstance(e, Mapping):
            raise user_error(where, key, e, "a table")
        for k in e:
            if k not in _ENTRY:
                raise user_error(where, f"{key}.{k}", e[k], "one of the keys " + ", ".join(
                    _ENTRY))
        own = {k: v for k, v in e.items() if k in CONFIG_KEYS}
        merged = _deep_merge(base, own)
        if isinstance(own.get("schedule"), Mapping):
            merged["schedule"] = copy.deepcopy(dict(own["schedule"]))
        name = e.get("name")
        if name is None:
            s = merged.get("schedule", "default")
            name = (s if isinstance(s, str) else s.get("kind", "schedule"))
            name = f"{name}-{merged.get('mode', 'chains')}" if "mode" in own else name
        name = str(name)
        only = e.get("scenes")
        if only is not None:
            if not isinstance(only, list) or not only or any(x not in labels for x in only):
                raise user_error(where, f"{key}.scenes", only,
                                 "a non-empty list of scene names of this sweep")
            only = tuple(only)
        points: list[dict[str, Any]] = [{}]
        for kind in ("grid", "random"):
            spec = e.get(kind, data.get(kind))
            if spec is not None:
                points = [{**p, **q} for p in points
                          for q in _axes_points(spec, kind, where, f"{key}.{kind}")]
        for pt in points:
            m = copy.deepcopy(merged)
            over = {}
            for k, v in pt.items():
                if k.startswith("schedule."):
                    over[k.removeprefix("schedule.")] = v
                else:
                    _set_dotted(m, k, v)
            settings = resolve_settings(m, where, key, over, explicit=[*own, *pt])
            cid = name if not pt else name + "[" + ",".join(
                f"{k.removeprefix('schedule.')}={_fmt_axis(v)}" for k, v in pt.items()) + "]"
            configs.append(ConfigEntry(cid, settings, pt, only))
    ids = [c.config_id for c in configs]
    if len(set(ids)) != len(ids):
        dup = sorted({i for i in ids if ids.count(i) > 1})
        raise user_error(where, "configs", dup, "distinct config names")
    return Sweep(str(data.get("name", Path(where).stem)), where, scenes, tuple(configs), seeds,
                 batch, dtype, dict(problem), str(data.get("description", "")))


def load_sweep(path: str | Path) -> Sweep:
    """Read and validate a sweep TOML file (a name looks in configs/sweeps/)."""
    p = Path(path)
    if not p.suffix and (SWEEP_DIR / f"{p}.toml").is_file():
        p = SWEEP_DIR / f"{p}.toml"
    try:
        data = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise UserError(f"{path}: file not found: expected a sweep TOML file") from None
    except IsADirectoryError:
        raise UserError(f"{path}: is a directory: expected a sweep TOML file") from None
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{path}: TOML syntax error: {' '.join(str(exc).split())}") from None
    return parse_sweep(data, str(p))


# --------------------------------------------------------------------------- problems


TOY_DEFAULTS = {"toy": "pattern", "n": 6, "k": 3, "symbols": 5, "seed": 0}


def _toy_energy(target: Any, one: Any, V: Any, aux: Any) -> tuple[Any, Any]:
    import jax.numpy as jnp

    return jnp.sum(V != target).astype(one.dtype) * one, aux


def toy_problem(n: int = 6, k: int = 3, symbols: int = 5, seed: int = 0,
                dtype: str = "float32") -> SweepProblem:
    """Synthetic problem: E(V) = number of entries differing from a hidden random V*.

    Feasible (E < 0.5) iff V = V*; a cheap stand-in for scene energies (tests, smoke).
    """
    import jax.numpy as jnp
    from jax.tree_util import Partial

    from jaxdex.kernels import anneal

    target = np.random.default_rng(seed).integers(0, symbols, size=(n, k)).astype(np.int32)
    fn = Partial(_toy_energy, jnp.asarray(target), jnp.ones((), jnp.dtype(dtype)))
    return SweepProblem(anneal.Problem(fn, n, k, symbols, None), 0.5, ("toy", n, k, symbols),
                        str(jnp.dtype(dtype)))


class SweepProblem(NamedTuple):
    """What a batch needs from a scene: the engine Problem, the feasibility bound and the
    float dtype of its energy."""

    problem: Any  # kernels.anneal.Problem
    threshold: float
    static_key: Any  # hashable: identifies the energy's static part
    dtype: str = "float32"


def needs_x64(sweep: Sweep) -> bool:
    """Whether the sweep needs ``jax_enable_x64`` (float64, or auto with a 2D scene)."""
    return sweep.dtype == "float64" or sweep.dtype == "auto" and any(
        s.toy is None and int(_load_scene_entry(s).dim) == 2 for s in sweep.scenes)


def _load_scene_entry(entry: SceneEntry) -> Any:
    from jaxdex.scene import load_scene, parse_scene

    if not entry.overrides:
        return load_scene(entry.path)
    data = tomllib.loads(Path(entry.path).read_text())
    data = _deep_merge(data, entry.overrides)
    return parse_scene(data, entry.path, path=entry.path, default_name=Path(entry.path).stem)


def build_sweep_problem(entry: SceneEntry, dtype: str = "float32",
                        options: Mapping[str, Any] | None = None) -> SweepProblem:
    """The energy of a scene entry (jaxdex.problem + kernels.energy, or the toy).

    ``dtype`` "auto": float64 for 2D scenes when x64 is enabled, else float32.
    """
    import jax
    import jax.numpy as jnp

    from jaxdex.kernels import anneal

    if entry.toy is not None:
        return toy_problem(**{k: v for k, v in entry.toy.items() if k != "toy"},
                           dtype="float32" if dtype == "auto" else dtype)
    from jaxdex.kernels import energy as ken
    from jaxdex.problem import build_problem

    scene = _load_scene_entry(entry)
    if dtype == "auto":
        x64 = bool(jax.config.read("jax_enable_x64"))
        dtype = "float64" if int(scene.dim) == 2 and x64 else "float32"
    pr = build_problem(scene, dtype=jnp.dtype(dtype), **dict(options or {}))
    st, arr = pr.static, pr.arrays
    w = arr.weights
    active = [float(w.Kc), float(w.Ke)] + ([float(w.Kw)] if float(w.Kw) > 0 else [])
    active = [x for x in active if x > 0]
    thr = min(active) if active else math.inf
    fn = ken.make_energy_fn(st, arr)
    prob = anneal.Problem(fn, st.n, st.k, st.n_symbols, ken.empty_cache(st, arr))
    return SweepProblem(prob, thr, ("scene", st), str(jnp.dtype(dtype)))


# --------------------------------------------------------------------------- batches


@dataclass(frozen=True)
class Batch:
    """Cells run together in one vmapped program (padded to ``size`` by repetition)."""

    batch_id: str
    scene: str
    cells: tuple[Cell, ...]
    size: int
    static: tuple


def _static_of(settings: Mapping[str, Any]) -> tuple:
    """What must be equal for cells to share a compiled chunk program (the schedule kind
    need not be: a scene's kinds run as one :class:`MixedSchedule`)."""
    return (settings["mode"], settings["chains"], settings["replicas"], settings["swap_every"],
            settings["chunk"])


def plan_batches(sweep: Sweep) -> list[Batch]:
    """Deterministic batches of the sweep (independent of what is already done)."""
    groups: dict[tuple, list[Cell]] = {}
    for c in sweep.cells():
        st = _static_of(sweep.config(c.config_id).settings)
        groups.setdefault((c.scene, st), []).append(c)
    out = []
    for gi, ((scene, st), cells) in enumerate(groups.items()):
        size = sweep.batch if sweep.pad_to_batch else min(sweep.batch, len(cells))
        for j in range(0, len(cells), size):
            part = tuple(cells[j:j + size])
            h = hashlib.sha1(json.dumps(
                [[c.scene, c.config_id, c.seed, sweep.config(c.config_id).settings]
                 for c in part] + [sweep.dtype, dict(sweep.problem),
                                   sweep.scene(scene).to_dict()],
                sort_keys=True, default=str).encode()).hexdigest()[:10]
            out.append(Batch(f"g{gi:03d}b{j // size:04d}-{h}", scene, part, size, st))
    return out


def _pick(index: Any, xs: Sequence[Any]) -> Any:
    """``xs[index]`` for a traced integer index (elementwise select; exact)."""
    import jax.numpy as jnp

    out = xs[0]
    for i, x in enumerate(xs[1:], start=1):
        out = jnp.where(index == i, x, out)
    return out


def _pick_tree(index: Any, trees: Sequence[Any]) -> Any:
    import jax

    return jax.tree_util.tree_map(lambda *xs: _pick(index, xs), *trees)


class MixedSchedule:
    """Several schedule kinds behind one pytree, so that cells of different kinds share
    one compiled program: ``members`` (one Schedule per kind, static kinds, float
    leaves) and ``index`` (int, which member this cell uses). Each method evaluates
    every member (scalar work) and selects the indexed one, so a cell's numbers equal
    those of its own Schedule. Duck-types :class:`jaxdex.kernels.schedules.Schedule`
    for :mod:`jaxdex.kernels.anneal` (init, t0, temperature, update, T_end)."""

    kind = "mixed"

    def __init__(self, index: Any, members: tuple):
        self.index = index
        self.members = tuple(members)

    def tree_flatten(self):
        return (self.index, self.members), None

    @classmethod
    def tree_unflatten(cls, aux, children):
        return cls(children[0], children[1])

    def __repr__(self) -> str:
        return f"MixedSchedule({self.index!r}, {[m.kind for m in self.members]})"

    @property
    def T_end(self) -> Any:
        return _pick(self.index, [m.T_end for m in self.members])

    def init(self, dtype: Any = None) -> Any:
        return _pick_tree(self.index, [m.init(dtype) for m in self.members])

    def t0(self) -> Any:
        return _pick(self.index, [m.t0() for m in self.members])

    def temperature(self, state: Any, step: Any) -> Any:
        return _pick(self.index, [m.temperature(state, step) for m in self.members])

    def update(self, state: Any, step: Any, accepted: Any, improved: Any) -> Any:
        return _pick_tree(self.index, [m.update(state, step, accepted, improved)
                                       for m in self.members])

    def __call__(self, step: Any) -> Any:
        return self.temperature(self.init(), step)

    def n_steps(self) -> None:
        return None


_MIXED_REGISTERED: list[bool] = []


def _register_mixed() -> None:
    import jax

    if not _MIXED_REGISTERED:
        jax.tree_util.register_pytree_node_class(MixedSchedule)
        _MIXED_REGISTERED.append(True)


def schedules_of(sweep: Sweep, scene: str) -> tuple[list[Any], dict[str, int]]:
    """The scene's distinct schedule structures (one representative Schedule each, in
    order of first appearance) and the member index of each of its configs."""
    import jax

    from jaxdex.schedules_config import parse_schedule

    reps: list[Any] = []
    sigs: list[Any] = []
    index: dict[str, int] = {}
    for c in sweep.configs:
        if c.scenes is not None and scene not in c.scenes:
            continue
        s = parse_schedule(c.settings["schedule"], sweep.where)
        sig = jax.tree_util.tree_structure(s)
        if sig not in sigs:
            sigs.append(sig)
            reps.append(s)
        index[c.config_id] = sigs.index(sig)
    return reps, index


def cell_schedule(sweep: Sweep, scene: str, config_id: str,
                  members: tuple[list[Any], dict[str, int]] | None = None) -> Any:
    """The Schedule a cell runs with: its own, or a MixedSchedule when the scene's
    configs use several schedule kinds (one compiled program for all of them).
    ``members``: ``schedules_of(sweep, scene)`` when already computed."""
    from jaxdex.schedules_config import parse_schedule

    _register_mixed()
    own = parse_schedule(sweep.config(config_id).settings["schedule"], sweep.where)
    reps, index = members if members is not None else schedules_of(sweep, scene)
    if len(reps) == 1:
        return own
    i = index[config_id]
    return MixedSchedule(i, tuple(own if j == i else r for j, r in enumerate(reps)))


_PROGRAMS: dict = {}


def _programs(static: tuple, n: int, k: int, S: int):
    """Jitted vmapped init and chunk functions for one static group.

    init does not depend on the mode (the tempering rungs are an argument), so every
    group of a scene with the same chain count and batch size shares one init program.
    """
    import jax

    from jaxdex.kernels import anneal

    mode, chains, replicas, swap_every, chunk = static
    key = (static, n, k, S)
    if key in _PROGRAMS:
        return _PROGRAMS[key]
    ikey = ("init", chains, n, k, S)
    if ikey not in _PROGRAMS:

        @jax.jit
        def init(keys, params, fn, aux0, rung):
            return jax.vmap(lambda kk, p: anneal.init(
                kk, fn, n, k, S, chains, p, aux0=aux0)._replace(rung=rung))(keys, params)

        _PROGRAMS[ikey] = (init, {})
    init, icache = _PROGRAMS[ikey]

    @jax.jit
    def chunk_fn(keys, states, params, fn, max_steps):
        return jax.vmap(lambda kk, s, p, m: anneal.run_chunk(
            kk, s, p, chunk, energy_fn=fn, n_symbols=S, mode=mode, replicas=replicas,
            swap_every=swap_every, max_steps=m))(keys, states, params, max_steps)

    _PROGRAMS[key] = (init, icache, chunk_fn, {})
    return _PROGRAMS[key]


COMPILED: list[str] = []  # names of the programs compiled in this process (compile count)
LIVE_PROGRAMS = 32  # compiled programs kept alive in a process (least recently used go)
_LIVE: OrderedDict = OrderedDict()  # (id(cache), sig) -> cache, least recently used first


def _compiled(cache: dict, name: str, fn: Callable, args: tuple) -> tuple[Callable, float]:
    """The compiled program of fn for args, from cache or compiled now (seconds). At most
    ``LIVE_PROGRAMS`` stay alive: XLA CPU maps three memory regions per fused kernel
    (~400 a program here) and Linux allows a process 65530, so a sweep of many scenes
    and groups would crash; a program dropped is compiled again (persistent cache) when
    needed."""
    import jax

    leaves, tree = jax.tree_util.tree_flatten(args)
    sig = (name, tree, tuple(jax.typeof(x) for x in leaves),
           tuple(str(getattr(x, "sharding", None)) for x in leaves))
    if sig in cache:
        _LIVE.move_to_end((id(cache), sig))
        return cache[sig], 0.0
    t = time.perf_counter()
    c = fn.lower(*args).compile()
    cache[sig] = c
    _LIVE[(id(cache), sig)] = cache
    while len(_LIVE) > LIVE_PROGRAMS:
        (_, old), owner = _LIVE.popitem(last=False)
        owner.pop(old, None)
    COMPILED.append(name)
    return c, time.perf_counter() - t


def _stack(trees: Sequence[Any], dtype: Any) -> Any:
    import jax
    import jax.numpy as jnp

    def st(*xs):
        a = np.asarray(xs)
        if np.issubdtype(a.dtype, np.floating) or a.dtype == object:
            a = a.astype(np.float64).astype(dtype)
        return jnp.asarray(a)

    return jax.tree_util.tree_map(st, *trees)


def run_batch(batch: Batch, sweep: Sweep, sp: SweepProblem, *, shard: bool = False,
              trace_points: int = 64, on_chunk: Callable[[int], None] | None = None
              ) -> tuple[tables.Table, tables.Table]:
    """Run one batch; returns (rows, traces) column dicts (padding dropped)."""
    import jax
    import jax.numpy as jnp
    from jax.tree_util import Partial

    from jaxdex.kernels import anneal

    cells = list(batch.cells)
    pad = batch.size - len(cells)
    run_cells = cells + [cells[-1]] * pad
    B = len(run_cells)
    dtype = jnp.dtype(sp.dtype)
    settings = [sweep.config(c.config_id).settings for c in run_cells]
    members = schedules_of(sweep, batch.scene)
    params = _stack([anneal.AnnealParams(cell_schedule(sweep, batch.scene, c.config_id,
                                                       members),
                                         s["ladder_ratio"])
                     for c, s in zip(run_cells, settings, strict=True)], dtype)
    keys = jnp.stack([jax.random.PRNGKey(c.seed) for c in run_cells])
    ks = jax.vmap(jax.random.split)(keys)
    k_init, k_run = ks[:, 0], ks[:, 1]
    max_steps = jnp.asarray([s["n_steps"] for s in settings], jnp.int32)
    prob = sp.problem
    fn = prob.energy_fn if isinstance(prob.energy_fn, Partial) else Partial(prob.energy_fn)
    init, icache, chunk_fn, cache = _programs(batch.static, prob.n, prob.k, prob.n_symbols)
    if shard:
        from jaxdex.sharding import shard_chains

        k_init, k_run, params, max_steps = shard_chains((k_init, k_run, params, max_steps),
                                                        n_chains=B)
    mode, chains, replicas = batch.static[:3]
    rung = jnp.asarray(np.arange(chains, dtype=np.int32) % (replicas if mode == "tempering"
                                                             else 1))
    c_init, t_ci = _compiled(icache, "init", init, (k_init, params, fn, prob.aux0, rung))
    t0 = time.perf_counter()
    states = c_init(k_init, params, fn, prob.aux0, rung)
    if shard:
        states = shard_chains(states, n_chains=B)
    init_best = np.asarray(jnp.min(states.best_energy, axis=1))
    t_init = time.perf_counter() - t0
    c_chunk, t_cc = _compiled(cache, "chunk", chunk_fn, (k_run, states, params, fn, max_steps))
    n_max = int(np.max(np.asarray(max_steps)))
    stats_all = []
    wall = [t_init]
    done = 0
    while done < n_max:
        t1 = time.perf_counter()
        new, stats = c_chunk(k_run, states, params, fn, max_steps)
        stats = jax.tree_util.tree_map(np.asarray, stats)
        wall.append(time.perf_counter() - t1)
        states = new
        before, done = done, int(jnp.max(states.step))
        if done <= before:
            break
        stats_all.append(stats)
        if on_chunk is not None:
            on_chunk(done - before)
    stats = jax.tree_util.tree_map(lambda *a: np.concatenate(a, axis=1), *stats_all)
    steps = np.asarray(states.step)  # (B, C)
    evals = np.asarray(states.evaluations)
    accepted = np.asarray(states.accepted)
    best_e = np.asarray(states.best_energy).astype(np.float64)
    run_total = float(sum(wall))
    compile_s = t_ci + t_cc
    rows, traces = [], []
    thr = sp.threshold
    for b, c in enumerate(cells):
        s = settings[b]
        C = s["chains"]
        taken = int(steps[b].max())
        best_trace = stats.best[b, :taken].astype(np.float64)
        active = stats.active[b, :taken].astype(np.float64)
        cum_evals = C + np.cumsum(np.rint(active * C))
        run_s = run_total / B
        if init_best[b] < thr:
            e2f, s2f, t2f = float(C), 0.0, run_s * (t_init / run_total)
        else:
            hit = np.nonzero(best_trace < thr)[0]
            if hit.size:
                i = int(hit[0])
                e2f, s2f = float(cum_evals[i]), float(i + 1)
                t2f = run_s * (t_init + (run_total - t_init) * (i + 1) / max(taken, 1)) \
                    / run_total
            else:
                e2f = s2f = t2f = math.inf
        best = float(best_e[b].min())
        sched = s["schedule"]
        row = {
            "scene": c.scene, "config_id": c.config_id, "seed": int(c.seed),
            "mode": s["mode"],
            "schedule": s["preset"] or sched.get("kind", ""),
            "chains": int(C), "n_steps": int(s["n_steps"]),
            "evaluations_to_feasible": e2f, "time_to_feasible": float(t2f),
            "steps_to_feasible": s2f, "best_energy": best, "feasible": bool(best < thr),
            "feasible_threshold": float(thr),
            "acceptance": float(accepted[b].sum() / max(int(steps[b].sum()), 1)),
            "evaluations": int(evals[b].sum()), "steps": taken,
            "compile_s": float(compile_s), "run_s": float(run_s),
            "batch_id": batch.batch_id, "batch_size": int(B),
            "schedule_kind": str(sched.get("kind", "")),
            "replicas": int(s["replicas"]), "ladder_ratio": float(s["ladder_ratio"]),
            "chunk": int(s["chunk"]),
        }
        for k, v in _flat_schedule(sched).items():
            row[f"sched.{k}"] = v
        for k, v in sweep.config(c.config_id).axes.items():
            row[f"axis.{k}"] = v if isinstance(v, str) else float(v)
        rows.append(row)
        idx = np.unique(np.linspace(0, taken - 1, min(trace_points, taken)).round().astype(int))
        for i in idx:
            traces.append({
                "scene": c.scene, "config_id": c.config_id, "seed": int(c.seed),
                "step": int(stats.step[b, i]) + 1,
                "evaluations": float(cum_evals[i]),
                "best": float(best_trace[i]),
                "median": float(stats.quantiles[b, i, 2]),
                "acceptance": float(stats.accept_rate[b, i]),
                "temperature": float(stats.temperature[b, i]),
            })
    return tables.from_rows(rows), tables.from_rows(traces)


def _flat_schedule(t: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in t.items():
        if isinstance(v, Mapping):
            out.update(_flat_schedule(v, f"{prefix}{k}."))
        elif k != "kind":
            out[prefix + k] = float(v) if not isinstance(v, str) else (
                math.inf if v == "inf" else v)
    return out


# --------------------------------------------------------------------------- driver


def write_json_atomic(path: Path, obj: Any) -> None:
    """Write JSON atomically (no NaN)."""
    tables._atomic_bytes(path, (json.dumps(obj, indent=2, allow_nan=False, default=str)
                                + "\n").encode())


def run_sweep(sweep: Sweep, out_dir: str | Path, *, process_id: int = 0,
              num_processes: int = 1, shard: bool = False, progress: bool = True,
              problems: Mapping[str, SweepProblem] | None = None,
              merge_timeout_s: float = 3600.0) -> tables.Table | None:
    """Run (or resume) a sweep into ``out_dir``; returns the merged table (process 0).

    ``problems``: optional prebuilt SweepProblem per scene label (else built here).
    Process p of P runs the batches i with i % P == p; process 0 merges.
    """
    from jaxdex.progress import Progress

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    batches = plan_batches(sweep)
    if process_id == 0:
        write_json_atomic(out / "sweep.json", sweep.to_dict())
    mine = [b for i, b in enumerate(batches) if i % num_processes == process_id]
    done = tables.done_batches(out)
    todo = [b for b in mine if b.batch_id not in done]
    total = sum(len(b.cells) * max(sweep.config(c.config_id).settings["n_steps"]
                                   for c in b.cells) for b in todo)
    built: dict[str, SweepProblem] = dict(problems or {})
    pause_s = float(os.environ.get("JAXDEX_SWEEP_PAUSE_S", "0") or 0)
    bar = Progress(total, f"sweep {sweep.name}", enabled=progress and total > 0)
    counter = [0]
    for b in todo:
        if b.scene not in built:
            built[b.scene] = build_sweep_problem(sweep.scene(b.scene), sweep.dtype,
                                                 sweep.problem)

        def tick(dsteps: int, b: Batch = b) -> None:
            counter[0] += dsteps * len(b.cells)
            bar.update(min(counter[0], total), batch=b.batch_id[:8])

        rows, traces = run_batch(b, sweep, built[b.scene], shard=shard, on_chunk=tick)
        tables.write_batch(out, b.batch_id, traces, name="traces")
        tables.write_batch(out, b.batch_id, rows)
        if pause_s > 0:  # testing aid: widen the window for kill-and-resume tests
            time.sleep(pause_s)
    bar.close()
    ddir = out / "done"
    ddir.mkdir(exist_ok=True)
    (ddir / f"{process_id}-of-{num_processes}").write_text("ok\n")
    if process_id != 0:
        return None
    ids = {b.batch_id for b in batches}
    deadline = time.monotonic() + merge_timeout_s
    while not ids <= tables.done_batches(out):
        if time.monotonic() > deadline:
            raise RuntimeError(f"sweep: timed out waiting for {len(ids - tables.done_batches(out))}"
                               " batches of other processes")
        time.sleep(0.5)
    table = tables.merge(out, ids=ids)
    tr = tables.dedup_sort(tables.read_batches(out, "traces", ids=ids),
                           (*tables.KEY, "step"))
    if tr:
        tables.write_parquet(out / "traces.parquet", tr)
    return table


