"""jaxdex.validate: passes a consistent hand-made plan, catches each kind of broken plan.

Geometry references: scipy (closest point on an ellipsoid by constrained minimisation)
and closed forms (sphere, box, cylinder distances).
"""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest
from scipy.optimize import minimize
from test_planjson import make_plan, make_plan_2d

from jaxdex import planjson, validate


@pytest.fixture(scope="module")
def good():
    return planjson.plan_to_dict(make_plan())


def failed(report):
    return {name for name, c in report["checks"].items() if not c["pass"]}


def test_good_plan_passes(good, tmp_path):
    path = planjson.write_plan(tmp_path / "plan.json", good)
    rep = validate.validate(path)
    assert rep["pass"], rep["failures"]
    assert rep["phase_pass"] == [True] * 5
    assert rep["claimed_feasible"] is True
    assert rep["checks"]["equilibrium_force"]["worst"] < 1e-12
    json.dumps(rep, allow_nan=False)
    assert validate.main([str(path)]) == 0


def test_good_2d_plan_passes():
    rep = validate.validate(planjson.plan_to_dict(make_plan_2d()))
    assert rep["pass"], rep["failures"]
    assert "plane" in rep["checks"]


def test_force_outside_cone(good):
    d = copy.deepcopy(good)
    ag = d["phases"][2]["agents"][0]
    n = np.array(ag["normal"])
    t = np.cross(n, [0.0, 0.0, 1.0])
    t /= np.linalg.norm(t)
    fn = float(np.dot(ag["force"], n))
    # tangential = 1.5 mu f_n: outside the cone; keep equilibrium by moving the excess to
    # agent 1 is impossible in general, so only the cone check must name it
    ag["force"] = list(fn * n + 1.5 * ag["mu"] * fn * t)
    rep = validate.validate(d)
    assert not rep["pass"]
    assert "friction_cone" in failed(rep)
    assert rep["checks"]["friction_cone"]["at"] == "phase 2 agent f0"
    assert rep["ok_but_failed"] == [2]  # the plan claims phase 2 is ok
    assert rep["phase_pass"][2] is False and rep["phase_pass"][1] is True


def test_pulling_force_fails_normal_force(good):
    d = copy.deepcopy(good)
    ag = d["phases"][1]["agents"][1]
    ag["force"] = list(-np.array(ag["force"]))
    assert {"normal_force", "friction_cone"} <= failed(validate.validate(d))


def test_broken_equilibrium(good):
    d = copy.deepcopy(good)
    for ag in d["phases"][3]["agents"]:
        f = np.array(ag["force"])
        f[2] *= 0.5  # still inside the cone (less tangential), but too little lift
        ag["force"] = list(f)
    rep = validate.validate(d)
    assert failed(rep) == {"equilibrium_force"}
    w = 0.2 * 9.81
    assert rep["checks"]["equilibrium_force"]["worst"] == pytest.approx(0.5 * w)


def test_broken_torque_only(good):
    d = copy.deepcopy(good)
    # add equal and opposite tangential forces at two contacts: net force 0, net torque not
    a0, a1 = d["phases"][1]["agents"][:2]
    delta = np.array([0.0, 0.0, 0.3])
    a0["force"] = list(np.array(a0["force"]) + delta)
    a1["force"] = list(np.array(a1["force"]) - delta)
    assert failed(validate.validate(d)) == {"equilibrium_torque"}


def test_contact_off_surface(good):
    d = copy.deepcopy(good)
    ag = d["phases"][2]["agents"][2]
    n = np.array(ag["normal"])
    ag["contact_point"] = list(np.array(ag["contact_point"]) - 0.005 * n)  # 5 mm outside
    ag["fingertip_center"] = list(np.array(ag["fingertip_center"]) - 0.005 * n)
    rep = validate.validate(d)
    assert "surface" in failed(rep)
    assert rep["checks"]["surface"]["worst"] == pytest.approx(0.005, rel=1e-6)


def test_wrong_normal_and_fingertip(good):
    d = copy.deepcopy(good)
    ag = d["phases"][1]["agents"][0]
    ag["normal"] = list(-np.array(ag["normal"]))  # pointing out of the object
    assert {"normal", "fingertip"} <= failed(validate.validate(d))


def test_overlapping_fingertips(good):
    d = copy.deepcopy(good)
    a0, a1 = d["phases"][4]["agents"][:2]
    a1["fingertip_center"] = list(np.array(a0["fingertip_center"]) + [0.012, 0.0, 0.0])
    rep = validate.validate(d)
    assert "agent_agent" in failed(rep)
    assert rep["checks"]["agent_agent"]["worst"] == pytest.approx(0.02 - 0.012)
    assert rep["checks"]["agent_agent"]["at"] == "phase 4 agents f0/f1"


def test_fingertip_in_obstacle_and_object(good):
    d = copy.deepcopy(good)
    ag = d["phases"][0]["agents"][0]
    ag["in_contact"] = False
    ag["force"] = [0.0, 0.0, 0.0]
    ag["fingertip_center"] = [0.3, 0.0, -0.505]  # floor at z = -0.5
    rep = validate.validate(d)
    assert "agent_obstacle" in failed(rep)
    assert rep["checks"]["agent_obstacle"]["worst"] == pytest.approx(0.015)
    d["phases"][0]["agents"][0]["fingertip_center"] = [0.045, 0.0, 0.0]
    assert "agent_object" in failed(validate.validate(d))


