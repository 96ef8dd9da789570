"""jaxdex.timing: plans on one MSRS lambda, trajectory.csv (references: closed-form
jerk-limited optimum, scipy slerp, finite differences of the written samples)."""

import copy
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from jaxdex.errors import UserError
from jaxdex.timing import (
    DEFAULT_LIMITS,
    quat_angle,
    quat_rotate,
    read_trajectory_csv,
    slerp,
    time_plan,
    trajectory_header,
    trajectory_table,
    write_trajectory_csv,
)


def _qz(deg):
    return [math.cos(math.radians(deg) / 2), 0.0, 0.0, math.sin(math.radians(deg) / 2)]


def _plan(positions, quats, centres, null=None):
    """Minimal plan.json dict: P phases, k agents (centres (P, k, 3))."""
    phases = []
    for j, (p, q) in enumerate(zip(positions, quats, strict=True)):
        agents = []
        for i, c in enumerate(centres[j]):
            cc = None if null == (j, i) else list(map(float, c))
            agents.append({"name": f"a{i}", "mode": "0", "in_contact": cc is not None,
                           "radius": 0.01, "mu": 0.8, "contact_point": cc, "normal": cc,
                           "fingertip_center": cc, "force": cc})
        phases.append({"t": 0.25 * j, "object_pose": {"position": list(map(float, p)),
                                                       "quaternion": list(q)},
                       "agents": agents, "obstacle_contacts": []})
    return {"object": {"shape": "box", "half_extents": [0.03, 0.03, 0.03], "mass": 0.1},
            "phases": phases}


@pytest.fixture(scope="module")
def rot_plan():
    """Object lifts and turns about z; two agents carried; a repeated (still) phase."""
    P = 5
    pos = [[0.0, 0.0, 0.1 + 0.005 * min(j, 3)] for j in range(P)]
    ang = [0.0, 10.0, 20.0, 30.0, 30.0]
    quats = [_qz(a) for a in ang]
    base = np.array([[0.04, 0.0, 0.0], [-0.04, 0.0, 0.0]])
    cen = np.array([Rotation.from_quat(np.roll(q, -1)).apply(base) + p
                    for p, q in zip(pos, quats, strict=True)])
    return _plan(pos, quats, cen)


def test_passes_through_every_phase(rot_plan):
    tp = time_plan(rot_plan)
    s = tp.sample(tp.phase_times)
    for j, ph in enumerate(rot_plan["phases"]):
        np.testing.assert_allclose(s["position"][j], ph["object_pose"]["position"], atol=1e-9)
        assert quat_angle(s["quaternion"][j], ph["object_pose"]["quaternion"]) < 1e-7
        for i, a in enumerate(ph["agents"]):
            np.testing.assert_allclose(s["centres"][j, i], a["fingertip_center"], atol=1e-9)
    assert np.all(np.diff(tp.phase_times) >= 0)
    assert tp.phase_times[-1] == tp.phase_times[-2]  # repeated phase: no time
    np.testing.assert_allclose(s["phase"][:-1], np.arange(4), atol=1e-9)


def test_limits_and_synchronised(rot_plan, tmp_path):
    lim = DEFAULT_LIMITS
    write_trajectory_csv(tmp_path / "trajectory.csv", rot_plan, dt=0.001)
    tr = read_trajectory_csv(tmp_path / "trajectory.csv")
    t = tr["t"]
    assert tr["names"] == ["a0", "a1"]
    cols = np.concatenate([tr["centres"].reshape(len(t), -1), tr["position"]], axis=1)
    grid = np.arange(0, t[-1], 0.001)
    x = np.stack([np.interp(grid, t, c) for c in cols.T], axis=1)
    v = np.diff(x, axis=0) / 0.001
    a = np.diff(v, axis=0) / 0.001
    assert np.abs(v).max() <= lim.vmax * 1.01
    assert np.abs(a).max() <= lim.amax * 1.05
    # object angular speed <= vmax / L (rotation column is L * angle)
    ang = np.unwrap(2 * np.arctan2(tr["quaternion"][:, 3], tr["quaternion"][:, 0]))
    L = math.sqrt(3) * 0.03
    w = np.diff(np.interp(grid, t, ang)) / 0.001
    assert np.abs(w).max() <= lim.vmax / L * 1.01
    # synchronised: agents (in the object frame: carried tips stay put on the body) and
    # object cover the same fraction of each segment at once
    tp = time_plan(rot_plan)
    for j in range(3):
        tm = np.linspace(tp.phase_times[j], tp.phase_times[j + 1], 7)[1:-1]
        s = tp.sample(tm)
        p0 = np.array(rot_plan["phases"][j]["object_pose"]["position"])
        p1 = np.array(rot_plan["phases"][j + 1]["object_pose"]["position"])
        frac_obj = (s["position"][:, 2] - p0[2]) / (p1[2] - p0[2])
        inv = s["quaternion"] * [1.0, -1.0, -1.0, -1.0]
        for i in range(2):
            body = quat_rotate(inv, s["centres"][:, i] - s["position"])
            np.testing.assert_allclose(body, np.tile([[0.04, 0.0, 0.0], [-0.04, 0.0, 0.0]][i],
                                                     (len(tm), 1)), atol=1e-12)
        frac_rot = quat_angle(s["quaternion"], _qz(10.0 * j)) / math.radians(10.0)
        np.testing.assert_allclose(frac_rot, frac_obj, atol=1e-7)


