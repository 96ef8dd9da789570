"""Robot scenes (issue 7): robot keys and shells in scene files, reachability, IK outputs,
MSRS references, joint states in MCAP, the torch-optional path."""

import copy
import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from jaxdex.errors import UserError
from jaxdex.robots import dh, reach, robot
from jaxdex.scene import Pose, load_scene, parse_scene, scene_to_toml

ROOT = Path(__file__).resolve().parents[1]
ARMS = ROOT / "configs/scenes/three_arms_box.toml"
HAND = ROOT / "configs/scenes/puma_hand_cube.toml"


def _raw(path):
    return tomllib.loads(path.read_text())


def _err(data, match):
    with pytest.raises(UserError, match=match) as e:
        parse_scene(data, "s.toml")
    assert "\n" not in str(e.value) and str(e.value).startswith("s.toml: ")


# ------------------------------------------------------------------ scene parsing


def test_robot_scenes_load_with_derived_shells():
    s = load_scene(ARMS)
    assert [a.robot for a in s.agents] == [f"three_arms/arm{k}" for k in range(3)]
    for k, a in enumerate(s.agents):
        ws = a.workspace
        assert ws.shape == "shell"
        # centre = shoulder of arm k (model layout: 0.75 m from the table centre)
        _, c = robot.chain_points(f"three_arms/arm{k}", np.zeros((1, 6)))
        np.testing.assert_allclose(ws.center, c[0], atol=1e-12)
        assert np.hypot(*ws.center[:2]) == pytest.approx(0.75)
        assert 0 < ws.inner_radius < ws.radius
        assert ws.contains(s.tip_center(k))
    h = load_scene(HAND)
    assert h.robot.palm_position.tolist() == [0.5, 0.0, 0.5] and h.robot.reach == "inscribed"
    for k, a in enumerate(h.agents):  # inscribed balls around the start fingertip centres
        assert a.workspace.shape == "sphere" and 0.01 <= a.workspace.radius <= 0.03
        np.testing.assert_allclose(a.workspace.center, h.tip_center(k), atol=1e-12)
    d = _raw(HAND)
    d["robot"]["reach"] = "shell"
    assert all(a.workspace.shape == "shell" for a in parse_scene(d).agents)


@pytest.mark.parametrize("path", [ARMS, HAND], ids=["arms", "hand"])
def test_robot_scene_round_trip(path):
    s = load_scene(path)
    s2 = parse_scene(tomllib.loads(scene_to_toml(s)), "rt.toml")
    assert s2.robot.margin == s.robot.margin
    for key in ("palm_position", "palm_quaternion"):
        a, b = getattr(s.robot, key), getattr(s2.robot, key)
        assert (a is None and b is None) or np.array_equal(a, b)
    for a, b in zip(s.agents, s2.agents, strict=True):
        assert a.robot == b.robot and a.workspace.shape == b.workspace.shape
        np.testing.assert_allclose(a.workspace.center, b.workspace.center, atol=1e-15)
        assert (a.workspace.radius, a.workspace.inner_radius) == (
            b.workspace.radius, b.workspace.inner_radius)


def test_explicit_shell_workspace_and_bad_shells():
    d = _raw(ARMS)
    d["agents"][0]["workspace"] = {"shape": "shell", "center": [0.0, 0.75, 0.672],
                                   "radius": 0.9, "inner_radius": 0.3}
    s = parse_scene(d, "s.toml")
    assert s.agents[0].workspace.radius == 0.9 and s.agents[0].workspace.inner_radius == 0.3
    bad = copy.deepcopy(d)
    bad["agents"][0]["workspace"]["inner_radius"] = 0.9
    _err(bad, r"agents\[0\]\.workspace\.inner_radius = 0\.9: expected an inner radius below")
    bad = copy.deepcopy(d)
    del bad["agents"][0]["workspace"]["inner_radius"]
    _err(bad, r"agents\[0\]\.workspace\.inner_radius is missing")
    bad = copy.deepcopy(d)
    bad["agents"][0]["workspace"]["half_extents"] = [0.1, 0.1, 0.1]
    _err(bad, r"agents\[0\]\.workspace\.half_extents .*no half_extents for a shell")
    bad = copy.deepcopy(d)
    bad["agents"][0]["workspace"]["inner_radius"] = -0.1
    _err(bad, r"inner_radius = -0\.1: expected a number >= 0")
    bad = copy.deepcopy(d)  # shell that misses the initial ball centre (0, 0.075, 0.6)
    bad["agents"][0]["workspace"].update(radius=0.5, inner_radius=0.2)
    _err(bad, r"agents\[0\]\.workspace = .*: expected a region containing")


