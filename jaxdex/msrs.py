"""MSRS jerk-limited trajectories along joint-space paths (thesis group 3, DESIGN.md 2.9).

``plan(path, vmax, amax, jmax, *, mode="original"|"improved") -> Trajectory``. The path
parameter lambda is the arc length of the polyline in joint space, or the knot
parameter of a spline (jaxdex.paths); the time law lambda(t) is a list of splines of
constant-jerk pieces computed by the jitted kernels in ``jaxdex.kernels.msrs`` (see that
module for the method). Several robots share one lambda: ``plan_multi`` concatenates
their joints, so all joints stay synchronised.

The limits rest on rigorous per-cell derivative bounds (no sampled repair step);
``Trajectory.max_ratio`` samples the result against the limits on first use.

Precision: the kernels run in float64 inside a local ``jax.enable_x64(True)`` context;
the global flag is not touched. Padding (so that few shapes are compiled): paths are
padded with zero-length cells at the end to a multiple of 16 cells (at least 32; at least
16 for the tail that a re-plan plans), and with zero joints (unit limits, no constraint)
to an even number >= 6 of joints;
``plan_batch`` pads a list of paths (same number of joints) to one size and the list to
a multiple of 8 paths (and of the devices) by repeating its last path, and vmaps the
kernel over them, split over the local devices (``plan_batch_kernel``; on CPU one per
core with ``jaxdex.jaxsetup.use_host_devices``, as the jaxdex command does). Cubic paths
go to the kernel with 4 polynomial coefficients (``coef_count``). While JAX's persistent
compilation cache is on, ``plan`` and ``plan_batch`` call the kernels through their
exports kept there (``jaxdex.export_cache``): a new process skips tracing and lowering
them.

Real-time modification (``Trajectory.replan``, ``append``, ``modify``) for polylines:
the running trajectory is kept up to the first spline boundary at or after the switch
request t_s (the current spline is finished, as MSRS executes its spline list; there
the path acceleration is zero), and the rest of the new path is planned from that
state. The result equals the old trajectory before t_s and is continuous in q, qd,
qdd (the switch time is ``switch_time``). A UserError says when the change comes too
late (no spline boundary left on the unchanged part of the path).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache, cached_property, partial
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec

from jaxdex import export_cache
from jaxdex.errors import UserError, user_error
from jaxdex.kernels import msrs as K
from jaxdex.kernels.devices import local_mesh
from jaxdex.paths import (
    PathSpec,
    PPath,
    evaluate,
    parse_path,
    polyline,
    validate_limits,
    validate_points,
)

MODES = ("original", "improved")


class Spline(NamedTuple):
    """One spline of lambda(t): times, path parameter, speeds at its ends, peak speed."""

    t0: float
    t1: float
    lam0: float
    lam1: float
    v0: float
    v1: float
    peak: float


SPLINE_COLUMNS = Spline._fields  # columns of ``Trajectory.spline_table``


@dataclass
class Trajectory:
    """A time-parameterised path. Pieces (N,) of constant jerk: t0, lam0, v0, a0, jerk;
    spline_table (S, 7): one row per spline, columns ``SPLINE_COLUMNS`` (``splines``: the
    same as a list of Spline, built on first use)."""

    path: PPath
    vmax: np.ndarray
    amax: np.ndarray
    jmax: np.ndarray
    mode: str
    t0: np.ndarray
    lam0: np.ndarray
    v0: np.ndarray
    a0: np.ndarray
    jerk: np.ndarray
    duration: float
    spline_table: np.ndarray
    time_original: float
    switch_time: float | None = None
    rounds: int = 0
    meta: dict = field(default_factory=dict)

    @cached_property
    def max_ratio(self) -> float:
        """Largest joint |qd|/vmax, |qdd|/amax, |qddd|/jmax over 8 samples in every
        constant-jerk piece (ends approached from inside); computed on first use."""
        frac = np.linspace(0.0, 1.0, 8)
        i = np.repeat(np.arange(len(self.t0)), 8)
        x = (self._durations[:, None] * frac).ravel()
        # the end samples are limits from inside the piece: a piece that ends on a node
        # (to rounding) is evaluated on the cell before it, one that starts there on the
        # cell after it (the next cell's q''' with this piece's jerk read 1.98 on a
        # blended polyline whose 1 kHz samples stay at 1.00)
        tol = 1e-12 * max(1.0, self.path.length)
        side = np.tile(np.where(frac == 1.0, -tol, np.where(frac == 0.0, tol, 0.0)),
                       len(self.t0))
        _, qd, qdd, qddd = self._joints(i, x, side)
        return float(max((np.abs(qd) / self.vmax).max(), (np.abs(qdd) / self.amax).max(),
                         (np.abs(qddd) / self.jmax).max()))

    @cached_property
    def splines(self) -> list[Spline]:
        """The splines of lambda(t) in time order."""
        return [Spline(*r) for r in self.spline_table.tolist()]

    @cached_property
    def _durations(self) -> np.ndarray:
        return np.diff(np.concatenate([self.t0, [self.duration]]))

    @cached_property
    def _mid_cells(self) -> np.ndarray:
        """Path cell of each piece's midpoint (N,)."""
        n = len(self.t0)
        return self._cell(self._state(np.arange(n), self._durations / 2)[0])

    @cached_property
    def _stop_counts(self) -> np.ndarray:
        """Stops among breaks 0..k (P+1,)."""
        return np.cumsum(self.path.stops)

    def _cell(self, lam: np.ndarray) -> np.ndarray:
        """Path cell holding each lambda (S,)."""
        return np.clip(np.searchsorted(self.path.breaks, lam, side="right") - 1, 0,
                       self.path.pieces - 1)

    def _state(self, i: np.ndarray, x: np.ndarray):
        """lambda (clipped to the path) and its 3 derivatives at x (S,) into pieces i (S,)."""
        j, a, v = self.jerk[i], self.a0[i], self.v0[i]
        lam = self.lam0[i] + v * x + a * x**2 / 2 + j * x**3 / 6
        return np.clip(lam, 0.0, self.path.length), v + a * x + j * x**2 / 2, a + j * x, j

    def _joints(self, i: np.ndarray, x: np.ndarray, side: Any = 0.0):
        """Joint q, qd, qdd, qddd (S, d) at x (S,) into pieces i (S,). Each sample is
        evaluated on the path cell of its lambda (+ side), but never on one across a stop
        from the cell of its piece's midpoint: a piece may cross inner nodes (improved
        plans; the midpoint's cell for all samples extrapolated that cell: 1.23 on
        benchmark path 35, 1.00 at 1 kHz), never a stop, and a sample that rounding puts
        on a stop belongs to its piece's side (1 kHz samples 7 us before a corner of a
        stopping polyline read 2.58x the jerk limit with the next segment's direction)."""
        lam, ld, ldd, lddd = self._state(i, x)
        cm, nstop = self._mid_cells[i], self._stop_counts
        cell = self._cell(lam + side)
        cross = nstop[np.maximum(cell, cm)] - nstop[np.minimum(cell, cm)] > 0
        cell = np.where(cross, cm, cell)
        q, q1, q2, q3 = (evaluate(self.path, lam, k, cell) for k in range(4))
        ld, ldd, lddd = ld[:, None], ldd[:, None], lddd[:, None]
        return (q, q1 * ld, q2 * ld**2 + q1 * ldd,
                q3 * ld**3 + 3 * q2 * ld * ldd + q1 * lddd)

    def _piece(self, t: Any) -> tuple[np.ndarray, np.ndarray]:
        """Piece index and time into it (S,) of times t (clipped to [0, duration])."""
        t = np.clip(np.asarray(t, dtype=np.float64), 0.0, self.duration)
        i = np.clip(np.searchsorted(self.t0, t, side="right") - 1, 0, len(self.t0) - 1)
        return i, t - self.t0[i]

    def lam(self, t: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """lambda, lambda_dot, lambda_ddot, lambda_dddot at times t (S,)."""
        return self._state(*self._piece(t))

    def sample(self, t: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Joint q, qd, qdd, qddd (S, d) at times t (S,) (clipped to [0, duration])."""
        return self._joints(*self._piece(t))

    def replan(self, points: Any, t_s: float) -> Trajectory:
        """New trajectory through new corner points, switching at or after t_s."""
        return replan(self, points, t_s)

    def append(self, new_points: Any, t_s: float) -> Trajectory:
        """Append corner points (m, d) to the path at time t_s."""
        extra = self._points("new_points", new_points)
        return replan(self, np.concatenate([self.path.points, extra], axis=0), t_s)

    def modify(self, last_points: Any, t_s: float) -> Trajectory:
        """Replace the last m corner points by last_points (m, d) at time t_s."""
        pts = self.path.points.copy()
        lp = self._points("last_points", last_points, fewer=pts.shape[0])
        pts[-lp.shape[0]:] = lp
        return replan(self, pts, t_s)

    def _points(self, key: str, value: Any, fewer: int | None = None) -> np.ndarray:
        """Corner points (m, d) of this path's joint count from value (one point or m),
        m < fewer if given."""
        d = self.path.dof
        try:
            a = np.atleast_2d(np.asarray(value, dtype=np.float64))
        except (TypeError, ValueError):
            a = None
        if (a is None or a.ndim != 2 or a.shape[1] != d or a.shape[0] < 1
                or (fewer is not None and a.shape[0] >= fewer)):
            what = "points" if fewer is None else f"fewer than {fewer} points"
            raise user_error("replan", key, value, f"{what} with {d} joints each")
        return a

    def summary(self) -> dict:
        """JSON-ready summary."""
        return {"duration": self.duration, "mode": self.mode, "kind": self.path.kind,
                "points": int(self.path.points.shape[0]), "joints": self.path.dof,
                "cells": self.path.pieces, "splines": len(self.spline_table),
                "time_original": self.time_original, "max_limit_ratio": self.max_ratio,
                "path_length": self.path.length}


# ------------------------------------------------------------ kernel calls


def bucket(n: int, least: int = 32, step: int = 16) -> int:
    """Padded size: max(n, least) rounded up to a multiple of step (the scans cost per
    padded cell, so a 76-cell path runs 80 cells, not 128)."""
    n = max(int(n), least)
    return -(-n // step) * step


def joint_bucket(d: int) -> int:
    """Padded joint count: d rounded up to even, at least 6 (extra joints have zero path
    derivatives and unit limits). Until 2026-12-21 the next power of two >= 8: a 6-joint
    robot then paid for 2 empty joints (1000-path batch, original mode, 2 devices:
    157 ms with 8 joints, 106 ms with 6)."""
    return max(6, int(d) + int(d) % 2)


def pad_limits(lim: np.ndarray, d: int) -> np.ndarray:
    """Limits (..., d0) padded with ones to (..., d)."""
    lim = np.asarray(lim, np.float64)
    out = np.ones(lim.shape[:-1] + (d,))
    out[..., :lim.shape[-1]] = lim
    return out


def coef_count(coefs: np.ndarray) -> int:
    """Polynomial coefficients the kernel needs for pieces coefs (..., 6, d): 4 when every
    piece is cubic (its cell bounds are then exact without samples), else all of them."""
    return 4 if not np.any(coefs[..., 4:, :]) else coefs.shape[-2]


def pad_paths(paths: Sequence[PPath], cells: int, joints: int | None = None,
              coefs_n: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """breaks (B, cells+1), coefs (B, cells, D, d), stops (B, cells+1): B paths padded
    with empty cells at the end (and zero joints, d = max(dofs, joints)); D = coefs_n,
    default ``coef_count`` of all their pieces (4 when every piece is cubic). The
    paths are joined and scattered into the padded arrays by index arrays (one path at a
    time cost ~20 us a path, a fifth of the batch goal for 1000 paths)."""
    B = len(paths)
    P = np.fromiter((p.pieces for p in paths), int, B)
    if np.any(P > cells):
        raise ValueError("cells < path pieces")
    d = max(max(p.dof for p in paths), joints or 0)
    allc = np.concatenate([p.coefs if p.dof == d else
                           np.pad(p.coefs, ((0, 0), (0, 0), (0, d - p.dof))) for p in paths])
    need = coef_count(allc)
    D = need if coefs_n is None else coefs_n
    if D < need:
        raise ValueError("coefs_n drops non-zero coefficients")
    allb = np.concatenate([p.breaks for p in paths])  # (sum P + B,)
    ends = np.cumsum(P + 1) - 1  # index of each path's last break in allb
    rows = np.repeat(np.arange(B), P + 1)
    cols = np.arange(allb.shape[0]) - np.repeat(ends - P, P + 1)
    breaks = np.repeat(allb[ends, None], cells + 1, axis=1)  # padding: the last break
    breaks[rows, cols] = allb
    stops = np.ones((B, cells + 1), bool)
    stops[rows, cols] = np.concatenate([p.stops for p in paths])
    coefs = np.zeros((B, cells, D, d))
    rows_c = np.repeat(np.arange(B), P)
    cols_c = np.arange(allc.shape[0]) - np.repeat(ends - P - np.arange(B), P)
    n = min(D, allc.shape[1])
    coefs[rows_c, cols_c, :n] = allc[:, :n]
    # padding cells hold the end point: the last piece at its full length
    last = allc[ends - np.arange(B) - 1]  # (B, 6, d)
    x = allb[ends] - allb[ends - 1]
    end = np.matmul((x[:, None] ** np.arange(last.shape[1]))[:, None, :], last)[:, 0]
    pad = np.arange(cells)[None, :] >= P[:, None]  # (B, cells)
    coefs[:, :, 0][pad] = np.repeat(end, cells - P, axis=0)
    return breaks, coefs, stops


def pad_path(p: PPath, cells: int, joints: int | None = None, coefs_n: int | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """breaks (cells+1,), coefs (cells, D, joints), stops (cells+1,): the path padded as by
    ``pad_paths`` (D = coefs_n, default ``coef_count(p.coefs)``), by slices (for one path
    the index arrays of pad_paths cost ~3x as much: 107 vs 31 us, 76 cells)."""
    P, need = p.pieces, coef_count(p.coefs)
    D = need if coefs_n is None else coefs_n
    if D < need:
        raise ValueError("coefs_n drops non-zero coefficients")
    if cells < P:
        raise ValueError("cells < path pieces")
    n = min(D, p.coefs.shape[1])
    breaks = np.empty(cells + 1)
    breaks[:P + 1], breaks[P + 1:] = p.breaks, p.breaks[-1]
    stops = np.ones(cells + 1, bool)
    stops[:P + 1] = p.stops
    coefs = np.zeros((cells, D, max(p.dof, joints or 0)))
    coefs[:P, :n, :p.dof] = p.coefs[:, :n]
    x = p.breaks[-1] - p.breaks[-2]  # the end point: the last piece at its full length
    coefs[P:, 0, :p.dof] = (x ** np.arange(p.coefs.shape[1])) @ p.coefs[-1]
    return breaks, coefs, stops


@partial(jax.jit, static_argnames=("mode", "rounds", "verify"))
def _plan_jit(breaks, coefs, stops, vmax, amax, jmax, params, w0, mode, rounds,
              verify=False):
    """plan_law of one path, packed into one float vector (one device-to-host copy)."""
    law, info = K.plan_law(breaks, coefs, stops, vmax, amax, jmax, params, w0, mode=mode,
                           rounds=rounds, verify=verify)
    return jnp.concatenate([jnp.ravel(x).astype(coefs.dtype) for x in (*law, *info)])


# _plan_jit through its export kept next to the persistent compilation cache (a new
# process skips tracing and lowering), keyed by the code it traces (_SOURCES)
_SOURCES = (__file__, *map(str, sorted(Path(K.__file__).parent.glob("msrs*.py"))))
_plan_export = export_cache.exported(_plan_jit, ("mode", "rounds", "verify"), _SOURCES)


def _unpack(flat: np.ndarray, G: int) -> tuple[K.TimeLaw, K.PlanInfo]:
    """Inverse of the packing of ``_plan_jit`` for G spline slots (numpy views)."""
    N = 7 * G
    sizes = [N] * 5 + [1, G + 1, G + 1, G + 1, G, G] + [1] * 5
    out, i = [], 0
    for n in sizes:
        out.append(flat[i:i + n])
        i += n
    law = list(out[:11])
    law[5] = law[5][0]
    law[10] = law[10] > 0.5
    info = [x[0] for x in out[11:]]
    info[3], info[4] = bool(info[3] > 0.5), bool(info[4] > 0.5)
    return K.TimeLaw(*law), K.PlanInfo(*info)


@partial(jax.jit, static_argnames=("mode", "rounds", "verify", "devices"))
def _plan_batch_jit(breaks, coefs, stops, vmax, amax, jmax, params, w0, mode, rounds,
                    verify=False, devices=1):
    """plan_law vmapped over the batch axis; devices > 1 (static): the batch (a multiple
    of devices) split over the first ``devices`` local devices (``shard_map``; on CPU
    one device per core, ``jaxdex.jaxsetup.use_host_devices``)."""
    f = partial(K.plan_law, mode=mode, rounds=rounds, verify=verify)

    def run(b, c, s, v, a, j, prm, w):
        return jax.vmap(f, in_axes=(0, 0, 0, 0, 0, 0, None, 0))(b, c, s, v, a, j, prm, w)

    return _sharded(run, devices)(breaks, coefs, stops, vmax, amax, jmax, params, w0)


def _sharded(run, devices: int):
    """run(breaks, coefs, stops, vmax, amax, jmax, params, w0) on a share of the batch
    on each of the first ``devices`` local devices (``shard_map``; run itself if 1)."""
    if devices == 1:
        return run
    bt = PartitionSpec("batch")
    return jax.shard_map(run, mesh=local_mesh(devices, "batch"),
                         in_specs=(bt,) * 6 + (PartitionSpec(), bt), out_specs=bt,
                         check_vma=False)


# _plan_batch_jit of one device (its default) through its export (as _plan_export); on
# n > 1 devices it runs on each device's share inside a shard_map (an export for n
# devices could only be called from a jit over them)
_plan_batch_export = export_cache.exported(_plan_batch_jit, ("mode", "rounds", "verify"),
                                           _SOURCES)


@cache
def _batch_via_export(devices: int, mode: str, rounds: int, verify: bool):
    one = partial(_plan_batch_export, mode=mode, rounds=rounds, verify=verify)
    return jax.jit(_sharded(one, devices))


LIVE_KERNELS = 12  # compiled signatures kept alive per kernel family (``_Live``)


class _Live:
    """The signatures (shapes and static arguments) of one family of jitted kernels that
    this process has compiled. When a new one would make more than ``LIVE_KERNELS``, the
    family's executables are dropped first (``clear``; a dropped one is loaded again from
    the persistent compilation cache when called again). XLA CPU maps three memory
    regions per fused kernel (about 1450 for an improved plan, 420 for an original one)
    and Linux allows a process 65530 (vm.max_map_count): unbounded, a process that planned
    paths of some 40 sizes crashed (LLVM "Cannot allocate memory", then a segfault)."""

    def __init__(self, *clear: Callable[[], None]):
        self.clear, self.keys = clear, set()

    def note(self, key: tuple) -> None:
        if key in self.keys:
            return
        if len(self.keys) >= LIVE_KERNELS:
            self.drop()
        self.keys.add(key)

    def drop(self) -> None:
        """Drop the family's executables (as in a new process)."""
        for f in self.clear:
            f()
        self.keys.clear()


_live_single = _Live(_plan_jit.clear_cache, _plan_export.clear_cache)
_live_batch = _Live(_plan_batch_jit.clear_cache, _plan_batch_export.clear_cache,
                    _batch_via_export.cache_clear)


BATCH_STEP = 8  # plan_batch pads the batch to a multiple of this (and of the devices)


def plan_batch_kernel(breaks, coefs, stops, vmax, amax, jmax, params, w0, mode: str,
                      rounds: int = 0, verify: bool = False, devices: int | None = None):
    """``_plan_batch_jit`` on padded arrays (B, ...) (call inside ``jax.enable_x64``),
    split over ``devices`` (default: every local device). The batch is padded by
    repeating its last path to a multiple of lcm(``BATCH_STEP``, devices), so that
    batches of 1..8 paths (on up to 8 devices) share one compiled kernel, those of 9..16
    the next, and so on. Returns (TimeLaw, PlanInfo) (B,) (numpy arrays when padded)."""
    B = breaks.shape[0]
    n = max(1, jax.local_device_count() if devices is None else devices)
    fill = -B % math.lcm(BATCH_STEP, n)
    arrs = [breaks, coefs, stops, vmax, amax, jmax, w0]
    if fill:
        arrs = [np.concatenate([x, np.repeat(np.asarray(x)[-1:], fill, axis=0)]) for x in arrs]
    exported = export_cache.enabled()
    _live_batch.note((exported, n, *(np.shape(x) for x in arrs), mode, rounds, verify))
    if exported:  # a new process skips tracing and lowering the kernel
        out = _batch_via_export(n, mode, rounds, verify)(*arrs[:6], params, arrs[6])
    else:
        out = _plan_batch_jit(*arrs[:6], params, arrs[6], mode, rounds, verify, n)
    # the padding cut off on the host: slicing device arrays compiles a program per B
    return jax.tree.map(lambda x: np.asarray(x)[:B], out) if fill else out


@cache
def _default_params() -> K.MSRSParams:
    with jax.enable_x64(True):
        return K.MSRSParams(*(np.asarray(x) for x in K.default_params(jnp.float64)))


def _params(params: K.MSRSParams | None) -> K.MSRSParams:
    return params if params is not None else _default_params()


def _call(p: PPath, vmax, amax, jmax, w0, mode, rounds, params, least: int = 32):
    d = joint_bucket(p.dof)
    cells = bucket(p.pieces, least)
    breaks, coefs, stops = pad_path(p, cells, d)
    lims = [pad_limits(x, d) for x in (vmax, amax, jmax)]
    exported = export_cache.enabled()
    _live_single.note((exported, cells, d, mode, rounds))
    with jax.enable_x64(True):
        kernel = _plan_export if exported else _plan_jit
        flat = kernel(breaks, coefs, stops, *lims, _params(params), np.float64(w0),
                      mode=mode, rounds=rounds)
        return _unpack(np.asarray(flat), K.slots(cells))


def _spline_table(law: K.TimeLaw) -> np.ndarray:
    """Rows (S, 7) of the valid spline slots, columns ``SPLINE_COLUMNS``."""
    g = np.nonzero(law.valid)[0]
    return np.stack([law.node_t[g], law.node_t[g + 1], law.node_lam[g], law.node_lam[g + 1],
                     law.node_v[g], law.node_v[g + 1], law.peak[g]], axis=1)


def _trajectory(p, vmax, amax, jmax, mode, law, info, rounds) -> Trajectory:
    keep = np.diff(np.concatenate([law.t0, [law.duration]])) > 0
    keep[0] = True
    return Trajectory(p, vmax, amax, jmax, mode, law.t0[keep], law.lam0[keep], law.v0[keep],
                      law.a0[keep], law.jerk[keep], float(law.duration), _spline_table(law),
                      float(info.time_original), rounds=rounds)


MAX_ROUNDS = 8  # greedy merge rounds are unrolled in the compiled kernel


def _check_options(mode: str, rounds: int) -> None:
    if mode not in MODES:
        raise user_error("msrs", "mode", mode, f"one of {list(MODES)}")
    if isinstance(rounds, bool) or not isinstance(rounds, int | np.integer) or not (
            0 <= rounds <= MAX_ROUNDS):
        raise user_error("msrs", "rounds", rounds, f"an integer from 0 to {MAX_ROUNDS}")


def as_path(path: PathSpec | PPath | Mapping, sub: int | None = None) -> PPath:
    """A PPath from a PPath, a PathSpec, or a mapping with the path TOML keys."""
    if isinstance(path, PPath):
        return path
    if isinstance(path, PathSpec):
        return path.build(sub)
    if isinstance(path, Mapping):
        data = dict(path)
        d = np.shape(data.get("points", [[0.0]]))
        if len(d) == 2:  # limits are passed separately; fill dummies for validation
            for key in ("vmax", "amax", "jmax"):
                data.setdefault(key, [1.0] * d[1])
        return parse_path(data, "path").build(sub)
    raise user_error("msrs", "path", type(path).__name__, "a mapping, PathSpec or PPath")


def plan(path: PathSpec | PPath | Mapping, vmax: Any, amax: Any, jmax: Any, *,
         mode: str = "improved", rounds: int = 0, sub: int | None = None,
         params: K.MSRSParams | None = None) -> Trajectory:
    """MSRS trajectory along path with per-joint limits (d,) each; rest to rest."""
    _check_options(mode, rounds)
    p = as_path(path, sub)
    lim = validate_limits("msrs", p.dof, vmax=vmax, amax=amax, jmax=jmax)
    law, info = _call(p, lim["vmax"], lim["amax"], lim["jmax"], 0.0, mode, rounds, params)
    return _trajectory(p, lim["vmax"], lim["amax"], lim["jmax"], mode, law, info, rounds)


def _batch_limits(key: str, value: Any, B: int, d: int) -> np.ndarray:
    """Limits (B, d) from a scalar, (d,) or (B, d), each row checked as plan() checks."""
    if np.ndim(value) == 2:
        if np.shape(value) != (B, d):
            raise user_error("msrs", key, np.shape(value),
                             f"a shape of (), ({d},) or ({B}, {d}) (one row per path)")
        return np.stack([validate_limits("msrs", d, **{key: row})[key] for row in value])
    return np.broadcast_to(validate_limits("msrs", d, **{key: value})[key], (B, d))


def plan_batch(paths: Sequence[PPath | PathSpec | Mapping], vmax: Any, amax: Any, jmax: Any, *,
               mode: str = "improved", rounds: int = 0,
               params: K.MSRSParams | None = None, verify: bool = False
               ) -> tuple[np.ndarray, K.TimeLaw, K.PlanInfo]:
    """Batched MSRS over B paths with the same number of joints.

    paths: PPath, PathSpec or path mappings (as ``plan``), padded to one cell count;
    vmax/amax/jmax are (d,) or (B, d) (a scalar: every joint). Returns
    durations (B,), the batched TimeLaw and PlanInfo (numpy; ``info.time_original`` holds
    the original-MSRS durations of the same paths). The limits rest on rigorous cell
    bounds; ``verify=True`` also samples every law (``info.max_ratio``), a check only.
    """
    _check_options(mode, rounds)
    one = isinstance(paths, Mapping | PathSpec | PPath)
    paths = [] if one else [as_path(p) for p in paths]
    if not paths:
        raise user_error("msrs", "paths", "one path" if one else [],
                         "a non-empty list of paths")
    B = len(paths)
    d = paths[0].dof
    if any(p.dof != d for p in paths):
        raise user_error("msrs", "paths", [p.dof for p in paths], "the same number of joints")
    dj = joint_bucket(d)
    stack = pad_paths(paths, bucket(max(p.pieces for p in paths)), dj)
    lims = [pad_limits(_batch_limits(key, x, B, d), dj)
            for key, x in (("vmax", vmax), ("amax", amax), ("jmax", jmax))]
    with jax.enable_x64(True):
        law, info = plan_batch_kernel(*stack, *lims, _params(params), np.zeros(B), mode,
                                      rounds, verify)
        law, info = jax.tree.map(np.asarray, (law, info))
    return info.time, law, info


def plan_multi(paths: Sequence[Mapping | PathSpec], vmax: Sequence, amax: Sequence,
               jmax: Sequence, *, mode: str = "improved", **kw: Any) -> Trajectory:
    """Several robots on one lambda: their point lists (same count, same kind) are joined
    column-wise and planned as one path; ``meta["slices"]`` gives each robot's joints."""
    specs = []
    for p in paths:
        if isinstance(p, PathSpec):
            specs.append({"kind": p.kind, "points": p.points, "blend": p.blend}
                         if p.kind == "polyline" else
                         {"kind": p.kind, "points": p.points, "knots": p.knots})
        else:
            specs.append(dict(p))
    n = {np.shape(s["points"])[0] for s in specs}
    kinds = {s.get("kind", "polyline") for s in specs}
    if len(n) != 1 or len(kinds) != 1:
        raise user_error("msrs", "paths", f"{len(specs)} robots",
                         "robot paths with the same number of points and the same kind")
    pts = np.concatenate([np.asarray(s["points"], np.float64) for s in specs], axis=1)
    joint = dict(specs[0])
    joint["points"] = pts
    joint.pop("vmax", None), joint.pop("amax", None), joint.pop("jmax", None)
    sizes = [np.shape(s["points"])[1] for s in specs]
    if not len(vmax) == len(amax) == len(jmax) == len(specs):
        raise user_error("msrs", "limits", len(vmax), f"limits for {len(specs)} robots")

    def cat(lims):
        return np.concatenate([np.broadcast_to(np.asarray(v, np.float64), (k,))
                               for v, k in zip(lims, sizes, strict=True)])

    traj = plan(joint, cat(vmax), cat(amax), cat(jmax), mode=mode, **kw)
    edges = np.concatenate([[0], np.cumsum(sizes)])
    pairs = zip(edges[:-1], edges[1:], strict=True)
    traj.meta["slices"] = [slice(int(a), int(b)) for a, b in pairs]
    return traj


# ------------------------------------------------------------ real-time re-planning


def _first_difference(a: PPath, b: PPath) -> int:
    """Index of the first cell that differs between two paths (a.pieces if none)."""
    n = min(a.pieces, b.pieces)
    same = ((np.abs(a.breaks[1:n + 1] - b.breaks[1:n + 1]) <= 1e-12 * max(1.0, a.length))
            & np.all(np.abs(a.coefs[:n] - b.coefs[:n]) <= 1e-12, axis=(1, 2))
            & (a.stops[:n] == b.stops[:n]))
    bad = np.nonzero(~same)[0]
    return int(bad[0]) if bad.size else n


def replan(traj: Trajectory, points: Any, t_s: float) -> Trajectory:
    """Re-plan a running polyline trajectory onto new corner points at time t_s.

    See the module docstring. Raises UserError for non-polylines, bad points, or when
    no spline boundary is left before the first changed cell.
    """
    if traj.path.kind != "polyline":
        raise user_error("replan", "kind", traj.path.kind, "a polyline trajectory")
    if not np.isfinite(t_s) or t_s < 0:
        raise user_error("replan", "t_s", t_s, "a finite time >= 0")
    pts = validate_points("replan", points)
    if pts.shape[1] != traj.path.dof:
        raise user_error("replan", "points", pts.shape, f"{traj.path.dof} joints")
    new = polyline(pts, traj.path.blend, sub=traj.path.sub)
    c = _first_difference(traj.path, new)
    tab = traj.spline_table
    node_t = np.append(tab[:, 0], traj.duration)  # spline starts, then the end
    node_lam = np.append(tab[:, 2], traj.path.length)
    node_v = np.append(tab[:, 4], 0.0)
    brk = traj.path.breaks
    cell = np.searchsorted(brk, node_lam, side="right") - 1  # the last break equal to it
    on_break = (cell >= 0) & (brk[np.maximum(cell, 0)] == node_lam)
    ok = (node_t >= t_s) & on_break & (cell <= c) & (cell < new.pieces)
    tried = 0
    for n in np.nonzero(ok)[0]:
        t_k, k, v_k = float(node_t[n]), int(cell[n]), float(node_v[n])
        tried += 1
        rest = PPath(new.breaks[k:], new.coefs[k:], new.stops[k:], "polyline", new.points,
                     new.point_lambda, new.blend, new.sub)
        law, info = _call(rest, traj.vmax, traj.amax, traj.jmax, v_k, traj.mode, traj.rounds,
                          None, least=16)
        if not bool(info.feasible) or abs(law.node_v[0] - v_k) > 1e-9 * max(1.0, v_k):
            continue
        tail = _trajectory(new, traj.vmax, traj.amax, traj.jmax, traj.mode, law, info,
                           traj.rounds)
        keep = traj.t0 < t_k
        shifted = tail.spline_table.copy()
        shifted[:, :2] += t_k
        table = np.concatenate([tab[tab[:, 1] <= t_k + 1e-12], shifted])
        return Trajectory(new, traj.vmax, traj.amax, traj.jmax, traj.mode,
                          np.concatenate([traj.t0[keep], tail.t0 + t_k]),
                          np.concatenate([traj.lam0[keep], tail.lam0]),
                          np.concatenate([traj.v0[keep], tail.v0]),
                          np.concatenate([traj.a0[keep], tail.a0]),
                          np.concatenate([traj.jerk[keep], tail.jerk]),
                          float(t_k + tail.duration), table, float("nan"),
                          float(t_k), traj.rounds)
    raise UserError(f"replan: t_s = {t_s!r}: too late for this change (no spline boundary "
                    f"left on the unchanged part of the path; {tried} tried)")
