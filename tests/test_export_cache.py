"""jaxdex.export_cache: a new process (the jit cache cleared) loads the stored export of
the MSRS kernel and plans the same trajectory; a corrupt entry is exported again and
rewritten. One small kernel (2 joints, 32 cells, original mode: test_msrs_cli's path)."""

import numpy as np
import pytest

from jaxdex import export_cache, msrs
from jaxdex.paths import polyline

PTS = np.array([[0.0, 0.0], [1.0, 0.5], [2.0, 0.0]])
LIMITS = (np.ones(2), np.full(2, 2.0), np.full(2, 10.0))


@pytest.fixture
def exports(tmp_path, monkeypatch):
    """An empty export folder, no traced export in memory (the persistent compilation
    cache stays on)."""
    assert export_cache.enabled()  # conftest
    monkeypatch.setattr(export_cache, "export_dir", lambda: tmp_path)
    msrs._plan_export.clear_cache()
    yield tmp_path
    msrs._plan_export.clear_cache()  # traced with tmp_path


def plan():
    return msrs.plan(polyline(PTS), *LIMITS, mode="original")


def same(a, b):
    return (a.duration == b.duration and np.array_equal(a.spline_table, b.spline_table)
            and np.array_equal(a.jerk, b.jerk) and np.array_equal(a.t0, b.t0))


def test_new_process_loads_the_stored_export(exports, monkeypatch):
    first = plan()
    assert len(list(exports.glob("_plan_jit-*.pkl"))) == 1
    msrs._plan_export.clear_cache()

    def no_export(*args):
        raise AssertionError("exported again instead of loaded")

    monkeypatch.setattr(export_cache, "_export", no_export)
    assert same(plan(), first)
    assert msrs._plan_export._cache_size() == 1
    monkeypatch.setattr(export_cache, "enabled", lambda: False)  # the plain jit
    assert same(plan(), first)


def test_corrupt_entry_is_exported_again_and_rewritten(exports):
    first = plan()
    (entry,) = exports.glob("*.pkl")
    entry.write_bytes(b"not a pickle")
    msrs._plan_export.clear_cache()
    assert same(plan(), first)
    assert export_cache._load(entry) is not None