def _rolled_sphere_plan(deg_per_phase=15.0, phases=5):
    """sphere_3f_roll-like plan: a 3.5 cm sphere turns about x in place; three 1 cm tips
    roll on it (their world centres walk along the offset sphere, R + r = 4.5 cm)."""
    R, r = 0.035, 0.01
    p = np.array([0.0, 0.0, 0.1])
    quats, cen = [], []
    for j in range(phases):
        a = math.radians(deg_per_phase * j)
        quats.append([math.cos(a / 2), math.sin(a / 2), 0.0, 0.0])
        dirs = [[math.cos(b), math.sin(b) * math.cos(0.5 * a), -math.sin(b) * math.sin(0.5 * a)]
                for b in np.radians([90.0, 210.0, 330.0])]
        cen.append(p + (R + r) * np.array(dirs))
    plan = _plan([p] * phases, quats, np.array(cen))
    plan["object"] = {"shape": "sphere", "radius": R, "mass": 0.1}
    return plan, p, R + r


def test_rolling_tips_stay_on_the_offset_surface():
    """Between phases a tip in contact moves in the object frame on the offset surface
    (a straight world line between its phase centres cuts up to 0.1 mm into the sphere);
    planned centres are still hit exactly; a tip out of contact moves on a line."""
    plan, p, Rr = _rolled_sphere_plan()
    plan["phases"][2]["agents"][2]["in_contact"] = False
    tp = time_plan(plan)
    t = np.linspace(tp.phase_times[0], tp.phase_times[-1], 401)
    s = tp.sample(t)
    d = np.linalg.norm(s["centres"] - p, axis=2)
    np.testing.assert_allclose(d[:, :2], Rr, atol=1e-6)
    seg = (s["phase"] > 1.0) & (s["phase"] < 3.0)  # agent 2 off contact at phase 2
    np.testing.assert_allclose(d[~seg, 2], Rr, atol=1e-6)
    assert d[seg, 2].min() < Rr - 1e-5  # chord: inside the offset sphere
    hit = tp.sample(tp.phase_times)["centres"]
    for j, ph in enumerate(plan["phases"]):
        for i, a in enumerate(ph["agents"]):
            np.testing.assert_allclose(hit[j, i], a["fingertip_center"], atol=1e-12)


def test_straight_segment_near_jerk_limited_optimum():
    """Pure translation by D: every column moves D, so the rest-to-rest optimum is the
    1-D jerk-limited time D/v + v/a + a/j (v >= a^2/j, long segment); MSRS >= optimum."""
    D = 0.1
    pos = [[0.0, 0.0, 0.1], [D, 0.0, 0.1]]
    cen = np.array([[[0.04, 0.0, 0.1]], [[0.04 + D, 0.0, 0.1]]])
    tp = time_plan(_plan(pos, [_qz(0)] * 2, cen), limits={"lead": 0.0, "hold": 0.0})
    lim = DEFAULT_LIMITS
    assert lim.vmax >= lim.amax**2 / lim.jmax - 1e-12
    opt = D / lim.vmax + lim.vmax / lim.amax + lim.amax / lim.jmax
    assert opt * (1 - 1e-6) <= tp.duration <= opt * 1.03
    assert tp.duration == pytest.approx(tp.motion_time)


