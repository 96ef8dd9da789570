"""Robot models, MuJoCo FK against a direct DH product, reachability shells (no torch)."""

import math
import subprocess
import sys

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from jaxdex.robots import build_models, dh, reach, robot

D = math.pi / 180
# PUMA 560 joint ranges, degrees (Corke's Robotics Toolbox, Puma560.py qlim)
PUMA_QLIM_DEG = [(-160, 160), (-45, 225), (-225, 45), (-110, 170), (-100, 100), (-266, 266)]
H = 0.672  # shoulder height


def _rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def _tr(x, y, z):
    out = np.eye(4)
    out[:3, 3] = (x, y, z)
    return out


def test_committed_models_match_generator():
    assert build_models.main(["--check"]) == 0


@pytest.mark.parametrize("name", robot.MODEL_NAMES)
def test_models_compile_with_expected_joints(name):
    m = robot.load_model(name)
    nq = {"puma560": 6, "hand": 9, "puma_hand": 15, "three_arms": 18}[name]
    assert m.nq == nq and m.nu == nq
    assert np.all(m.jnt_limited == 1)
    assert np.all(m.jnt_type == mujoco.mjtJoint.mjJNT_HINGE)


def test_puma_joint_ranges_are_the_published_ones():
    m = robot.load_model("puma560")
    rng = robot.joint_limits(m, robot.chain_spec("puma560/tip").joints)
    np.testing.assert_allclose(rng, np.array(PUMA_QLIM_DEG) * D, atol=1e-12)


def test_puma_zero_pose_closed_form():
    # q = 0: wrist centre at (a2 + a3, -d3, d4) from the shoulder (Corke's fkine(qz))
    m = robot.load_model("puma560")
    T, _ = robot.mujoco_site_poses(m, np.zeros((1, 6)), ("puma_frame6",))
    np.testing.assert_allclose(T[0, 0, :3, 3], [0.4318 + 0.0203, -0.15005, 0.4318 + H], atol=1e-12)


def _random_q(name, n, seed):
    return robot.sample_joints(np.random.default_rng(seed), robot.chain_limits(name), n)


def test_mujoco_fk_matches_dh_product_puma():
    q = _random_q("puma560/tip", 50, 1)
    m = robot.load_model("puma560")
    T, _ = robot.mujoco_site_poses(m, q, ("puma_frame6", "puma_flange", "puma_tip"))
    ref = dh.puma_tip_fk(q, base=_tr(0, 0, H))
    for k, site in enumerate(("wrist", "flange", "tip")):
        np.testing.assert_allclose(T[:, k], ref[site], atol=1e-12)


def test_mujoco_fk_matches_dh_product_three_arms():
    m = robot.load_model("three_arms")
    for k in range(3):
        name = f"three_arms/arm{k}"
        q = _random_q(name, 20, 10 + k)
        ang = math.pi / 2 + 2 * math.pi * k / 3
        base = _tr(0.75 * math.cos(ang), 0.75 * math.sin(ang), H) @ _rz(ang + math.pi)
        T, _ = robot.mujoco_site_poses(m, q, (f"arm{k}_tip",), robot.chain_spec(name).joints)
        np.testing.assert_allclose(T[:, 0], dh.puma_tip_fk(q, base=base)["tip"], atol=1e-12)
        # the arms face the table centre: at q = 0 the wrist is on the inward side
        T0, _ = robot.mujoco_site_poses(m, np.zeros((1, 18)), (f"arm{k}_frame6",))
        assert np.linalg.norm(T0[0, 0, :2, 3]) < 0.75


def test_mujoco_fk_matches_dh_product_hand():
    parts = [_random_q("puma_hand/flange", 30, 2)]
    parts += [_random_q(f"hand/f{k}", 30, 3 + k) for k in range(3)]
    q = np.concatenate(parts, axis=1)
    m = robot.load_model("puma_hand")
    T, _ = robot.mujoco_site_poses(m, q, tuple(f"hand_f{k}_tip" for k in range(3)))
    np.testing.assert_allclose(T[..., :3, 3], dh.puma_hand_fk(q, base=_tr(0, 0, H)), atol=1e-12)
    # the hand alone: fingertips in the palm frame
    tips = [robot.chain_fk(f"hand/f{k}", q[:, 6 + 3 * k : 9 + 3 * k]) for k in range(3)]
    tips = np.stack(tips, axis=1)
    np.testing.assert_allclose(tips, dh.hand_fk(q[:, 6:]), atol=1e-12)


