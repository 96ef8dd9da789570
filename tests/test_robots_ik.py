"""pytorch-kinematics FK and IK of the robot models, checked with MuJoCo FK and DH products."""

import mujoco
import numpy as np
import pytest

pytest.importorskip("torch")
pk = pytest.importorskip("pytorch_kinematics")

from jaxdex.robots import dh, ik, reach, robot  # noqa: E402


def _random_q(name, n, seed):
    return robot.sample_joints(np.random.default_rng(seed), robot.chain_limits(name), n)


@pytest.mark.parametrize("name", sorted(robot.CHAINS))
def test_pk_fk_matches_mujoco(name):
    q = _random_q(name, 40, sorted(robot.CHAINS).index(name))
    T_pk = ik.pk_fk(name, q)
    spec = robot.chain_spec(name)
    T_mj, _ = robot.mujoco_site_poses(robot.load_model(spec.model), q, (spec.tip,), spec.joints)
    if spec.root:
        R0, p0 = robot.root_pose(name)
        T_mj[:, 0, :3, 3] = (T_mj[:, 0, :3, 3] - p0) @ R0
        T_mj[:, 0, :3, :3] = R0.T @ T_mj[:, 0, :3, :3]
    # positions to 1e-6 m (pytorch-kinematics parses origins in float32), rotations 1e-6
    assert np.abs(T_pk[:, :3, 3] - T_mj[:, 0, :3, 3]).max() < 1e-6
    assert np.abs(T_pk[:, :3, :3] - T_mj[:, 0, :3, :3]).max() < 1e-6


def test_pk_fk_matches_dh_product():
    q = _random_q("puma560/tip", 40, 5)
    base = dh.translation(0, 0, dh.PUMA_SHOULDER_HEIGHT)
    ref = dh.puma_tip_fk(q, base=base)["tip"]
    assert np.abs(ik.pk_fk("puma560/tip", q) - ref).max() < 1e-6


def test_pk_mjcf_reader_gap_is_documented():
    # why the chains come from the URDF twins: the MJCF reader of pytorch-kinematics 0.10
    # does not map MuJoCo 4 joint types. If this starts passing, the twin may go.
    with pytest.raises(KeyError):
        pk.build_chain_from_mjcf(robot.model_xml("puma560"))


@pytest.mark.parametrize("model,tip", [("three_arms", "arm2_tip"), ("puma_hand", "hand_f1_tip")])
def test_pk_mjcf_reader_with_integer_joint_types_agrees(monkeypatch, model, tip):
    # the gap is only the joint-type map: keyed by integers, the MJCF reader builds chains
    # of our models (hinges at body origins) that agree with MuJoCo
    import pytorch_kinematics.mjcf as pm
    import torch

    monkeypatch.setattr(pm, "JOINT_TYPE_MAP", {int(k): v for k, v in pm.JOINT_TYPE_MAP.items()})
    chain = pk.SerialChain(pk.build_chain_from_mjcf(robot.model_xml(model)), tip, "")
    chain = chain.to(dtype=torch.float64)
    m = robot.load_model(model)
    joints = tuple(chain.get_joint_parameter_names())
    limits = robot.joint_limits(m, joints)
    q = robot.sample_joints(np.random.default_rng(8), limits, 30)
    p = chain.forward_kinematics(torch.as_tensor(q)).get_matrix()[:, :3, 3].numpy()
    T, _ = robot.mujoco_site_poses(m, q, (tip,), joints)
    assert np.abs(p - T[:, 0, :3, 3]).max() < 1e-6


@pytest.fixture(scope="module")
def arm_solver():
    return ik.IKSolver("three_arms/arm1", retries=8, seed=1)


def _check_limits(solver, q):
    assert np.all(q >= solver.limits[:, 0] - 1e-9) and np.all(q <= solver.limits[:, 1] + 1e-9)


def test_batched_ik_reaches_fk_targets(arm_solver):
    name = "three_arms/arm1"
    targets = robot.chain_fk(name, _random_q(name, 48, 11))
    res = arm_solver.solve(targets)
    assert res.q.shape == (48, 6) and res.success.shape == (48,)
    assert res.success.mean() >= 0.95
    err = np.linalg.norm(robot.chain_fk(name, res.q) - targets, axis=1)  # independent FK
    assert np.all(err[res.success] < 1e-3)
    np.testing.assert_allclose(err, res.residual, atol=1e-6)
    _check_limits(arm_solver, res.q)


def test_ik_flags_unreachable_targets(arm_solver):
    shell = reach.fit_shell("three_arms/arm1", margin=0.0, samples=500, polish=1)
    c = np.asarray(shell.center)
    far = c + np.array([[0.0, 0.0, 1.0], [0.6, 0.8, 0.0]]) * (float(shell.r_max) + 0.1)
    res = arm_solver.solve(far)
    assert not res.success.any()
    assert np.all(res.residual > 0.09)