@pytest.mark.parametrize("edit,match", [
    (lambda d: d["agents"][0].update(robot="three_arms/arm7"), r"agents\[0\]\.robot = "
     r"'three_arms/arm7': expected one of 'three_arms/arm0'"),
    (lambda d: d["agents"][1].update(robot="three_arms/arm0"),
     r"agents\[1\]\.robot = .*agents\[0\] has it"),
    (lambda d: d["agents"][1].update(robot="puma_hand/f1", radius=0.012),
     r"agents\[1\]\.robot = .*one robot model per scene"),
    (lambda d: d["agents"][0].update(radius=0.02),
     r"agents\[0\]\.radius = 0\.02: expected 0\.015, the radius of the sphere"),
    (lambda d: d["robot"].update(palm_position=[0.5, 0, 0.5]),
     r"robot\.palm_position = .*unknown"),
    (lambda d: d["robot"].update(margin=-1), r"robot\.margin = -1: expected a number >= 0"),
    (lambda d: [a.pop("robot") for a in d["agents"]],
     r"robot = .*no \[robot\] table \(no agent names a robot\)"),
], ids=["unknown", "twice", "two_models", "radius", "palm_for_arms", "margin", "table"])
def test_bad_robot_keys_are_one_line_errors(edit, match):
    d = _raw(ARMS)
    edit(d)
    _err(d, match)


def test_hand_palm_pose_validated_and_moves_the_shells():
    d = _raw(HAND)
    d["robot"]["palm_quaternion"] = [0.0, 2.0, 0.0, 0.0]
    _err(d, r"robot\.palm_quaternion = .*unit quaternion")
    d = _raw(HAND)
    d["robot"].update(palm_position=[0.5, 0.0, 0.6], reach="shell")  # tips out of reach
    _err(d, r"agents\[0\]\.robot = 'puma_hand/f0': expected a robot whose reachable shell "
            r"\(centre \[0\.545, 0\.0, 0\.56\].* contains the initial fingertip centre")
    d = _raw(HAND)
    d["robot"]["palm_position"] = [0.5, 0.0, 0.6]
    _err(d, r"agents\[0\]\.contact = .*reaches a ball of >= 2 mm around its start")
    d = _raw(ARMS)
    d["robot"]["reach"] = "inscribed"
    _err(d, r"robot\.reach = 'inscribed': expected one of 'shell'")


# ------------------------------------------------------------------ reachability


def test_shell_radii_are_extremes_of_a_refit():
    for chain, key in (("puma560/tip", "puma"), ("hand/f2", "finger")):
        _, lo, hi = reach.fit_radii(chain, samples=1500, seed=3, polish=2)
        c_lo, c_hi = reach.SHELL_RADII[key]
        assert c_lo - 1e-9 <= lo <= c_lo + 2e-3 and c_hi - 2e-3 <= hi <= c_hi + 1e-9