def test_workspace(good):
    d = copy.deepcopy(good)
    c0 = d["phases"][0]["agents"][0]["fingertip_center"]
    d["agents"][0]["workspace"] = {"shape": "sphere", "center": c0, "radius": 0.1}
    assert validate.validate(d)["pass"]
    d["agents"][0]["workspace"] = {"shape": "box", "center": c0, "half_extents": [1.0, 1.0, 0.01]}
    rep = validate.validate(d)  # the object rises 4 cm: the tip leaves a 1 cm slab
    assert failed(rep) == {"workspace"}
    assert rep["checks"]["workspace"]["worst"] == pytest.approx(0.03, abs=1e-12)
    assert rep["phase_pass"][0] is True


def test_shell_workspace(good):
    """A shell (robot reach) workspace: outside its outer or inside its inner radius fails."""
    d = copy.deepcopy(good)
    c0 = np.asarray(d["phases"][0]["agents"][0]["fingertip_center"])
    base = (c0 - [0.5, 0.0, 0.0]).tolist()  # the tip starts 0.5 m from the shell centre
    d["agents"][0]["workspace"] = {"shape": "shell", "center": base, "radius": 0.6,
                                   "inner_radius": 0.3}
    assert validate.validate(d)["pass"]
    d["agents"][0]["workspace"]["inner_radius"] = 0.52
    rep = validate.validate(d)
    assert failed(rep) == {"workspace"}
    dist = [np.linalg.norm(np.asarray(ph["agents"][0]["fingertip_center"]) - base)
            for ph in d["phases"]]
    assert rep["checks"]["workspace"]["worst"] == pytest.approx(0.52 - min(dist), abs=1e-12)


def test_released_agent_with_force(good):
    d = copy.deepcopy(good)
    d["phases"][1]["agents"][0]["in_contact"] = False
    assert "released_force" in failed(validate.validate(d))


def test_goal_missed(good):
    d = copy.deepcopy(good)
    d["goal"]["position"] = [0.0, 0.0, 0.1]
    assert failed(validate.validate(d)) == {"goal"}


def test_malformed_file_is_reported(tmp_path):
    rep = validate.validate({"phases": []})
    assert not rep["pass"] and rep["failures"]


# ----------------------------------------------------------------------------- geometry


def test_ellipsoid_distance_against_scipy():
    axes = np.array([0.08, 0.05, 0.03])
    rng = np.random.default_rng(0)
    for _ in range(6):
        p = rng.normal(size=3) * 0.06
        res = minimize(lambda x, p=p: np.sum((x - p) ** 2), x0=p / np.linalg.norm(p / axes),
                       constraints=[{"type": "eq", "fun": lambda x: np.sum((x / axes) ** 2) - 1}],
                       method="SLSQP", options={"ftol": 1e-14, "maxiter": 500})
        ref = math.sqrt(res.fun) * (1 if np.sum((p / axes) ** 2) > 1 else -1)
        assert validate.sdf({"shape": "ellipsoid", "semi_axes": list(axes)}, p) == \
            pytest.approx(ref, abs=1e-7)


def test_closed_form_distances_and_normal_cones():
    box = {"shape": "box", "half_extents": [0.1, 0.05, 0.02]}
    assert validate.sdf(box, np.array([0.13, 0.0, 0.0])) == pytest.approx(0.03)
    assert validate.sdf(box, np.array([0.13, 0.09, 0.0])) == pytest.approx(0.05)
    assert validate.sdf(box, np.array([0.0, 0.0, 0.0])) == pytest.approx(-0.02)
    cyl = {"shape": "cylinder", "radius": 0.04, "half_length": 0.1}
    assert validate.sdf(cyl, np.array([0.03, 0.04, 0.0])) == pytest.approx(0.01)
    assert validate.sdf(cyl, np.array([0.0, 0.0, 0.13])) == pytest.approx(0.03)
    # a box edge accepts any normal between the two faces, not beyond
    edge = np.array([0.1, 0.05, 0.0])
    N = validate.outward_normals(box, edge, 1e-6)
    mid = np.array([1.0, 1.0, 0.0]) / math.sqrt(2)
    assert validate.cone_angle(mid, N) == pytest.approx(0.0, abs=1e-12)
    assert validate.cone_angle(np.array([0.0, 0.0, 1.0]), N) == pytest.approx(math.pi / 2)
    rect = {"shape": "rectangle", "half_extents": [0.1, 0.05], "corner_radius": 0.01}
    assert validate.sdf(rect, np.array([0.1, 0.05, 0.0])) == pytest.approx(
        math.sqrt(2) * 0.01 - 0.01)
    # superquadric with e1 = e2 = 1 is the ellipsoid
    sq = {"shape": "superquadric", "semi_axes": [0.08, 0.05, 0.03], "exponents": [1.0, 1.0]}
    p = np.array([0.08, 0.0, 0.0]) * 1.01
    assert validate.sdf(sq, p) == pytest.approx(0.0008, rel=1e-3)


def test_sdf_agrees_with_kernels_shapes():
    """Cross-check against engineer A's closed forms (kernels/shapes.py), written apart."""
    from jaxdex.kernels import shapes

    rng = np.random.default_rng(1)
    objs = [
        {"shape": "sphere", "radius": 0.05},
        {"shape": "box", "half_extents": [0.06, 0.04, 0.02]},
        {"shape": "cylinder", "radius": 0.03, "half_length": 0.05},
        {"shape": "disk", "radius": 0.04},
        {"shape": "rectangle", "half_extents": [0.06, 0.03], "corner_radius": 0.01},
    ]
    for obj in objs:
        size = {k: np.asarray(v, dtype=float) for k, v in obj.items() if k != "shape"}
        pts = rng.normal(size=(20, 3)) * 0.06
        if obj["shape"] in ("disk", "rectangle"):
            pts[:, 2] = 0.0
        ref = np.asarray(shapes.implicit(obj["shape"], size, pts))
        ours = np.array([validate.sdf(obj, p) for p in pts])
        np.testing.assert_allclose(ours, ref, atol=1e-12, err_msg=obj["shape"])
