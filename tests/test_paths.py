"""jaxdex.paths: splines against scipy, polylines and blends, path TOML validation."""

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from jaxdex.errors import UserError
from jaxdex.paths import cubic_spline, load_path, parse_path, polyline

GOOD = {"kind": "polyline", "points": [[0, 0], [1, 0.5], [2, 0]], "vmax": [1, 1],
        "amax": [2, 2], "jmax": [10, 10]}


@pytest.mark.parametrize("n", [2, 3, 4, 7])
def test_spline_matches_scipy_not_a_knot(n):
    rng = np.random.default_rng(n)
    p = rng.normal(size=(n, 3))
    x = np.concatenate([[0.0], np.cumsum(rng.uniform(0.3, 1.5, n - 1))])
    ref = CubicSpline(x, p)  # not-a-knot is scipy's default
    sp = cubic_spline(p, x, sub=3)
    lam = np.linspace(0, x[-1], 301)
    for k in range(4):
        np.testing.assert_allclose(sp(lam, k), ref(lam, k), atol=1e-9 * 10**k)
    assert sp.stops[0] and sp.stops[-1] and not sp.stops[1:-1].any()


def test_polyline_arc_length_and_corners():
    p = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 2.0], [1.0, 2.0, 0.0]])
    pl = polyline(p)
    np.testing.assert_allclose(pl.breaks, [0.0, 3.0, 5.0])
    np.testing.assert_allclose(pl(pl.point_lambda), p, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(pl(np.linspace(0, 5, 11), 1), axis=1), 1.0)
    assert pl.stops.all()


def test_blend_is_c2_and_leaves_segments_at_blend_distance():
    p = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [2.0, 1.5]])
    b = 0.2
    pl = polyline(p, b, sub=4)
    j = pl.breaks[1:-1]
    for k in range(3):
        left = np.array([pl._piece_eval(i - 1, j[i - 1], k) for i in range(1, len(j) + 1)])
        right = np.array([pl._piece_eval(i, j[i - 1], k) for i in range(1, len(j) + 1)])
        np.testing.assert_allclose(left, right, atol=1e-12)
    # the first blend starts b before the corner on the first segment, ends b after it
    np.testing.assert_allclose(pl(np.array([1.0 - b])), [[1.0 - b, 0.0]], atol=1e-15)
    np.testing.assert_allclose(pl(np.array([1.0 + b])), [[1.0, b]], atol=1e-12)
    assert pl.stops[0] and pl.stops[-1] and not pl.stops[1:-1].any()
    # collinear corner: the blend is the straight line itself
    st = polyline(np.array([[0.0], [1.0], [2.0]]), 0.3)
    lam = np.linspace(0, 2, 41)
    np.testing.assert_allclose(st(lam)[:, 0], lam, atol=1e-12)


BAD = [
    ({"points": [[0, 0], [1, float("nan")]]}, "finite"),
    ({"points": [[0, 0], [1, float("inf")]]}, "finite"),
    ({"vmax": [1, 0]}, "positive"),
    ({"amax": [1, -2]}, "positive"),
    ({"jmax": [1, 2, 3]}, "one per joint"),
    ({"vmax": [1]}, "one per joint"),
    ({"points": [[0, 0]]}, "at least 2 points"),
    ({"points": [[0, 0], [1, 1], [1, 1], [2, 0]]}, "repeated"),
    ({"points": [[0, 0], [1, 1, 2]]}, "2-D array"),
    ({"kind": "bezier"}, "one of"),
    ({"speed": 3}, "one of the keys"),
    ({"blend": 1.2}, "at most"),
    ({"blend": -0.1}, ">= 0"),
    ({"kind": "spline", "knots": [0, 1]}, "one per point"),
    ({"kind": "spline", "knots": [0, 1, 1]}, "strictly increasing"),
    ({"knots": [0, 1, 2]}, "no knots"),
    ({"mode": "fast"}, "one of"),
]


@pytest.mark.parametrize("change,message", BAD)
def test_bad_input_is_user_error(change, message):
    data = dict(GOOD)
    data.update(change)
    with pytest.raises(UserError, match=message):
        parse_path(data, "p.toml")


def test_missing_limits_and_file_errors(tmp_path):
    data = dict(GOOD)
    del data["jmax"]
    with pytest.raises(UserError, match="jmax"):
        parse_path(data)
    with pytest.raises(UserError, match="no such file"):
        load_path(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("kind = \n")
    with pytest.raises(UserError, match="invalid TOML"):
        load_path(bad)


def test_example_configs_load():
    from pathlib import Path

    files = sorted(Path(__file__).parents[1].glob("configs/paths/*.toml"))
    assert len(files) >= 3
    for f in files:
        spec = load_path(f)
        assert spec.build().length > 0


def test_user_errors_are_one_line_for_array_values():
    from jaxdex.errors import user_error

    msg = str(user_error("msrs", "points", np.arange(90.0).reshape(30, 3), "something"))
    assert "\n" not in msg and "..." in msg and len(msg) < 300
    assert str(user_error("", "k", np.array([1.0, 2.0]), "x")) == "k = array([1., 2.]): expected x"