def test_workspace_for_contains_fk_samples_and_is_tight():
    rng = np.random.default_rng(0)
    s = load_scene(ARMS)
    for k, a in enumerate(s.agents):  # arms: MuJoCo FK of the full three-arm model
        name = f"three_arms/arm{k}"
        q = robot.sample_joints(rng, robot.chain_limits(name), 1500)
        tips = robot.chain_fk(name, q)
        ws = a.workspace
        r = np.linalg.norm(tips - ws.center, axis=1)
        assert r.min() >= ws.inner_radius and r.max() <= ws.radius
        # tight outside: within margin + 3 cm of the sampled maximum (the inner extreme is
        # rare under uniform sampling; test_shell_radii_are_extremes_of_a_refit covers it)
        assert ws.radius - r.max() < 0.04
    d = _raw(HAND)
    d["robot"]["reach"] = "shell"
    h = parse_scene(d)
    R = Rotation.from_quat(np.roll(h.robot.palm_quaternion, -1)).as_matrix()
    for k, a in enumerate(h.agents):  # fingers: hand model FK placed at the palm pose
        name = f"hand/f{k}"
        q = robot.sample_joints(rng, robot.chain_limits(name), 800)
        tips = robot.chain_fk(name, q) @ R.T + h.robot.palm_position
        r = np.linalg.norm(tips - a.workspace.center, axis=1)
        assert r.min() >= a.workspace.inner_radius and r.max() <= a.workspace.radius


def test_finger_reach_closed_form_against_fk_and_ik():
    rng = np.random.default_rng(5)
    h = load_scene(HAND)
    pp, pq = h.robot.palm_position, h.robot.palm_quaternion
    R = Rotation.from_quat(np.roll(pq, -1)).as_matrix()
    for k in range(3):  # every FK point (hand model placed at the palm) is reachable
        q = robot.sample_joints(rng, robot.chain_limits(f"hand/f{k}"), 1000)
        tips = robot.chain_fk(f"hand/f{k}", q) @ R.T + pp
        assert reach.finger_reachable(k, tips, pp, pq).all()
    # and the inscribed ball of each agent is reachable by IK (torch), sampled
    pytest.importorskip("torch")
    from jaxdex.robots.ik import IKSolver

    for k, a in enumerate(h.agents):
        u = rng.normal(size=(12, 3))
        u *= (a.workspace.radius * rng.random(12) ** (1 / 3) / np.linalg.norm(u, axis=1))[:, None]
        pts = a.workspace.center + u
        local = (pts - pp) @ R  # palm frame (= hand model world)
        solver = IKSolver(f"hand/f{k}", retries=8, seed=k)
        res = solver.solve(local)
        assert res.success.all() and res.residual.max() < 1e-4
        # points 3 cm beyond the ball on the far side of the finger: closed form says no,
        # IK agrees
        far = local + np.array([0.0, 0.0, -0.08])
        assert not reach.finger_reachable(k, far @ R.T + pp, pp, pq).any()
        assert not solver.solve(far[:4]).success.any()


def test_workspace_for_api():
    s = load_scene(ARMS)
    ws = reach.workspace_for(s.agents[2], s.robot)
    assert ws.shape == "shell" and ws.radius == s.agents[2].workspace.radius
    np.testing.assert_array_equal(ws.center, s.agents[2].workspace.center)
    assert reach.robot_of_chain("three_arms/arm1") == "arm1"
    assert reach.robot_of_chain("puma_hand/f2") == "puma_hand"
    assert reach.tip_radius("puma_hand/f0") == dh.FINGERTIP_RADIUS
    with pytest.raises(UserError, match="robot"):
        reach.chain_shell("three_arms/arm9")


# ------------------------------------------------------------------ IK outputs (torch)


def carried_plan(scene, n=4):
    """A plan.json-like dict that carries the start grasp to the goal (contacts fixed)."""
    s0, g = scene.task.start, scene.task.goal
    sl = Slerp([0, 1], Rotation.from_quat([np.roll(s0.quaternion, -1),
                                           np.roll(g.quaternion, -1)]))
    phases = []
    for j in range(n + 1):
        u = j / n
        q = np.roll(sl([u]).as_quat()[0], 1)
        pose = Pose((1 - u) * s0.position + u * g.position, q)
        phases.append({"t": 0.25 * j, "agents": [
            {"name": a.name, "fingertip_center": scene.tip_center(i, pose).tolist(),
             "force": [float(i), float(j), 1.0]} for i, a in enumerate(scene.agents)]})
    return {"phases": phases}


