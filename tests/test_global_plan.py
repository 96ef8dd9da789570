"""Global planner (A*, relocation, pseudo-agents): geometry helpers against scipy and closed
forms, the SOC force set-up against jaxdex.force.solve_exact, and end-to-end plans checked
by the independent physics check (jaxdex.validate) plus the two ablations."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from jaxdex import global_plan as G
from jaxdex.force import solve_exact
from jaxdex.planjson import plan_to_dict
from jaxdex.scene import load_scene
from jaxdex.validate import sdf, validate

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "configs" / "scenes"


def _xyzw(q):
    return np.array([q[1], q[2], q[3], q[0]])


def test_quaternions_match_scipy():
    rng = np.random.default_rng(0)
    for _ in range(5):
        a, b = Rotation.random(2, random_state=rng.integers(1 << 30))
        qa, qb = np.roll(a.as_quat(), 1), np.roll(b.as_quat(), 1)
        prod = G.quat_mul(qa, qb)
        assert np.allclose(G.quat_matrix(prod), (a * b).as_matrix(), atol=1e-12)
        assert math.isclose(G.quat_angle(qa, qb), (a.inv() * b).magnitude(), abs_tol=1e-9)
        ref = Slerp([0.0, 1.0], Rotation.concatenate([a, b]))([0.3]).as_matrix()[0]
        assert np.allclose(G.quat_matrix(G.slerp(qa, qb, 0.3)), ref, atol=1e-9)
    axis, ang = np.array([0.3, -0.2, 0.9]), 1.1
    ref = Rotation.from_rotvec(ang * axis / np.linalg.norm(axis))
    assert np.allclose(_xyzw(G.quat_axis_angle(axis, ang)), ref.as_quat(), atol=1e-12)


@pytest.mark.parametrize("name", ["relocation_gait", "planar_wall"])
def test_candidates_on_surface(name):
    scene = load_scene(SCENES / f"{name}.toml")
    P, N = G.candidate_contacts(scene, 3)
    obj = G._obj_dict(scene)
    assert np.allclose(P[: len(scene.agents)], [a.contact for a in scene.agents])
    for p, n in zip(P, N, strict=True):
        assert abs(sdf(obj, p)) < 1e-9
        assert sdf(obj, p + 1e-4 * n) > 5e-5 and sdf(obj, p - 1e-4 * n) < -5e-5


def test_soc_matches_clarabel_reference():
    rng = np.random.default_rng(1)
    agree = 0
    for _ in range(12):
        m = int(rng.integers(2, 5))
        d = rng.normal(size=(m, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        P, N = 0.04 * d, -d
        mu, fmin = rng.uniform(0.3, 1.0, m), rng.uniform(0.0, 0.2, m)
        w = np.array([0, 0, -0.98, 0, 0, 0.0])
        ref = solve_exact(P, N, mu, w, com=np.zeros(3), cone="soc", f_min=fmin)
        got = G.solve_soc(P, N, mu, fmin, w, np.zeros(3))
        assert got.feasible == ref.feasible
        if ref.feasible:
            agree += 1
            assert math.isclose(got.total, ref.total, rel_tol=1e-4, abs_tol=1e-6)
            F = got.forces
            assert np.allclose(F.sum(0), -w[:3], atol=1e-6)
            assert np.allclose(np.cross(P, F).sum(0), 0.0, atol=1e-7)
    assert agree >= 3


def test_soc_antipodal_closed_form():
    # two horizontal contacts through the centre of mass carry m g by friction: the least
    # total force has normal max(f_min, m g / (2 mu)) and vertical m g / 2 at each contact
    mg, mu = 1.0, 0.5
    P = np.array([[0.04, 0, 0], [-0.04, 0, 0.0]])
    N = np.array([[-1.0, 0, 0], [1.0, 0, 0]])
    for fmin in (0.1, 2.0):
        r = G.solve_soc(P, N, [mu, mu], [fmin, fmin], np.array([0, 0, -mg, 0, 0, 0]),
                        np.zeros(3))
        fn = max(fmin, mg / (2 * mu))
        assert r.feasible
        assert math.isclose(r.total, 2 * math.hypot(fn, mg / 2), rel_tol=1e-5)
    # one contact below the centre of mass holds the weight alone, one beside it cannot
    below = G.solve_soc(np.array([[0, 0, -0.02]]), np.array([[0, 0, 1.0]]), [0.5], [0.0],
                        np.array([0, 0, -mg, 0, 0, 0]), np.zeros(3))
    side = G.solve_soc(P[:1], N[:1], [0.5], [0.0], np.array([0, 0, -mg, 0, 0, 0]),
                       np.zeros(3))
    assert below.feasible and math.isclose(below.total, mg, rel_tol=1e-6)
    assert not side.feasible


def test_pseudo_contacts_box_on_table():
    scene = load_scene(SCENES / "table_pseudo_agent.toml")
    gp = G.GlobalPlanner(scene)
    lifted = gp.start
    assert gp.pseudo_contacts(lifted) == []
    placed = gp._move(lifted, ("place", 0))
    assert placed is not None and math.isclose(placed.position[2], 0.025, abs_tol=1e-12)
    pc = gp.pseudo_contacts(placed)
    assert len(pc) == 4  # the four bottom corners
    assert all(abs(c["point"][2]) < 1e-9 and c["mu"] == 0.6 for c in pc)
    lifted2 = gp._move(placed, ("lift", 0))
    assert np.allclose(lifted2.position, lifted.position)
    # with the table carrying the weight, any one fingertip may release; in the air none
    for i in range(3):
        act = tuple(j != i for j in range(3))
        assert gp.evaluate(placed, (0, 1, 2), act).ok
        assert not gp.evaluate(lifted, (0, 1, 2), act).ok
    gp_off = G.GlobalPlanner(scene, G.GlobalOptions(obstacles_as_contacts=False))
    assert not gp_off.evaluate(placed, (0, 1, 2), (False, True, True)).ok


def _check_plan(gplan, obstacle: str | None):
    assert gplan.feasible, gplan.reason
    d = plan_to_dict(gplan)
    rep = validate(d)
    assert rep["pass"], rep["failures"][:5]
    assert rep["ok_but_failed"] == []
    assert gplan.relocations
    released = [j for j, ph in enumerate(d["phases"])
                if any(not a["in_contact"] for a in ph["agents"])]
    assert released
    modes = {a["mode"] for ph in d["phases"] for a in ph["agents"]}
    assert {"release", "place"} <= modes
    if obstacle is not None:
        assert all(r["supported_by"] == [obstacle] for r in gplan.relocations)
        for j in released:  # every phase with a released agent leans on the obstacle
            assert d["phases"][j]["obstacle_contacts"]
    # the heuristic never overestimates: the executed motion is at least the start-goal metric
    gp = G.GlobalPlanner(gplan.scene)
    assert gp.heuristic(gp.start) <= gplan.terms["motion_length"] + 1e-9
    _check_margin_and_transfers(d)
    return d


def _in_margin_cone(f, n, mu, margin=0.9, tol=1e-7):
    """|f_t| <= margin mu f_n (+ tol N)."""
    f, n = np.asarray(f, float), np.asarray(n, float)
    fn = float(f @ n)
    return float(np.linalg.norm(f - fn * n)) <= margin * mu * fn + tol


def _check_margin_and_transfers(d: dict) -> None:
    """Forces inside 0.9 mu (the friction margin) for agents and obstacle contacts; load
    changes only in static phases: an agent's contact flag changes only while nothing moves,
    and a moving object has no obstacle load at either end of the phase; a fingertip
    releases, and lands, carrying no more than in the loaded phase next to it (f_min with
    the slip reserve where the others can take the load: a check drops a releasing tip's
    force over the whole segment that ends in the release)."""
    ph = d["phases"]
    for p in ph:
        for a in p["agents"]:
            if a["in_contact"]:
                assert _in_margin_cone(a["force"], a["normal"], a["mu"])
        for c in p["obstacle_contacts"]:
            assert _in_margin_cone(c["force"], c["normal"], c["mu"])
    for j in range(1, len(ph)):
        a, b = ph[j - 1], ph[j]
        moved_obj = not (np.allclose(a["object_pose"]["position"], b["object_pose"]["position"])
                         and np.allclose(a["object_pose"]["quaternion"],
                                         b["object_pose"]["quaternion"]))
        for x, y in zip(a["agents"], b["agents"], strict=True):
            if x["in_contact"] != y["in_contact"]:
                assert not moved_obj
                assert np.allclose(x["fingertip_center"], y["fingertip_center"], atol=1e-12)
                on = x if x["in_contact"] else y  # the unload / place phase
                loaded = ph[j - 2] if x["in_contact"] else ph[min(j + 1, len(ph) - 1)]
                f_loaded = next(q["force"] for q in loaded["agents"] if q["name"] == on["name"])
                light = max(on["f_min"], G.GlobalOptions.slip_reserve / (0.9 * on["mu"]))
                assert np.linalg.norm(on["force"]) <= max(
                    1.5 * light, np.linalg.norm(f_loaded)) + 1e-6
        if moved_obj:
            for p in (a, b):
                assert all(np.linalg.norm(c["force"]) < 1e-9 for c in p["obstacle_contacts"])


def test_task_planner_key(tmp_path):
    """[task] planner picks what `jaxdex plan --planner auto` runs; an option overrides it."""
    import tomllib

    from jaxdex.errors import UserError
    from jaxdex.scene import parse_scene, scene_to_toml

    data = tomllib.loads((SCENES / "box_3f_rotate.toml").read_text())
    assert G.choose_planner("auto", parse_scene(data, "x")) == "local"  # needs_global: no
    data["task"]["planner"] = "global"
    scene = parse_scene(data, "x")
    assert scene.task.planner == "global"
    assert G.choose_planner("auto", scene) == "global"
    assert G.choose_planner("local", scene) == "local"
    assert tomllib.loads(scene_to_toml(scene))["task"]["planner"] == "global"
    data["task"]["planner"] = "astar"
    with pytest.raises(UserError, match="task.planner"):
        parse_scene(data, "x")
    scene = load_scene(SCENES / "relocation_gait.toml")
    assert scene.task.planner == "global"
    data = tomllib.loads((SCENES / "relocation_gait.toml").read_text())
    del data["task"]["planner"]
    assert G.choose_planner("auto", parse_scene(data, "x")) == "global"  # needs_global
    data["task"]["planner"] = "local"
    assert G.choose_planner("auto", parse_scene(data, "x")) == "local"
    bad = tmp_path / "bad.toml"
    bad.write_text((SCENES / "box_3f_rotate.toml").read_text().replace(
        "[task]", '[task]\nplanner = "fast"'))
    r = subprocess.run([sys.executable, "-m", "jaxdex.cli", "plan", str(bad), "--out",
                        str(tmp_path / "o")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "task.planner" in r.stderr


def test_planar_wall_uses_the_wall():
    scene = load_scene(SCENES / "planar_wall.toml")
    _check_plan(G.plan(scene, seed=0), "wall")
    off = G.plan(scene, seed=0, obstacles_as_contacts=False, anneal_edges=0)
    assert not off.feasible and "exhausted" in off.reason


def test_relocation_gait_and_ablation():
    scene = load_scene(SCENES / "relocation_gait.toml")
    gplan = G.plan(scene, seed=0)
    _check_plan(gplan, None)
    assert all(r["supported_by"] == [] for r in gplan.relocations)  # in the air
    off = G.plan(scene, seed=0, relocation=False, anneal_edges=0)
    assert not off.feasible


@pytest.mark.slow
def test_table_pseudo_agent_and_ablation():
    scene = load_scene(SCENES / "table_pseudo_agent.toml")
    _check_plan(G.plan(scene, seed=0), "table")
    off = G.plan(scene, seed=0, obstacles_as_contacts=False, anneal_edges=0)
    assert not off.feasible


def test_cli_global_plan(tmp_path):
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "jaxdex.cli", "plan",
                        str(SCENES / "planar_wall.toml"), "--planner", "global", "--out",
                        str(out), "--no-plots", "--quiet"], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["planner"] == "global" and summary["feasible"]
    assert summary["validation"]["pass"]
    assert summary["relocations"] and summary["subgoals"][0]["edge"] == "start"
    d = json.loads((out / "plan.json").read_text())
    assert validate(d)["pass"]
    from jaxdex.timing import read_trajectory_csv

    tr = read_trajectory_csv(out / "trajectory.csv")  # `jaxdex check DIR` reads this
    goal = load_scene(SCENES / "planar_wall.toml").task.goal
    assert np.allclose(tr["position"][-1], goal.position, atol=1e-9)
    assert abs(abs(float(tr["quaternion"][-1] @ np.asarray(goal.quaternion))) - 1) < 1e-9
    assert np.all(np.diff(tr["t"]) > 0) and summary["duration"] > 0
    r = subprocess.run([sys.executable, "-m", "jaxdex.cli", "plan",
                        str(SCENES / "planar_wall.toml"), "--planner", "global",
                        "--no-pseudo-agents", "--anneal-edges", "0", "--out",
                        str(tmp_path / "off"), "--no-plots",
                        "--quiet"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and "unsolvable" in r.stdout
    assert not json.loads((tmp_path / "off" / "summary.json").read_text())["feasible"]


def test_needs_global():
    assert G.needs_global(load_scene(SCENES / "relocation_gait.toml"))
    assert not G.needs_global(load_scene(SCENES / "planar_disk_2f.toml"))  # no workspaces
    assert not G.needs_global(load_scene(SCENES / "box_3f_rotate.toml"))  # 50 deg only


def test_add_candidate_dedupes():
    gp = G.GlobalPlanner(load_scene(SCENES / "box_3f_rotate.toml"), G.GlobalOptions())
    c0 = len(gp.cand)
    assert gp.add_candidate(gp.cand[5].copy()) == 5 and len(gp.cand) == c0
    p = np.array([0.03, 0.011, -0.004])  # on the +x face, not on the lattice grid
    j = gp.add_candidate(p)
    assert j == c0 and np.allclose(gp.cand_n[j], [1.0, 0.0, 0.0])
    assert gp.n_cand0 == c0  # relocation landings stay on the lattice set


@pytest.mark.slow
def test_box_3f_rotate_needs_annealed_edges():
    """Carrying the grasp cannot turn the cube 50 deg (workspaces); with annealed motion
    edges (rolling / sliding between subgoals) the global plan exists and is valid."""
    scene = load_scene(SCENES / "box_3f_rotate.toml")
    off = G.plan(scene, seed=0, anneal_edges=0)
    assert not off.feasible
    gplan = G.plan(scene, seed=0)
    assert gplan.feasible, gplan.reason
    assert any(s["edge"] == "annealed" for s in gplan.subgoals)
    d = plan_to_dict(gplan)
    assert validate(d)["pass"]
    moving = {m for row in gplan.modes for m in row} - {"0", "release", "place"}
    assert moving  # some agent rolls or slides
    # chained edges: every phase starts where the previous one ended (contacts on the body)
    for j in range(1, len(gplan.times)):
        R0 = G.quat_matrix(gplan.object_quaternion[j - 1])
        R1 = G.quat_matrix(gplan.object_quaternion[j])
        for i in range(len(scene.agents)):
            held = gplan.in_contact[j - 1, i] and gplan.in_contact[j, i]
            if held and gplan.modes[j - 1, i] == "0":
                b0 = (gplan.contact_point[j - 1, i] - gplan.object_position[j - 1]) @ R0
                b1 = (gplan.contact_point[j, i] - gplan.object_position[j]) @ R1
                assert np.linalg.norm(b0 - b1) < 1e-4
    # the batched call (what the search ran: one edge from the start) equals one
    # local_plan.plan call with the same seed, edge by edge
    from jaxdex import local_plan

    gp = G.GlobalPlanner(scene, G.GlobalOptions(), seed=0)
    b = gp._move(gp.start, ("rot", 1))
    lpb = gp.edge_plans(gp.start, [b], (0, 1, 2))[0]
    assert gp.stats["anneal_batches"] == 1
    sub, prob = gp._edge_problem(gp.start, b, (0, 1, 2))
    ref = local_plan.plan(sub, chains=gp.opt.anneal_chains, steps=gp.opt.anneal_steps,
                          seed=1, problem=prob)
    assert lpb.feasible == ref.feasible
    assert (lpb.modes == ref.modes).all()
    np.testing.assert_allclose(lpb.contact_point, ref.contact_point, atol=1e-6)
    np.testing.assert_allclose(lpb.forces, ref.forces, atol=1e-6)
    np.testing.assert_array_equal(lpb.phase_ok, ref.phase_ok)


def test_hold_stiffness_against_the_potential():
    """Two contacts (corner-like, radius 0): the stiffness equals the second difference of
    the gravity potential m g z_com over rotations about the line through them (scipy);
    a pinch above the centre of mass is stable (+m g h), below it is an inverted pendulum."""
    m, g = 0.1, 9.81
    F = np.array([0.0, 0.0, -m * g])
    com = np.array([0.01, -0.005, 0.02])
    rng = np.random.default_rng(3)
    for _ in range(4):
        P = com + rng.normal(scale=0.04, size=(2, 3))
        a = (P[1] - P[0]) / np.linalg.norm(P[1] - P[0])
        N = np.tile([0.0, 0.0, 1.0], (2, 1))
        k = G.hold_stiffness(P, N, np.zeros((2, 3)), np.zeros(2), com, F)
        d = 1e-3
        U = [m * g * (Rotation.from_rotvec(s * d * a).apply(com - P[0]) + P[0])[2]
             for s in (-1, 0, 1)]
        assert math.isclose(k, (U[0] - 2 * U[1] + U[2]) / d ** 2, rel_tol=1e-4, abs_tol=1e-9)
    for h in (0.02, -0.02):
        P = np.array([[0.04, 0.0, h], [-0.04, 0.0, h]])
        k = G.hold_stiffness(P, [[-1, 0, 0], [1, 0, 0]], np.zeros((2, 3)), [0.01] * 2,
                             np.zeros(3), F)  # force along the axis: tips do not roll
        assert math.isclose(k, m * g * h, rel_tol=1e-9)
    # 2D board on a disk of radius rho, centre of mass h above the contact: m g (rho - h)
    for rho in (0.03, 0.01):
        k = G.hold_stiffness([[0.0, -0.02, 0.0]], [[0.0, 1.0, 0.0]], [[0.0, m * g, 0.0]],
                             [rho], np.zeros(3), np.array([0.0, -m * g, 0.0]), planar=True)
        assert math.isclose(k, m * g * (rho - 0.02), rel_tol=1e-9)
    tri = 0.03 * np.eye(3)
    assert G.hold_stiffness(tri, np.eye(3), np.eye(3), [0.01] * 3, np.zeros(3), F) == math.inf
    assert G.hold_stiffness(np.zeros((0, 3)), [], [], [], np.zeros(3), F) == -math.inf


def test_three_fingertip_gait_has_only_unstable_holds():
    """Session 3's relocation_gait (thumb and index on opposite side faces, middle under
    the box): every relocation was held by the bottom fingertip and one side fingertip, a
    line below the centre of mass. With stable holds required the planner reports it
    unsolvable (torsion does not rescue it: the spin is not about the vertical through the
    centre of mass); without (stability < 0, no slip reserve: the session-3 planner) it
    plans."""
    import tomllib

    from jaxdex.scene import parse_scene

    data = tomllib.loads((SCENES / "relocation_gait.toml").read_text())
    index = dict(data["agents"][0], name="index", contact=[-0.04, 0.0, 0.0],
                 workspace={"shape": "sphere", "center": [-0.05, 0.0, 0.1], "radius": 0.035})
    data["agents"] = [data["agents"][0], index, data["agents"][1]]  # thumb, index, middle
    scene = parse_scene(data, "three")
    got = G.plan(scene, seed=0, anneal_edges=0)
    assert not got.feasible and got.stats.get("unstable", 0) > 0
    old = G.plan(scene, seed=0, anneal_edges=0, stability=-1.0, slip_reserve=0.0)
    assert old.feasible and old.relocations


def test_spin_held_only_on_the_vertical_through_the_com():
    """Top / bottom pinch on the vertical through the centre of mass: held by torsion; a
    1 mm offset, a side contact or a tilted normal: not (gravity would drive the spin)."""
    g = np.array([0.0, 0.0, -0.981])
    pts = np.array([[0.0, 0.0, 0.025], [0.0, 0.0, -0.025]])
    nrm = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 1.0]])
    assert G.spin_held(pts, nrm, np.zeros(3), g)
    assert not G.spin_held(pts + [0.001, 0.0, 0.0], nrm, np.zeros(3), g)
    assert not G.spin_held(pts[:1], nrm[:1], np.zeros(3), g)
    side = np.array([[0.0, 0.0, -0.025], [0.04, 0.0, 0.0]])
    assert not G.spin_held(side, [[0, 0, 1.0], [-1.0, 0, 0]], np.zeros(3), g)
    tilt = nrm.copy()
    tilt[0] = [0.0, 0.1, -1.0] / np.linalg.norm([0.0, 0.1, -1.0])
    assert not G.spin_held(pts, tilt, np.zeros(3), g)
    # the planner: the relocation_gait pinch holds with torsion, not without
    scene = load_scene(SCENES / "relocation_gait.toml")
    for torsion in (True, False):
        gp = G.GlobalPlanner(scene, G.GlobalOptions(torsion=torsion))
        ev = gp.evaluate(gp.start, (0, 1, 2), (False, True, True))
        assert ev.ok is torsion, ev.why


def test_soc_weights_and_slip_reserve():
    """Weights pick the split the objective leaves free (a heavy weight keeps a contact at
    f_min); a slip reserve r demands |f_t| <= mu f_n - r (closed forms)."""
    P = np.array([[-0.02, 0.0, -0.02], [0.02, 0.0, -0.02], [0.0, 0.0, -0.02]])
    N = np.tile([0.0, 0.0, 1.0], (3, 1))
    w = np.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0])
    got = G.solve_soc(P, N, [0.5] * 3, [0.1] * 3, w, np.zeros(3), weights=[1.0, 1.0, 100.0])
    assert got.feasible
    assert np.allclose(got.forces[:, 2], [0.45, 0.45, 0.1], atol=1e-5)
    # one contact under the com takes f = (-1, 0, 10): |f_t| = 1 <= 0.5 * 10 - r iff r <= 4
    f = np.array([-1.0, 0.0, 10.0])
    wrench = np.concatenate([-f, -np.cross(P[2], f)])
    for r, ok in ((0.0, True), (3.9, True), (4.1, False)):
        got = G.solve_soc(P[2:], N[2:], [0.5], [0.0], wrench, np.zeros(3), reserve=[r])
        assert got.feasible is ok
        if ok:
            assert np.allclose(got.forces[0], f, atol=1e-5)


@pytest.mark.slow
@pytest.mark.parametrize("scene", ["planar_wall", "relocation_gait"])
def test_global_plan_passes_the_physics_check(tmp_path, scene):
    """`jaxdex plan` then the nominal C MuJoCo check passes. planar_wall: load moved in
    dwelt static phases (jaxdex.timing), passive wall contacts planned at half their mu,
    fingertips keep a slip reserve (session 4: 0/10). relocation_gait: three fingertips,
    the top / bottom pinch holds while the thumb relocates."""
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "jaxdex.cli", "plan",
                        str(SCENES / f"{scene}.toml"), "--out", str(out), "--no-plots",
                        "--quiet"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    from jaxdex.mjcheck import check_config, check_run

    v = check_run(out, check_config(backend="mujoco", randomise=0))
    assert v["pass"], v["worlds"][0]
