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
    _wrench,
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


def test_hold_contact_forces_converge(runs):
    """During the static hold before the first move (lead, 0.1 s) every tip's simulated
    normal force equals its planned one: the solver's line search converges (with
    ls_iterations = 10, the setting before issue 8 session 6, the demo sphere's normal
    forces swung by up to 24 N around the planned 1 N)."""
    pb = build_problem(runs["sphere"], C)
    m = mujoco.MjModel.from_xml_string(pb.xml)
    assert m.opt.ls_iterations == C.ls_iterations == 50
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    tips = np.array([m.body(f"tip{i}").id for i in range(pb.k)])
    og = m.geom("object").id
    mg = -m.body_mass[tips[0]] * pb.gravity
    steps = int(round(pb.lead / pb.dt))
    fn = np.zeros((steps, pb.k))
    f6 = np.zeros(6)
    for s in range(steps):
        d.xfrc_applied[tips] = _wrench(np, d.qpos, d.qvel, pb.centre[s], pb.gain[s],
                                       pb.force[s], pb.tip_quat[s], pb.vel[s], mg, pb)
        mujoco.mj_step(m, d)
        for c in range(d.ncon):
            g1, g2 = d.contact.geom[c]
            if og in (g1, g2):
                body = m.geom_bodyid[g2 if g1 == og else g1]
                mujoco.mj_contactForce(m, d, c, f6)
                fn[s, int(np.flatnonzero(tips == body)[0])] += f6[0]
    # planned normal force: f . n, n the normal of the stiffness (f_n / press - kt) n n^T
    w, v = np.linalg.eigh(pb.gain[0] - C.kt * np.eye(3))
    n = v[np.arange(pb.k), :, np.argmax(np.abs(w), axis=1)]
    fn_plan = np.abs(np.einsum("ki,ki->k", pb.force[0], n))
    assert np.all(fn_plan > 0.5)
    np.testing.assert_allclose(fn[steps // 5:], np.broadcast_to(fn_plan, fn[steps // 5:].shape),
                               rtol=0.05)


@pytest.mark.parametrize("kind", PERTURBATIONS)
def test_negative_controls_fail_mujoco(runs, kind):
    v = check_run(runs[kind], C)
    assert not v["pass"] and not v["nominal_pass"]
    assert v["worlds"][0]["reasons"]


def test_soft_finger_torsion_scales_with_mu(runs):
    """Tips are soft-finger contacts (condim 4) with torsional friction (2/3) mu a (patch
    radius a); zero friction leaves no torsion either; patch = 0 gives point contacts."""
    for name, mu in (("box", 0.8), ("no_friction", 0.0)):
        m = mujoco.MjModel.from_xml_string(build_problem(runs[name], C).xml)
        tip = m.geom("tip0").id
        assert m.geom_condim[tip] == 4
        np.testing.assert_allclose(m.geom_friction[tip][:2], [mu, 2 / 3 * mu * C.patch])
    m = mujoco.MjModel.from_xml_string(
        build_problem(runs["box"], check_config(backend="mujoco", patch=0.0)).xml)
    assert m.geom_condim[m.geom("tip0").id] == 3
    with pytest.raises(UserError):
        check_config(patch=-0.001)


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


def _both_backends(run_dir, randomise: int) -> list[tuple]:
    """(verdict, position errors, angle errors) of C MuJoCo, then MJX, on one run."""
    out = []
    for be in ("mujoco", "mjx"):
        cfg = check_config(backend=be, randomise=randomise)
        pb = build_problem(run_dir, cfg)
        v, poses, _ = check_problem(pb, cfg)
        out.append((v, *errors(pb, poses)))
    return out


@pytest.mark.slow
def test_mjx_agrees_with_mujoco(runs):
    """Same verdicts on the test set; pose-error traces close (nominal and controls)."""
    for name in ("box", "no_force", "no_friction", "off"):
        (vc, pc, ac), (vm, pm, am) = _both_backends(runs[name], randomise=1)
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


# ----------------------------------------------------------------------------- 2D scenes


@pytest.fixture(scope="module")
def runs2d(tmp_path_factory):
    """The first turn of a planar_wall global plan (a rectangle turned 30 deg in the plane
    by a diagonal two-disk pinch; forces from the planner's Clarabel solve), and controls."""
    from pathlib import Path

    from jaxdex import global_plan
    from jaxdex.planjson import plan_to_dict, write_plan
    from jaxdex.timing import write_trajectory_csv

    scene_file = Path(__file__).resolve().parents[1] / "configs/scenes/planar_wall.toml"
    root = tmp_path_factory.mktemp("runs2d")
    gp = global_plan.plan(scene_file, seed=0, anneal_edges=0)
    d = plan_to_dict(gp)
    d["phases"] = d["phases"][:3]
    assert all(a["mode"] == "0" for ph in d["phases"] for a in ph["agents"])
    out = root / "turn"
    out.mkdir()
    (out / "scene.toml").write_text(scene_file.read_text())
    write_plan(out / "plan.json", d)
    write_trajectory_csv(out / "trajectory.csv", d, dt=0.005)
    runs = {"turn": out}
    for kind in ("no_friction", "off"):
        runs[kind] = perturb_run(out, root / kind, kind)
    return runs


def test_2d_model_is_planar(runs2d):
    """Planar joints: the object and each tip have x, y, yaw only; the rectangle's yaw
    inertia is the closed form m (a^2 + b^2) / 3 (half sides a, b)."""
    pb = build_problem(runs2d["turn"], C)
    m = mujoco.MjModel.from_xml_string(pb.xml)
    assert m.nq == m.nv == 3 * (1 + pb.k) and pb.planar
    types = set(m.jnt_type.tolist())
    assert types == {int(mujoco.mjtJoint.mjJNT_SLIDE), int(mujoco.mjtJoint.mjJNT_HINGE)}
    ob = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "object")
    assert np.isclose(m.body_inertia[ob][2], 0.1 * (0.04 ** 2 + 0.025 ** 2) / 3, rtol=1e-6)
    assert np.isclose(pb.qinit[2], 0.0) and np.allclose(pb.qinit[:2], [0.0, 0.1])