@pytest.fixture(scope="module")
def arms_ik():
    pytest.importorskip("torch")
    from jaxdex.robots import outputs

    s = load_scene(ARMS)
    plan = carried_plan(s)
    return s, plan, outputs.robot_joints(s, plan)


def test_ik_of_carried_arm_plan(arms_ik):
    s, plan, rj = arms_ik
    rep = rj.report
    assert rj.robots == ("arm0", "arm1", "arm2")
    assert rep["ok"] and rep["max_residual_m"] < 1e-3 and rep["limits_ok"]
    assert rep["max_step_rad"] <= 0.1
    assert rj.q["arm0"].shape == (4 * 4 + 1, 6)
    # independent check: MuJoCo FK of the three-arm model at the phase joints
    from jaxdex.robots import outputs

    pj = outputs.phase_joints(rj)
    assert len(pj) == 5 and set(pj[0]) == {"arm0", "arm1", "arm2"}
    m = robot.load_model("three_arms")
    for j, ph in enumerate(plan["phases"]):
        qfull = np.concatenate([pj[j][f"arm{k}"] for k in range(3)])
        T, _ = robot.mujoco_site_poses(m, qfull[None], tuple(f"arm{k}_tip" for k in range(3)))
        want = np.array([a["fingertip_center"] for a in ph["agents"]])
        np.testing.assert_allclose(T[0, :, :3, 3], want, atol=1e-3)


def test_references_are_synchronised_and_within_limits(arms_ik):
    from jaxdex.robots import outputs

    _, plan, rj = arms_ik
    ref = outputs.references(rj, plan, dt=0.003)
    d = len(ref.columns)
    assert d == 18 and ref.q.shape == (ref.t.shape[0], d)
    assert np.allclose(np.diff(ref.t)[:-1], 0.003)
    assert ref.t[-1] == pytest.approx(ref.duration)
    # rest to rest on the IK path ends
    pts = np.concatenate([rj.q[r] for r in rj.robots], axis=1)
    np.testing.assert_allclose(ref.q[0], pts[0], atol=1e-9)
    np.testing.assert_allclose(ref.q[-1], pts[-1], atol=1e-6)
    vmax, _, _ = outputs.joint_limits_for(rj)
    assert np.all(np.abs(ref.qd) <= vmax * (1 + 1e-6))
    # lower bound: no joint can cover its total variation faster than at vmax
    assert ref.duration >= np.max(np.abs(np.diff(pts, axis=0)).sum(0) / vmax) - 1e-9
    # forces: at lambda = phase j they equal the plan's forces of phase j
    for j in range(5):
        s = int(np.argmin(np.abs(ref.lam - j)))
        if abs(ref.lam[s] - j) < 1e-6:
            np.testing.assert_allclose(ref.forces[s, 1], [1.0, j, 1.0], atol=1e-9)
    assert np.all(np.diff(ref.lam) >= -1e-12) and ref.lam[-1] == pytest.approx(4.0)
    text = outputs.references_csv(ref)
    head = text.splitlines()[0].split(",")
    assert head[:3] == ["t", "lambda", "arm0_q1"] and head[-1] == "arm2_fz"


def test_hand_ik_of_carried_cube_plan():
    pytest.importorskip("torch")
    from jaxdex.robots import outputs

    s = load_scene(HAND)
    plan = carried_plan(s, n=8)  # fingers move ~0.05 rad per sample (bound: 0.1)
    rj = outputs.robot_joints(s, plan)
    assert rj.robots == ("puma_hand",) and rj.q["puma_hand"].shape == (33, 15)
    assert rj.report["ok"] and rj.report["max_residual_m"] < 1e-3 and rj.report["limits_ok"]
    # the arm holds the palm still: arm joints constant along the path
    assert np.ptp(rj.q["puma_hand"][:, :6], axis=0).max() < 1e-3
    # independent: MuJoCo FK of the full puma_hand model
    m = robot.load_model("puma_hand")
    T, _ = robot.mujoco_site_poses(m, rj.q["puma_hand"][rj.phase_index],
                                   tuple(f"hand_f{k}_tip" for k in range(3)))
    want = np.array([[a["fingertip_center"] for a in ph["agents"]] for ph in plan["phases"]])
    np.testing.assert_allclose(T[..., :3, 3], want, atol=1e-3)