def test_pose_ik_with_orientation():
    name = "puma560/flange"
    q = _random_q(name, 16, 3)
    spec = robot.chain_spec(name)
    T, _ = robot.mujoco_site_poses(robot.load_model(spec.model), q, (spec.tip,), spec.joints)
    quats = np.zeros((16, 4))
    for i in range(16):
        mujoco.mju_mat2Quat(quats[i], T[i, 0, :3, :3].ravel())
    solver = ik.IKSolver(name, retries=12, seed=2, rot_tol=1e-3)
    res = solver.solve(T[:, 0, :3, 3], quats)
    assert res.success.mean() >= 0.9
    ok = res.success
    model = robot.load_model(spec.model)
    T2, _ = robot.mujoco_site_poses(model, res.q[ok], (spec.tip,), spec.joints)
    assert np.abs(T2[:, 0, :3, 3] - T[ok, 0, :3, 3]).max() < 1e-3
    cosang = (np.einsum("bij,bij->b", T2[:, 0, :3, :3], T[ok, 0, :3, :3]) - 1) / 2
    assert np.all(np.arccos(np.clip(cosang, -1, 1)) < 2e-3)


def test_finger_ik_in_palm_frame_and_arm_plus_finger():
    q = _random_q("hand/f2", 24, 4)
    targets = robot.chain_fk("hand/f2", q)
    res = ik.IKSolver("hand/f2", retries=6, seed=4).solve(targets)
    assert res.success.all()
    np.testing.assert_allclose(robot.chain_fk("hand/f2", res.q), targets, atol=1e-3)
    # 9-DOF chain: arm and one finger
    q9 = _random_q("puma_hand/f0", 16, 6)
    t9 = robot.chain_fk("puma_hand/f0", q9)
    s9 = ik.IKSolver("puma_hand/f0", retries=8, seed=6)
    r9 = s9.solve(t9)
    assert r9.success.mean() >= 0.9
    _check_limits(s9, r9.q)


def test_straight_line_path_is_continuous(arm_solver):
    name = "three_arms/arm1"
    # a mid-workspace configuration, elbow bent, wrist off its singularity
    q_a = np.array([0.3, 0.8, -2.9, 0.4, 0.9, 0.2])
    p_a = robot.chain_fk(name, q_a[None])[0]
    p_b = p_a + np.array([0.12, -0.1, 0.08])
    line = p_a + np.linspace(0.0, 1.0, 41)[:, None] * (p_b - p_a)
    # the whole segment lies well inside the workspace shell (0.23 .. 0.99 m)
    r = np.linalg.norm(line - robot.chain_points(name, q_a[None])[1][0], axis=1)
    assert 0.4 < r.min() and r.max() < 0.9
    res = arm_solver.solve_path(line, q_a, max_step=0.05)
    assert res.q.shape == (41, 6)
    assert res.success.all()
    err = np.linalg.norm(robot.chain_fk(name, res.q) - line, axis=1)
    assert err.max() < 1e-3
    steps = np.abs(np.diff(np.vstack([q_a, res.q]), axis=0)).max(axis=1)
    assert steps.max() < 0.05
    _check_limits(arm_solver, res.q)


def test_batched_paths_warm_start(arm_solver):
    name = "three_arms/arm1"
    q0 = np.array([[0.3, 0.8, -2.9, 0.4, 0.9, 0.2], [-0.4, 1.0, -2.9, -0.3, -0.8, 1.0]])
    p0 = robot.chain_fk(name, q0)
    d = np.array([[0.0, 0.1, -0.05], [-0.08, 0.0, 0.06]])
    lines = p0[None] + np.linspace(0, 1, 21)[:, None, None] * d[None]
    res = arm_solver.solve_path(lines, q0, max_step=0.05)
    assert res.q.shape == (21, 2, 6)
    assert res.success.all()
    err = np.linalg.norm(robot.chain_fk(name, res.q.reshape(-1, 6)) - lines.reshape(-1, 3), axis=1)
    assert err.max() < 1e-3
    steps = np.abs(np.diff(np.concatenate([q0[None], res.q]), axis=0)).max(axis=2)
    assert steps.max() < 0.05


def test_three_arms_joint_path_follows_agent_points():
    from jaxdex.robots import joint_paths as jp

    qa = np.array([[0.3, 0.8, -2.9, 0.4, 0.9, 0.2], [-0.4, 1.0, -2.9, -0.3, -0.8, 1.0],
                   [0.1, 0.9, -2.7, 0.2, 1.1, -0.5]])
    qs = jp.densify(np.stack([qa, qa + np.array([0.3, -0.2, 0.3, 0.2, -0.2, 0.1])]), 20)
    assert qs.shape == (21, 3, 6)
    np.testing.assert_allclose(qs[10], qa + 0.5 * np.array([0.3, -0.2, 0.3, 0.2, -0.2, 0.1]))
    chains = robot.AGENT_CHAINS["three_arms"]
    tg = np.stack([robot.chain_fk(c, qs[:, k]) for k, c in enumerate(chains)], axis=1)
    out = jp.arms_joint_path(chains, tg, max_step=0.05)  # start: IK nearest the nominal pose
    assert out.q.shape == (21, 3, 6) and out.success.all()
    for k, c in enumerate(chains):
        assert np.abs(robot.chain_fk(c, out.q[:, k]) - tg[:, k]).max() < 1e-3
    assert out.step[1:].max() < 0.05