def test_2d_plan_passes_and_controls_fail_mujoco(runs2d):
    v = check_run(runs2d["turn"], C)
    assert v["supported"] and v["pass"], v["worlds"][0]
    assert v["nominal_ang_error_deg"] < 1.5 and v["nominal_pos_error"] < 1e-3
    for kind in ("no_friction", "off"):
        w = check_run(runs2d[kind], C)
        assert w["supported"] and not w["pass"], kind


def test_2d_rounded_rectangle_is_unsupported(runs2d, tmp_path):
    import shutil

    for f in ("plan.json", "trajectory.csv"):
        shutil.copy(runs2d["turn"] / f, tmp_path / f)
    text = (runs2d["turn"] / "scene.toml").read_text().replace(
        "half_extents = [0.04, 0.025]", "half_extents = [0.04, 0.025]\ncorner_radius = 0.005", 1)
    (tmp_path / "scene.toml").write_text(text)
    v = check_run(tmp_path, C)
    assert v["supported"] is False and "rounded" in v["error"]


@pytest.mark.slow
def test_2d_mjx_agrees_with_mujoco(runs2d):
    """Same verdicts; pose-error traces within 1.5 mm / 1 deg (measured: 0.88 mm, 0.54 deg;
    MJX's sphere-box collider and solver differ from C MuJoCo's in detail)."""
    for name in ("turn", "no_friction"):
        (vc, pc, ac), (vm, pm, am) = _both_backends(runs2d[name], randomise=0)
        assert [w["pass"] for w in vc["worlds"]] == [w["pass"] for w in vm["worlds"]], name
        if name == "turn":
            assert vc["pass"] and np.max(np.abs(pc - pm)) < 1.5e-3 and np.max(np.abs(ac - am)) < 1.0