def test_joint_states_in_mcap(tmp_path, arms_ik):
    from jaxdex.mcaplog import McapLog, read_mcap
    from jaxdex.robots import outputs

    _, plan, rj = arms_ik
    ref = outputs.References(np.array([0.0, 0.003]), np.zeros(2), np.ones((2, 2)),
                             np.zeros((2, 2)), np.zeros((2, 3, 3)), ("a_q1", "a_q2"),
                             ("a", "b", "c"), 0.003, {})
    with McapLog(tmp_path / "r.mcap") as log:
        log.log_joint_states(outputs.joint_state_messages(ref, every=1), t0_ns=10**9)
    msgs = read_mcap(tmp_path / "r.mcap")["/robot/joint_states"]
    assert len(msgs) == 2
    schema, t, m = msgs[1]
    assert schema == "foxglove.JointStates" and t == 10**9 + 3_000_000
    assert m["joints"][1] == {"name": "a_q2", "position": 1.0, "velocity": 0.0}


# ------------------------------------------------------------------ torch optional


def test_robot_scene_without_torch_fails_with_one_line(tmp_path):
    code = (
        "import sys; sys.modules['torch'] = None; sys.modules['pytorch_kinematics'] = None\n"
        "from jaxdex.cli import main\n"
        "from jaxdex.scene import load_scene\n"
        f"load_scene({str(ROOT / 'configs/scenes/box_3f_rotate.toml')!r})\n"
        f"load_scene({str(ARMS)!r})  # robot scenes load (FK is MuJoCo)\n"
        f"sys.exit(main(['plan', {str(ARMS)!r}, '--out', {str(tmp_path / 'o')!r}]))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120, env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "pip install 'jaxdex[robots]'" in lines[0]
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_plan_cli_writes_robot_outputs(tmp_path):
    pytest.importorskip("torch")
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "jaxdex.cli", "plan", str(ARMS), "--chains",
                        "32", "--steps", "100", "--out", str(out), "--no-plots", "--quiet"],
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    plan = json.loads((out / "plan.json").read_text())
    info = json.loads((out / "robots.json").read_text())
    assert all(set(ph["joints"]) == {"arm0", "arm1", "arm2"} for ph in plan["phases"])
    assert all(len(q) == 6 for q in plan["phases"][-1]["joints"].values())
    assert info["ik"]["max_residual_m"] < 1e-3 and info["ik"]["limits_ok"]
    rows = (out / "references.csv").read_text().splitlines()
    assert len(rows) > 10 and rows[0].startswith("t,lambda,arm0_q1")


def test_committed_fig3_plan_joints_reach_its_fingertips(tmp_path):
    """The plan behind paper_figs/fig3: its IK joints put the balls on the planned centres
    (MuJoCo FK), inside the joint ranges; the figure script draws it."""
    plan = json.loads((ROOT / "paper_figs/data/three_arms_box_plan.json").read_text())
    assert plan["scene"] == "three_arms_box" and plan["feasible"]
    m = robot.load_model("three_arms")
    for ph in plan["phases"]:
        q = np.concatenate([ph["joints"][f"arm{k}"] for k in range(3)])
        assert np.all((q >= m.jnt_range[:18, 0]) & (q <= m.jnt_range[:18, 1]))
        T, _ = robot.mujoco_site_poses(m, q[None], tuple(f"arm{k}_tip" for k in range(3)))
        want = np.array([a["fingertip_center"] for a in ph["agents"]])
        np.testing.assert_allclose(T[0, :, :3, 3], want, atol=1e-3)
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "fig3", ROOT / "paper_figs/fig3_cooperating_arms.py")
    fig3 = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fig3)
    assert fig3.main(tmp_path) == 0
    assert (tmp_path / "fig3_cooperating_arms.png").stat().st_size > 20_000