def test_slerp_matches_scipy():
    rng = np.random.default_rng(0)
    a = Rotation.random(5, random_state=1)
    b = Rotation.random(5, random_state=2)
    s = rng.uniform(0, 1, 5)
    qa, qb = np.roll(a.as_quat(), 1, axis=1), np.roll(b.as_quat(), 1, axis=1)
    ours = slerp(qa, qb, s)
    for i in range(5):
        ref = Slerp([0, 1], Rotation.concatenate([a[i], b[i]]))(s[i])
        assert quat_angle(ours[i], np.roll(ref.as_quat(), 1)) < 1e-9


def test_csv_header_rows_and_null_centres(rot_plan, tmp_path):
    plan = copy.deepcopy(rot_plan)
    plan["phases"][2]["agents"][1]["fingertip_center"] = None
    tp = time_plan(plan)
    header, rows = trajectory_table(tp, dt=0.01)
    assert header == ["t", "a0_x", "a0_y", "a0_z", "a1_x", "a1_y", "a1_z", "object_x",
                      "object_y", "object_z", "object_qw", "object_qx", "object_qy",
                      "object_qz", "phase"]
    assert header == trajectory_header(["a0", "a1"])
    assert rows[0, 0] == 0.0 and rows[-1, 0] == pytest.approx(tp.duration)
    for tj in tp.phase_times:
        assert np.min(np.abs(rows[:, 0] - tj)) < 1e-12
    # the null centre keeps agent 1 where it was in phase 1
    s = tp.sample(tp.phase_times[2:3])
    np.testing.assert_allclose(s["centres"][0, 1],
                               plan["phases"][1]["agents"][1]["fingertip_center"], atol=1e-9)


def test_still_plan_and_errors(tmp_path):
    cen = np.array([[[0.04, 0.0, 0.1]]] * 3)
    tp = time_plan(_plan([[0, 0, 0.1]] * 3, [_qz(0)] * 3, cen))
    assert tp.motion_time == 0.0 and tp.duration == pytest.approx(0.4)
    with pytest.raises(UserError):
        read_trajectory_csv(tmp_path / "missing.csv")
    (tmp_path / "bad.csv").write_text("t,x\n0,1\n")
    with pytest.raises(UserError, match="header"):
        read_trajectory_csv(tmp_path / "bad.csv")
    with pytest.raises(UserError):
        time_plan({"phases": []})
    with pytest.raises(UserError):
        time_plan(_plan([[0, 0, 0.1]] * 2, [_qz(0)] * 2, cen[:2]), limits={"vmax": -1.0})


def test_static_load_changes_dwell(rot_plan):
    """A repeated configuration with a new load (force or in_contact) lasts ``dwell``; the
    phase column ramps over it, nothing moves; a repeat with the same load takes no time."""
    plan = copy.deepcopy(rot_plan)
    last = plan["phases"][-1]
    plan["phases"].append(copy.deepcopy(last))  # phase 5: same pose, tip 0 pushes harder
    plan["phases"][-1]["agents"][0]["force"] = [2 * v for v in last["agents"][0]["force"]]
    plan["phases"].append(copy.deepcopy(plan["phases"][-1]))  # phase 6: tip 1 releases
    plan["phases"][-1]["agents"][1]["in_contact"] = False
    base = time_plan(rot_plan)
    tp = time_plan(plan, limits={"dwell": 0.4})
    assert list(tp.dwell_phase) == [5, 6]
    assert tp.motion_time == pytest.approx(base.motion_time)
    assert tp.duration == pytest.approx(base.duration + 0.8)
    np.testing.assert_allclose(tp.phase_times[:5], base.phase_times, atol=1e-12)
    np.testing.assert_allclose(np.diff(tp.phase_times[4:]), [0.4, 0.4], atol=1e-12)
    t = tp.phase_times[4] + np.array([0.1, 0.2, 0.6])
    s = tp.sample(t)
    np.testing.assert_allclose(s["phase"], [4.25, 4.5, 5.5], atol=1e-9)
    end = tp.sample(tp.phase_times[4:5])
    np.testing.assert_allclose(s["centres"], np.repeat(end["centres"], 3, axis=0), atol=1e-12)
    np.testing.assert_allclose(s["position"], np.repeat(end["position"], 3, axis=0), atol=1e-12)
    assert time_plan(plan, limits={"dwell": 0.0}).duration == pytest.approx(base.duration)