def test_puma_hand_joint_path_fingertips():
    from jaxdex.robots import joint_paths as jp

    m = robot.load_model("puma_hand")
    q1 = np.array([0.2, 0.9, -2.8, 0.3, 0.8, 0.1, 0.1, 0.9, 0.9, -0.1, 0.8, 0.8, 0.0, 1.0, 0.7])
    Q = jp.densify(np.stack([q1, q1 + 0.15]), 15)
    sites = ("puma_flange", "hand_f0_tip", "hand_f1_tip", "hand_f2_tip")
    T, _ = robot.mujoco_site_poses(m, Q, sites)
    quat = np.zeros((len(Q), 4))
    for i in range(len(Q)):
        mujoco.mju_mat2Quat(quat[i], T[i, 0, :3, :3].ravel())
    out = jp.puma_hand_joint_path(T[:, 0, :3, 3], quat, T[:, 1:, :3, 3], max_step=0.05)
    assert out.q.shape == (16, 1, 15) and out.success.all()
    T2, _ = robot.mujoco_site_poses(m, out.q[:, 0], sites[1:])
    assert np.abs(T2[..., :3, 3] - T[:, 1:, :3, 3]).max() < 1e-3
    assert out.step[1:].max() < 0.05


def test_every_arm_reaches_the_table_workspace():
    # a 27-point grid over the table centre, from 5 to 25 cm above the table top (0.45 m)
    g = np.stack(np.meshgrid([-0.15, 0, 0.15], [-0.15, 0, 0.15], [0.5, 0.6, 0.7]), -1)
    g = g.reshape(-1, 3)
    for c in robot.AGENT_CHAINS["three_arms"]:
        res = ik.IKSolver(c, retries=8, seed=3).solve(g, q0=np.array(robot.PUMA_NOMINAL))
        assert res.success.all()
        assert np.abs(robot.chain_fk(c, res.q) - g).max() < 1e-3


def test_independent_ik_jumps_between_branches_paths_do_not(arm_solver):
    # the PUMA has up to 8 IK branches per point (and a free wrist roll near q5 = 0):
    # solving the points of a line independently jumps between them, which the joint
    # step check (<= 0.1 rad between samples, outputs.MAX_STEP) must see; warm-started
    # paths stay on the start branch
    name = "three_arms/arm1"
    q_a = np.array([0.3, 0.8, -2.9, 0.4, 0.9, 0.2])
    p_a = robot.chain_fk(name, q_a[None])[0]
    line = p_a + np.linspace(0.0, 1.0, 21)[:, None] * np.array([0.12, -0.1, 0.08])
    indep = arm_solver.solve(line)
    assert indep.success.all()
    jumps = np.abs(np.diff(indep.q, axis=0)).max(axis=1)
    assert jumps.max() > 1.0
    path = arm_solver.solve_path(line, q_a, max_step=0.1)
    assert path.success.all()
    assert np.abs(np.diff(np.vstack([q_a, path.q]), axis=0)).max() < 0.1


def test_arm_tool_axes_follow_the_contact_normals_and_links_stay_off_the_box():
    """IK of the committed Fig. 3 plan: tool axes (MuJoCo FK) along the planned contact
    normals, balls on the planned centres, and no link inside the box (audit)."""
    import json
    from pathlib import Path

    from jaxdex.robots import audit, outputs
    from jaxdex.scene import load_scene

    root = Path(__file__).resolve().parents[1]
    plan = json.loads((root / "paper_figs/data/three_arms_box_plan.json").read_text())
    scene = load_scene(root / "configs/scenes/three_arms_box.toml")
    rj = outputs.robot_joints(scene, plan, per_segment=2)
    assert rj.report["orient"] == "normal" and rj.report["ok"]
    m = robot.load_model("three_arms")
    q = np.concatenate([rj.q[f"arm{k}"] for k in range(3)], axis=1)[rj.phase_index]
    T, _ = robot.mujoco_site_poses(m, q, tuple(f"arm{k}_tip" for k in range(3)))
    normal = np.array([[a["normal"] for a in ph["agents"]] for ph in plan["phases"]])
    centre = np.array([[a["fingertip_center"] for a in ph["agents"]] for ph in plan["phases"]])
    assert np.einsum("jki,jki->jk", T[..., :3, 2], normal).min() > 1 - 1e-5
    assert np.abs(T[..., :3, 3] - centre).max() < 1e-3
    lam = np.arange(len(plan["phases"]), dtype=float)
    pos, quat = audit.object_poses(plan, lam)
    joints = tuple(f"arm{k}_q{i}" for k in range(3) for i in range(1, 7))
    cl = audit.clearance("three_arms", joints, q, pos, quat, "box", plan["object"]["half_extents"])
    assert cl.distance.min() > 0.0
