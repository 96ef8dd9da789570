"""jaxdex.mjcheck: physics check of hand-built run directories (three tips lift and turn
a box / sphere; forces from Clarabel via jaxdex.force.solve_exact) on C MuJoCo and MJX,
with negative controls that must fail."""

import re

import mujoco
import numpy as np
import pytest

from jaxdex.errors import UserError
from jaxdex.mjcheck import (
    PERTURBATIONS,
    build_problem,
    check_config,
    check_problem,
    check_run,
    demo_run,
    errors,
    perturb_run,
)

C = check_config(backend="mujoco", randomise=0)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    box = demo_run(root / "box", shape="box")
    out = {"box": box, "sphere": demo_run(root / "sphere", shape="sphere")}
    for kind in PERTURBATIONS:
        out[kind] = perturb_run(box, root / kind, kind)
    return out


def test_object_inertia_matches_mujoco_geom(runs):
    """Our closed-form inertia equals MuJoCo's own from the geom with the same mass."""
    for name in ("box", "sphere"):
        pb = build_problem(runs[name], C)
        ours = mujoco.MjModel.from_xml_string(pb.xml)
        xml = re.sub(r"<inertial [^>]*/>\s*", "", pb.xml, count=1)
        xml = xml.replace('friction="0 0 0"', 'mass="0.15" friction="0 0 0"', 1)
        ref = mujoco.MjModel.from_xml_string(xml)
        b = ours.body("object").id
        np.testing.assert_allclose(np.sort(ours.body_inertia[b]), np.sort(ref.body_inertia[b]),
                                   rtol=1e-9)
        assert ours.body_mass[b] == pytest.approx(0.15)


@pytest.mark.parametrize("name", ["box", "sphere"])
def test_nominal_plan_passes_mujoco(runs, name):
    v = check_run(runs[name], check_config(backend="mujoco", randomise=2))
    assert v["pass"] and v["nominal_pass"] and v["randomised_pass_rate"] == 1.0
    assert v["worst_pos_error"] < 0.005 and v["min_contacts"] >= 1
    assert len(v["worlds"]) == 3 and v["worlds"][0]["mass_scale"] == 1.0
    assert all(0.8 <= w["mass_scale"] <= 1.2 for w in v["worlds"])


@pytest.mark.parametrize("kind", PERTURBATIONS)
def test_negative_controls_fail_mujoco(runs, kind):
    v = check_run(runs[kind], C)
    assert not v["pass"] and not v["nominal_pass"]
    assert v["worlds"][0]["reasons"]


def test_tolerances_are_applied(runs):
    v = check_run(runs["box"], check_config(backend="mujoco", randomise=0, pos_tol=1e-4))
    assert not v["pass"] and "position error" in v["worlds"][0]["reasons"]


def test_unsupported_shape_is_reported(runs, tmp_path):
    import shutil

    for f in ("plan.json", "trajectory.csv"):
        shutil.copy(runs["sphere"] / f, tmp_path / f)
    text = (runs["sphere"] / "scene.toml").read_text()
    text = text.replace('shape = "sphere"', 'shape = "superquadric"').replace(
        "radius = 0.03\n", "semi_axes = [0.03, 0.03, 0.03]\nexponents = [1.0, 1.0]\n", 1)
    (tmp_path / "scene.toml").write_text(text)
    v = check_run(tmp_path, C)
    assert v["pass"] is False and v["supported"] is False and "superquadric" in v["error"]


def test_user_errors(runs, tmp_path):
    with pytest.raises(UserError, match="not a directory"):
        check_run(tmp_path / "nope", C)
    with pytest.raises(UserError, match="trajectory.csv"):
        check_run(tmp_path, C)
    import shutil

    for f in ("scene.toml", "plan.json"):
        shutil.copy(runs["box"] / f, tmp_path / f)
    (tmp_path / "trajectory.csv").write_text("t,thumb_x\n0,abc\n")
    with pytest.raises(UserError):
        check_run(tmp_path, C)
    (tmp_path / "plan.json").write_text("{}")
    with pytest.raises(UserError):
        check_run(tmp_path, C)
    with pytest.raises(UserError):
        check_config(backend="gpu")


@pytest.mark.slow
def test_mjx_agrees_with_mujoco(runs):
    """Same verdicts on the test set; pose-error traces close (nominal and controls)."""
    for name in ("box", "no_force", "no_friction", "off"):
        out = {}
        for be in ("mujoco", "mjx"):
            cfg = check_config(backend=be, randomise=1)
            pb = build_problem(runs[name], cfg)
            v, poses, _ = check_problem(pb, cfg)
            out[be] = (v, *errors(pb, poses))
        (vc, pc, ac), (vm, pm, am) = out["mujoco"], out["mjx"]
        assert vc["pass"] == vm["pass"], name
        assert [w["pass"] for w in vc["worlds"]] == [w["pass"] for w in vm["worlds"]]
        if name == "box":
            assert np.max(np.abs(pc - pm)) < 5e-4 and np.max(np.abs(ac - am)) < 1.0


def test_cone_ratio_closed_form():
    from jaxdex.mjcheck import cone_ratio

    n = np.array([[[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]])
    f = np.array([[[0.3, 0.4, 2.0], [0.0, 0.0, 0.0]]])  # |f_t| = 0.5, f_n = 2
    r = cone_ratio(f, n, np.array([0.5, 0.8]))
    np.testing.assert_allclose(r, [[0.5, 0.0]])


def test_forces_on_cone_edge_fail_with_warning(runs, tmp_path):
    """The box carry with the minimum-force SOC forces (|f_t| = mu f_n exactly) slips in
    physics; the verdict says why."""
    import json
    import shutil

    from jaxdex.force import solve_exact
    from jaxdex.planjson import write_plan

    for f in ("scene.toml", "trajectory.csv"):
        shutil.copy(runs["box"] / f, tmp_path / f)
    d = json.loads((runs["box"] / "plan.json").read_text())
    w = np.concatenate([d["object"]["mass"] * np.array(d["gravity"]), np.zeros(3)])
    for ph in d["phases"]:
        pts = np.array([a["contact_point"] for a in ph["agents"]])
        nrm = np.array([a["normal"] for a in ph["agents"]])
        r = solve_exact(pts, nrm, 0.8, w, com=np.array(ph["object_pose"]["position"]),
                        cone="soc", f_min=0.2)
        for a, fa in zip(ph["agents"], np.asarray(r.forces), strict=True):
            a["force"] = fa.tolist()
    write_plan(tmp_path / "plan.json", d)
    v = check_run(tmp_path, C)
    assert v["max_cone_ratio"] == pytest.approx(1.0, abs=1e-3)
    assert not v["pass"] and any("cone edge" in s for s in v["warnings"])
