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
    clear()
    yield tmp_path
    clear()  # traced with tmp_path


def clear():
    """The in-memory traces of the exported kernels (as in a new process)."""
    msrs._live_single.drop()
    msrs._live_batch.drop()


def plan():
    return msrs.plan(polyline(PTS), *LIMITS, mode="original")


def same(a, b):
    return (a.duration == b.duration and np.array_equal(a.spline_table, b.spline_table)
            and np.array_equal(a.jerk, b.jerk) and np.array_equal(a.t0, b.t0))


def test_new_process_loads_the_stored_export(exports, monkeypatch):
    first = plan()
    assert len(list(exports.glob("_plan_jit-*.pkl"))) == 1
    clear()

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
    clear()
    assert same(plan(), first)
    assert export_cache._load(entry) is not None


def test_plan_batch_through_its_export(exports, monkeypatch):
    """plan_batch's one-device kernel is exported once and loaded in a new process; the
    same laws as the plain jit."""
    paths = [polyline(PTS), polyline(PTS[::-1])]
    first = msrs.plan_batch(paths, *LIMITS, mode="original")
    assert len(list(exports.glob("_plan_batch_jit-*.pkl"))) == 1
    clear()
    monkeypatch.setattr(export_cache, "_export", lambda *a: pytest.fail("exported again"))
    again = msrs.plan_batch(paths, *LIMITS, mode="original")
    monkeypatch.setattr(export_cache, "enabled", lambda: False)  # the plain jit
    plain = msrs.plan_batch(paths, *LIMITS, mode="original")
    for a in (again, plain):
        np.testing.assert_array_equal(a[0], first[0])
        np.testing.assert_array_equal(a[1].t0, first[1].t0)
        np.testing.assert_array_equal(a[1].jerk, first[1].jerk)


def test_entries_of_other_code_are_evicted(exports):
    """Storing an entry removes the same function's entries of other code fingerprints
    (and of the older names without one), not those of other functions."""
    stale = [exports / f"_plan_jit-{'0' * 12}-{'a' * 32}.pkl",
             exports / f"_plan_jit-{'b' * 32}.pkl"]
    other = exports / f"_plan_batch_jit-{'0' * 12}-{'c' * 32}.pkl"
    for p in (*stale, other):
        p.write_bytes(b"old")
    first = plan()
    assert not any(p.exists() for p in stale)
    assert other.exists()
    (entry,) = exports.glob("_plan_jit-*.pkl")
    assert export_cache._load(entry) is not None
    clear()
    assert same(plan(), first)  # loaded, nothing evicted
    assert list(exports.glob("_plan_jit-*.pkl")) == [entry]