def test_shell_radii_closed_forms():
    # PUMA ball centre: furthest when the elbow is straight and the tool points outward
    c, lo, hi = reach.fit_radii("puma560/tip", samples=2000, polish=2)
    tool = dh.PUMA_FLANGE_OFFSET + dh.PUMA_TOOL_LENGTH
    r_max = math.hypot(0.15005, 0.4318 + math.hypot(0.0203, 0.4318)) + tool
    np.testing.assert_allclose(c, [0, 0, H], atol=1e-12)
    assert hi == pytest.approx(r_max, abs=1e-6)
    # finger: radius from the flexion-axis origin depends on q3 only
    c, lo, hi = reach.fit_radii("hand/f1", samples=1000, polish=2)
    l2, l3 = 0.06, 0.05
    assert hi == pytest.approx(l2 + l3, abs=1e-6)
    q3 = 130 * D
    assert lo == pytest.approx(math.sqrt(l2 * l2 + l3 * l3 + 2 * l2 * l3 * math.cos(q3)), abs=1e-6)


@pytest.fixture(scope="module")
def arm_shell():
    return reach.fit_shell("three_arms/arm2", margin=0.01, samples=2000, polish=2)


def test_shell_contains_fk_samples_and_flags_outside(arm_shell):
    name = "three_arms/arm2"
    tips, _ = robot.chain_points(name, _random_q(name, 3000, 99))
    viol = jax.jit(reach.shell_violation)(arm_shell, jnp.asarray(tips))
    assert float(jnp.max(viol)) == 0.0
    rng = np.random.default_rng(7)
    u = rng.normal(size=(200, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    c = np.asarray(arm_shell.center)
    far = c + (float(arm_shell.r_max) + 0.05) * u
    np.testing.assert_allclose(reach.shell_violation(arm_shell, far), 0.05, atol=1e-12)
    near = c + 0.5 * float(arm_shell.r_min) * u
    np.testing.assert_allclose(
        reach.shell_violation(arm_shell, near), 0.5 * float(arm_shell.r_min), atol=1e-12
    )
    # no FK sample is that close to the shoulder or that far from it
    r = np.linalg.norm(tips - c, axis=1)
    assert r.min() > 0.5 * float(arm_shell.r_min) and r.max() < float(arm_shell.r_max)


def test_shell_violation_dtype_grad_and_stacking(arm_shell):
    shells = reach.stack_shells([arm_shell, arm_shell])
    p32 = jnp.zeros((5, 2, 3), jnp.float32)
    out = reach.shell_violation(shells, p32)
    assert out.shape == (5, 2) and out.dtype == jnp.float32
    g = jax.grad(lambda p: reach.shell_violation(arm_shell, p).sum())(
        jnp.asarray(arm_shell.center) + jnp.array([0.0, 0.0, 2.0])
    )
    np.testing.assert_allclose(g, [0.0, 0.0, 1.0], atol=1e-12)
    g0 = jax.grad(lambda p: reach.shell_violation(arm_shell, p))(jnp.asarray(arm_shell.center))
    assert np.all(np.isfinite(g0))


def test_unknown_chain_is_user_error():
    from jaxdex.errors import UserError

    with pytest.raises(UserError, match="chain"):
        robot.chain_spec("puma999/tip")


NO_TORCH = """
import sys
sys.modules["torch"] = None
sys.modules["pytorch_kinematics"] = None
import numpy as np
import jaxdex.robots as r
from jaxdex.errors import UserError
print(np.round(r.chain_fk("puma560/flange", np.zeros((1, 6)))[0], 4).tolist())
try:
    r.IKSolver
except UserError as exc:
    print("ERR", str(exc))
"""


def test_without_torch_fk_works_and_ik_names_the_extra():
    out = subprocess.run(
        [sys.executable, "-c", NO_TORCH], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().splitlines()
    assert len(lines) == 2
    assert lines[0].startswith("[0.4521,")
    assert lines[1].startswith("ERR ") and "\n" not in lines[1]
    assert "pip install torch==2.13.0 && pip install 'jaxdex[robots]'" in lines[1]


def test_agent_shells_of_three_arms():
    shells = reach.agent_shells("three_arms", samples=1000, polish=1)
    assert shells.center.shape == (3, 3) and shells.r_max.shape == (3,)
    np.testing.assert_allclose(np.linalg.norm(np.asarray(shells.center)[:, :2], axis=1), 0.75)
    np.testing.assert_allclose(np.asarray(shells.center)[:, 2], H)
    q = np.stack([_random_q(f"three_arms/arm{k}", 500, 40 + k) for k in range(3)], axis=1)
    tips = np.stack([robot.chain_fk(f"three_arms/arm{k}", q[:, k]) for k in range(3)], axis=1)
    v = reach.shell_violation(shells, tips)
    assert v.shape == (500, 3) and float(v.max()) == 0.0
    # the table centre is reachable by every arm; a point 2 m above it by none
    assert np.all(np.asarray(reach.shell_violation(shells, np.array([0.0, 0.0, 0.5]))) == 0)
    assert np.all(np.asarray(reach.shell_violation(shells, np.array([0.0, 0.0, 2.5]))) > 0.5)


@pytest.mark.parametrize("name", ["puma_hand", "three_arms"])
def test_actuators_hold_nominal_pose_under_gravity(name):
    m = robot.load_model(name)
    d = mujoco.MjData(m)
    q0 = np.zeros(m.nq)
    if name == "three_arms":
        q0[:] = np.tile(robot.PUMA_NOMINAL, 3)
    else:
        q0[:6] = robot.PUMA_NOMINAL
        q0[6:] = np.tile(robot.FINGER_NOMINAL, 3)
    d.qpos[:] = q0
    d.ctrl[:] = q0
    for _ in range(500):
        mujoco.mj_step(m, d)
    assert np.abs(d.qpos - q0).max() < 1e-3
    assert np.abs(d.qvel).max() < 1e-2


def test_models_load_in_mjx():
    from mujoco import mjx

    for name in robot.MODEL_NAMES:
        mx = mjx.put_model(robot.load_model(name))
        assert mx.nq == robot.load_model(name).nq


def test_models_regenerate_when_files_are_missing(tmp_path, monkeypatch):
    # wheels without package data still get identical models from the generator
    committed = {n: (robot.model_xml(n), robot.model_urdf(n)) for n in robot.MODEL_NAMES}
    monkeypatch.setattr(robot, "MODELS_DIR", tmp_path)
    for name in robot.MODEL_NAMES:
        assert not robot.model_path(name).exists()
        assert (robot.model_xml(name), robot.model_urdf(name)) == committed[name]


def test_chain_skeleton_runs_from_shoulder_to_tip():
    q = _random_q("three_arms/arm2", 4, 21)
    sk = robot.chain_skeleton("three_arms/arm2", q)
    assert sk.shape == (4, 5, 3)  # shoulder, elbow, forearm start, wrist centre, ball centre
    np.testing.assert_allclose(sk[:, 0], np.tile([0.75 * math.cos(math.pi / 2 + 4 * math.pi / 3),
                                                  0.75 * math.sin(math.pi / 2 + 4 * math.pi / 3),
                                                  H], (4, 1)), atol=1e-12)
    np.testing.assert_allclose(sk[:, -1], robot.chain_fk("three_arms/arm2", q), atol=1e-12)
    # upper arm and forearm lengths
    np.testing.assert_allclose(np.linalg.norm(sk[:, 1] - sk[:, 0], axis=1), 0.4318, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(sk[:, 3] - sk[:, 2], axis=1), 0.4318, atol=1e-12)


def test_hand_shells_follow_the_palm_pose():
    shells = reach.agent_shells("hand", samples=1000, polish=1)
    m = robot.load_model("puma_hand")
    parts = [_random_q("puma_hand/flange", 200, 60)]
    parts += [_random_q(f"hand/f{k}", 200, 61 + k) for k in range(3)]
    q = np.concatenate(parts, axis=1)
    sites = ("puma_flange", "hand_f0_tip", "hand_f1_tip", "hand_f2_tip")
    T, _ = robot.mujoco_site_poses(m, q, sites)
    R, p = T[:, 0, :3, :3], T[:, 0, :3, 3]
    world = reach.transform_shell(shells, R[:, None], p[:, None])  # (200, 3) shells
    assert world.center.shape == (200, 3, 3)
    assert float(jnp.max(reach.shell_violation(world, T[:, 1:, :3, 3]))) == 0.0
    # finger k's tip is outside finger j's shell somewhere (the shells are per finger)
    wrong = reach.shell_violation(world, T[:, 1:, :3, 3][:, [1, 2, 0]])
    assert float(jnp.max(wrong)) > 0.01


# ------------------------------------------------------------------ audit (MuJoCo clearance)


def _nominal_three_arms():
    return np.tile(robot.PUMA_NOMINAL, 3)[None]


ARM_JOINTS = tuple(f"arm{k}_q{i}" for k in range(3) for i in range(1, 7))


def _geom_pos(model, q, geom):
    m = robot.load_model(model)
    d = mujoco.MjData(m)
    d.qpos[:] = q
    mujoco.mj_kinematics(m, d)
    return d.geom_xpos[m.geom(geom).id].copy()


def test_clearance_sphere_and_box_objects_closed_forms():
    from jaxdex.robots import audit

    q = _nominal_three_arms()
    w = _geom_pos("three_arms", q[0], "arm1_wrist_g")  # sphere, r = 0.04
    ident = np.array([[1.0, 0, 0, 0]])
    for gap in (0.03, -0.01):  # clear and penetrating
        # sphere object r = 0.05 straight above the wrist ball
        c = w + np.array([0.0, 0.0, 0.04 + 0.05 + gap])
        cl = audit.clearance("three_arms", ARM_JOINTS, q, c[None], ident, "sphere", (0.05,))
        p = cl.pairs.index(("arm1_wrist_g", audit.OBJECT_GEOM))
        assert cl.kinds[p] == "object"
        assert cl.distance[0, p] == pytest.approx(gap, abs=1e-9)
        # box object (half 0.1) with its -z face gap above the wrist ball
        c = w + np.array([0.0, 0.0, 0.04 + 0.1 + gap])
        cl = audit.clearance("three_arms", ARM_JOINTS, q, c[None], ident, "box", (0.1,) * 3)
        assert cl.distance[0, p] == pytest.approx(gap, abs=1e-6)


def test_clearance_pairs_leave_out_intended_contacts():
    from jaxdex.robots import audit

    _, pairs, kinds = audit.collision_model("three_arms", "box", (0.06, 0.06, 0.06))
    m = audit.collision_model("three_arms", "box", (0.06, 0.06, 0.06))[0]
    named = [(m.geom(a).name, m.geom(b).name) for a, b in pairs]
    assert not any(a.endswith("_tip_g") and b == audit.OBJECT_GEOM for a, b in named)
    assert not any("pedestal" in a and b == "floor" for a, b in named)
    assert not any(a[:4] == b[:4] for a, b in named if b.startswith("arm"))  # same arm
    # every geom of an arm faces every geom of the other two arms (11 geoms per arm)
    assert kinds.count("robots") == 3 * 11 * 11
    assert ("arm0_tip_g", "table_top") in named and ("arm2_link4_g0", audit.OBJECT_GEOM) in named


def test_object_poses_slerp_between_phases():
    from jaxdex.robots import audit

    h = math.radians(15)
    plan = {"phases": [
        {"object_pose": {"position": [0, 0, 0.6], "quaternion": [1, 0, 0, 0]}},
        {"object_pose": {"position": [0.04, 0, 0.62],
                         "quaternion": [math.cos(h), 0, 0, math.sin(h)]}}]}
    p, qt = audit.object_poses(plan, np.array([0.0, 0.5, 1.0]))
    np.testing.assert_allclose(p[1], [0.02, 0, 0.61], atol=1e-12)
    np.testing.assert_allclose(qt[1], [math.cos(h / 2), 0, 0, math.sin(h / 2)], atol=1e-12)
    np.testing.assert_allclose(qt[2], [math.cos(h), 0, 0, math.sin(h)], atol=1e-12)


def test_committed_fig3_plan_is_collision_free_at_its_phases():
    import json
    from pathlib import Path

    from jaxdex.robots import audit

    plan = json.loads((Path(__file__).resolve().parents[1] /
                       "paper_figs/data/three_arms_box_plan.json").read_text())
    q = np.array([np.concatenate([ph["joints"][f"arm{k}"] for k in range(3)])
                  for ph in plan["phases"]])
    lam = np.arange(len(plan["phases"]), dtype=float)
    pos, quat = audit.object_poses(plan, lam)
    cl = audit.clearance("three_arms", ARM_JOINTS, q, pos, quat, "box",
                         plan["object"]["half_extents"])
    assert cl.distance.min() > 0.0
    # the balls' sticks (r 12 mm inside the r 15 mm balls) pass 3 mm from the faces
    obj = np.asarray(cl.kinds) == "object"
    assert cl.distance[:, obj].min() == pytest.approx(0.003, abs=5e-4)


NO_TORCH_REST = """
import importlib, pkgutil, sys
sys.modules["torch"] = None
sys.modules["pytorch_kinematics"] = None
import jaxdex
from jaxdex.cli import main
from jaxdex.errors import UserError
for mod in pkgutil.walk_packages(jaxdex.__path__, "jaxdex."):
    try:
        importlib.import_module(mod.name)
    except UserError as exc:
        print("NEEDS", mod.name, str(exc))
sys.exit(main(["plan", sys.argv[1], "--chains", "4", "--steps", "30", "--chunk", "10",
               "--out", sys.argv[2], "--no-plots", "--quiet"]))
"""


@pytest.mark.slow
def test_without_torch_everything_else_works(tmp_path):
    """Without torch every module but the IK ones imports, and a non-robot plan runs."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-c", NO_TORCH_REST,
                        str(root / "configs/scenes/planar_disk_2f.toml"), str(out)],
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    needs = [ln.split()[1] for ln in r.stdout.splitlines() if ln.startswith("NEEDS ")]
    assert sorted(needs) == ["jaxdex.robots.ik", "jaxdex.robots.joint_paths"]
    assert all("pip install 'jaxdex[robots]'" in ln for ln in r.stdout.splitlines()
               if ln.startswith("NEEDS "))
    assert (out / "plan.json").is_file() and (out / "summary.json").is_file()


def test_robot_scene_messages_draw_the_plan_in_foxglove(tmp_path):
    """The /scene entity "robot_motion" of the committed Fig. 3 plan: ball spheres on the
    planned fingertip centres, the object cube at the planned pose, valid MCAP."""
    import json
    from pathlib import Path

    from jaxdex.mcaplog import McapLog, read_mcap
    from jaxdex.robots import outputs

    plan = json.loads((Path(__file__).resolve().parents[1] /
                       "paper_figs/data/three_arms_box_plan.json").read_text())
    n = len(plan["phases"])
    q = np.array([np.concatenate([ph["joints"][f"arm{k}"] for k in range(3)])
                  for ph in plan["phases"]])
    lam = np.arange(n, dtype=float)
    ref = outputs.References(lam * 0.5, lam, q, np.zeros_like(q), np.zeros((n, 3, 3)),
                             ARM_JOINTS, ("arm0", "arm1", "arm2"), 0.5 * (n - 1), {})
    msgs = outputs.robot_scene_messages(ref, plan, "three_arms", every=1)
    assert len(msgs) == n
    with McapLog(tmp_path / "r.mcap") as log:
        outputs.log_robot_scene(log, msgs, 10**9)
    got = read_mcap(tmp_path / "r.mcap")["/scene"]
    assert len(got) == n and got[-1][1] == 10**9 + int(0.5 * (n - 1) * 1e9)
    for j, (_, _, m) in enumerate(got):
        (ent,) = m["entities"]
        assert ent["id"] == "robot_motion"
        balls = [s["pose"]["position"] for s in ent["spheres"] if s["size"]["x"] == 0.03]
        assert len(balls) == 3
        want = np.array([a["fingertip_center"] for a in plan["phases"][j]["agents"]])
        have = np.array([[b["x"], b["y"], b["z"]] for b in balls])
        assert np.abs(have - want).max() < 1e-3
        cube = ent["cubes"][-1]
        np.testing.assert_allclose([cube["pose"]["position"][c] for c in "xyz"],
                                   plan["phases"][j]["object_pose"]["position"], atol=1e-6)
        assert cube["size"]["x"] == pytest.approx(0.12)


def test_reachability_term_in_the_energy_closed_form():
    """The annealing energy's workspace distance of an arm ball held still on the box
    (V = 0) against the closed form |c_j - shoulder| - r_max with the box moving along
    its lerp / z-turn path; a shell that the goal leaves by ~5 mm."""
    import tomllib
    from pathlib import Path

    import jax.numpy as jnp
    from jaxdex.kernels import energy

    from jaxdex.problem import build_problem
    from jaxdex.scene import parse_scene

    root = Path(__file__).resolve().parents[1]
    d = tomllib.loads((root / "configs/scenes/three_arms_box.toml").read_text())
    sh, r_max = np.array([0.0, 0.75, 0.672]), 0.682
    d["agents"][0]["workspace"] = {"shape": "shell", "center": sh.tolist(), "radius": r_max,
                                   "inner_radius": 0.3}
    pr = build_problem(parse_scene(d, "s.toml"), dtype=jnp.float64)
    n = pr.static.n
    V = jnp.zeros((n, pr.static.k), jnp.int32)
    ws = np.asarray(jax.jit(lambda V: energy.full_cache(pr.static, pr.arrays, V))(V).ws)
    t = np.linspace(0.0, 1.0, n + 1)
    ang = math.radians(30) * t
    # arm0 ball centre in the box frame: +y face contact (0, 0.06, 0) + radius 0.015 along +y
    c = np.stack([0.04 * t - 0.075 * np.sin(ang), 0.075 * np.cos(ang), 0.6 + 0.02 * t], -1)
    want = np.maximum(np.linalg.norm(c - sh, axis=1) - r_max, 0.0)
    np.testing.assert_allclose(ws[:, 0], want, atol=1e-6)
    assert want[0] == 0.0 and want[-1] > 0.004  # starts inside, ends outside
    assert np.all(ws[:, 1:] == 0.0)  # the derived shells of the other arms hold
