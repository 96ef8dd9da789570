"""Scene TOML loading and validation (jaxdex/scene.py)."""

from __future__ import annotations

import copy
import dataclasses
import math
import subprocess
import sys
import tomllib
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from jaxdex.errors import UserError
from jaxdex.scene import Scene, load_scene, parse_scene, quat_to_matrix, scene_to_toml

ROOT = Path(__file__).resolve().parents[1]
SCENES = sorted((ROOT / "configs" / "scenes").glob("*.toml"))

BASE_3D = """
name = "base"
gravity = [0.0, 0.0, -9.81]

[object]
shape = "box"
half_extents = [0.03, 0.03, 0.03]
mass = 0.15

[[agents]]
name = "a"
radius = 0.01
mu = 0.8
f_min = 0.1
contact = [0.03, 0.0, 0.0]
workspace = { shape = "sphere", center = [0.04, 0.0, 0.1], radius = 0.02 }

[[agents]]
name = "b"
radius = 0.01
mu = 0.8
contact = [-0.03, 0.0, 0.0]

[[agents]]
name = "c"
radius = 0.01
mu = 0.8
contact = [0.0, -0.03, 0.0]

[[obstacles]]
name = "table"
shape = "plane"
mu = 0.5
point = [0.0, 0.0, 0.0]
normal = [0.0, 0.0, 1.0]

[[obstacles]]
name = "wall"
shape = "box"
mu = 0.5
position = [0.0, 0.2, 0.1]
half_extents = [0.1, 0.01, 0.1]

[task]
kind = "object_manipulation"
start = { position = [0.0, 0.0, 0.1], quaternion = [1.0, 0.0, 0.0, 0.0] }
goal = { position = [0.0, 0.0, 0.1], quaternion = [0.0, 0.0, 0.0, 1.0] }
"""

BASE_2D = """
[object]
shape = "rectangle"
half_extents = [0.04, 0.025]
corner_radius = 0.005
mass = 0.1

[[agents]]
radius = 0.01
mu = 0.8
contact = [-0.04, 0.0]

[[agents]]
radius = 0.01
mu = 0.8
contact = [0.04, 0.0]

[task]
start = { position = [0.0, 0.1], angle = 0.0 }
goal = { position = [0.0, 0.1], angle = 1.0 }
"""


def base(dim: int = 3) -> dict:
    return tomllib.loads(BASE_3D if dim == 3 else BASE_2D)


def _set(path: str, value):
    """Mutation setting d[path] (dotted, with [i] for list items; value DEL deletes)."""

    def apply(d):
        parts = path.replace("]", "").replace("[", ".").split(".")
        cur = d
        for p in parts[:-1]:
            cur = cur[int(p)] if isinstance(cur, list) else cur[p]
        last = parts[-1]
        if isinstance(cur, list):
            cur[int(last)] = value
        elif value is DEL:
            del cur[last]
        else:
            cur[last] = value
        return d

    return apply


DEL = object()


def _both(*fs):
    def apply(d):
        for f in fs:
            d = f(d)
        return d

    return apply


# (id, dim, mutation, key the message must name)
BAD = [
    ("missing_mass", 3, _set("object.mass", DEL), "object.mass"),
    ("missing_task", 3, _set("task", DEL), "task"),
    ("missing_contact", 3, _set("agents[1].contact", DEL), "agents[1].contact"),
    ("unknown_top_key", 3, _set("gravty", [0, 0, -9.8]), "gravty"),
    ("unknown_object_key", 3, _set("object.radius", 0.03), "object.radius"),
    ("unknown_agent_key", 3, _set("agents[1].muu", 0.5), "agents[1].muu"),
    ("unknown_workspace_key", 3, _set("agents[0].workspace.centre", [0, 0, 0]),
     "agents[0].workspace.centre"),
    ("unknown_pose_key", 3, _set("task.start.orientation", [1, 0, 0, 0]),
     "task.start.orientation"),
    ("unknown_planner_key", 3, _set("planner", {"Kx": 1.0}), "planner.Kx"),
    ("plane_with_box_key", 3, _set("obstacles[0].half_extents", [1, 1, 1]),
     "obstacles[0].half_extents"),
    ("unknown_shape", 3, _set("object.shape", "cube"), "object.shape"),
    ("unknown_obstacle_shape", 3, _set("obstacles[0].shape", "sphere"), "obstacles[0].shape"),
    ("short_half_extents", 3, _set("object.half_extents", [0.03, 0.03]), "object.half_extents"),
    ("short_contact", 3, _set("agents[0].contact", [0.03, 0.0]), "agents[0].contact"),
    ("long_position_2d", 2, _set("task.start.position", [0.0, 0.1, 0.0]),
     "task.start.position"),
    ("negative_tip_radius", 3, _set("agents[0].radius", -0.01), "agents[0].radius"),
    ("zero_mass", 3, _set("object.mass", 0.0), "object.mass"),
    ("negative_half_extent", 3, _set("object.half_extents", [0.03, -0.03, 0.03]),
     "object.half_extents[1]"),
    ("negative_mu", 3, _set("agents[2].mu", -0.1), "agents[2].mu"),
    ("negative_f_min", 3, _set("agents[0].f_min", -1.0), "agents[0].f_min"),
    ("nan_gravity", 3, _set("gravity", [0.0, 0.0, math.nan]), "gravity[2]"),
    ("inf_mass", 3, _set("object.mass", math.inf), "object.mass"),
    ("string_radius", 3, _set("agents[0].radius", "1cm"), "agents[0].radius"),
    ("duplicate_agents", 3, _set("agents[1].name", "a"), "agents[1].name"),
    ("duplicate_obstacles", 3, _set("obstacles[1].name", "table"), "obstacles[1].name"),
    ("zero_agents", 3, _set("agents", []), "agents"),
    ("agents_not_list", 3, _set("agents", {"radius": 0.01}), "agents"),
    ("zero_quaternion", 3, _set("task.start.quaternion", [0.0, 0.0, 0.0, 0.0]),
     "task.start.quaternion"),
    ("non_unit_quaternion", 3, _set("task.goal.quaternion", [1.0, 1.0, 0.0, 0.0]),
     "task.goal.quaternion"),
    ("quaternion_in_2d", 2, _set("task.start.quaternion", [1.0, 0.0, 0.0, 0.0]),
     "task.start.quaternion"),
    ("start_in_table", 3, _set("task.start.position", [0.0, 0.0, 0.02]), "task.start.position"),
    ("start_in_box_obstacle", 3, _set("task.start.position", [0.0, 0.17, 0.1]),
     "task.start.position"),
    ("goal_in_table", 3, _set("task.goal.position", [0.0, 0.0, 0.0]), "task.goal.position"),
    ("contact_off_surface", 3, _set("agents[0].contact", [0.032, 0.0, 0.0]), "agents[0].contact"),
    ("contact_inside", 2, _set("agents[0].contact", [-0.02, 0.0]), "agents[0].contact"),
    ("goal_contacts_for_object_manipulation", 3,
     _set("task.goal_contacts", [[0.03, 0, 0], [-0.03, 0, 0], [0, -0.03, 0]]), "task.kind"),
    ("grasp_adjustment_without_goal_contacts", 3, _set("task.kind", "grasp_adjustment"),
     "task.kind"),
    ("dextrous_without_goal_contacts", 3, _set("task.kind", "dextrous_manipulation"),
     "task.kind"),
    ("unknown_task_kind", 3, _set("task.kind", "juggling"), "task.kind"),
    ("no_goal", 2, _set("task.goal", DEL), "task.goal"),
    ("goal_contacts_count", 3,
     _both(_set("task.kind", "dextrous_manipulation"),
           _set("task.goal_contacts", [[0.03, 0, 0], [-0.03, 0, 0]])), "task.goal_contacts"),
    ("goal_contact_off_surface", 3,
     _both(_set("task.kind", "dextrous_manipulation"),
           _set("task.goal_contacts", [[0.05, 0, 0], [-0.03, 0, 0], [0, -0.03, 0]])),
     "task.goal_contacts[0]"),
    ("workspace_misses_tip", 3, _set("agents[0].workspace.center", [0.0, 0.0, 0.1]),
     "agents[0].workspace"),
    ("workspace_box_too_small_2d", 2,
     _set("agents[0].workspace", {"shape": "box", "center": [-0.05, 0.1],
                                  "half_extents": [0.01, 0.0]}),
     "agents[0].workspace.half_extents[1]"),
    ("workspace_sphere_without_radius", 3,
     _set("agents[0].workspace", {"shape": "sphere", "center": [0.04, 0.0, 0.1]}),
     "agents[0].workspace.radius"),
    ("dim_mismatch", 3, _set("dim", 2), "dim"),
    ("zero_plane_normal", 3, _set("obstacles[0].normal", [0.0, 0.0, 0.0]), "obstacles[0].normal"),
    ("superquadric_exponent", 3,
     _both(_set("object.shape", "superquadric"), _set("object.half_extents", DEL),
           _set("object.semi_axes", [0.03, 0.03, 0.03]), _set("object.exponents", [3.0, 1.0])),
     "object.exponents[0]"),
    ("corner_radius_too_big", 2, _set("object.corner_radius", 0.03), "object.corner_radius"),
    ("phases_not_int", 3, _set("planner", {"phases": 2.5}), "planner.phases"),
    ("zero_chains", 3, _set("planner", {"chains": 0}), "planner.chains"),
    ("steps_not_int", 3, _set("planner", {"steps": "many"}), "planner.steps"),
    ("negative_weight", 3, _set("planner", {"Kf": -1.0}), "planner.Kf"),
    ("sliding_not_bool", 3, _set("planner", {"sliding": 1}), "planner.sliding"),
    ("zero_phase_time", 2, _set("planner", {"phase_time": 0.0}), "planner.phase_time"),
    ("tips_overlap", 2, _set("agents[1].contact", [-0.04, 0.004]), "agents[1].contact"),
    ("tip_in_obstacle", 3, _set("obstacles[1].position", [0.0, -0.05, 0.1]),
     "agents[2].contact"),
    ("com_outside", 3, _set("object.com", [0.0, 0.0, 0.05]), "object.com"),
]


@pytest.mark.parametrize("name,dim,mutate,key", BAD, ids=[b[0] for b in BAD])
def test_bad_scene_is_rejected(name, dim, mutate, key):
    data = mutate(base(dim))
    with pytest.raises(UserError) as exc:
        parse_scene(data, "bad.toml")
    msg = str(exc.value)
    assert "\n" not in msg
    assert msg.startswith("bad.toml: ")
    assert key in msg, msg
    assert "expected" in msg


def test_bases_are_valid():
    assert len(BAD) >= 25
    s3, s2 = parse_scene(base(3), "b3"), parse_scene(base(2), "b2")
    assert s3.dim == 3 and s2.dim == 2 and s2.task.kind == "object_manipulation"


@pytest.mark.parametrize("dim", [3, 2])
def test_sliding_off_removes_the_sliding_symbols(dim):
    from jaxdex.problem import build_problem

    on = build_problem(parse_scene(base(dim), "on"))
    off = build_problem(parse_scene(_set("planner", {"sliding": False})(base(dim)), "off"))
    assert off.static.symbols == tuple(x for x in on.static.symbols if "v" not in x)
    assert off.static.symbols[0] == "0" and off.static.n_symbols == (5 if dim == 3 else 3)
    assert np.asarray(on.arrays.sliding).sum() == (4 if dim == 3 else 2)
    assert not np.asarray(off.arrays.sliding).any()
    keep = [on.static.symbols.index(x) for x in off.static.symbols]
    np.testing.assert_array_equal(off.arrays.twists, np.asarray(on.arrays.twists)[keep])


def test_file_errors(tmp_path):
    bad = tmp_path / "syntax.toml"
    bad.write_text('name = "x"\n\n[object\nshape = "box"\n')
    with pytest.raises(UserError) as exc:
        load_scene(bad)
    msg = str(exc.value)
    assert "\n" not in msg and str(bad) in msg and "line 3" in msg
    missing = tmp_path / "nope.toml"
    with pytest.raises(UserError, match="nope.toml: file not found"):
        load_scene(missing)
    with pytest.raises(UserError, match="directory"):
        load_scene(tmp_path)
    good = tmp_path / "mine.toml"
    good.write_text(BASE_3D.replace('name = "base"\n', "").replace("mu = 0.5", "mu = -0.5", 1))
    with pytest.raises(UserError, match=r"mine.toml: obstacles\[0\].mu = -0.5: expected"):
        load_scene(good)


def test_cli_one_line_exit_2(tmp_path, monkeypatch, capsys):
    """A scene UserError inside a subcommand: one line on stderr, exit status 2."""
    from jaxdex import cli

    bad = tmp_path / "s.toml"
    bad.write_text("[object]\nshape = 'cube'\n")

    class Parser:
        def parse_args(self, argv):
            return SimpleNamespace(command="scene", func=lambda args: load_scene(bad))

    monkeypatch.setattr(cli, "build_parser", Parser)
    assert cli.main([]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(bad) in err and "agents is missing" in err


# ------------------------------------------------------------------ good scenes


def _good(shape: str, size: dict, dim: int, far: float) -> dict:
    """Two agents on the +-x extremes (at distance ``far``) of any shape."""
    z = [] if dim == 2 else [0.0]
    d = {
        "name": f"good_{shape}",
        "object": {"shape": shape, "mass": 0.2, **size},
        "agents": [
            {"name": "p", "radius": 0.01, "mu": 0.7, "f_min": 0.05, "contact": [far, 0.0] + z},
            {"name": "q", "radius": 0.012, "mu": 0.6, "contact": [-far, 0.0] + z,
             "workspace": {"shape": "box", "center": [-far - 0.012, 0.2] + z,
                           "half_extents": [0.05, 0.05] + ([0.05] if dim == 3 else [])}},
        ],
        "obstacles": [{"name": "floor", "shape": "plane", "mu": 0.4,
                       "point": [0.0, 0.0] + z, "normal": [0.0, 1.0] + z}],
        "task": {"kind": "dextrous_manipulation",
                 "goal_contacts": [[0.0, far if shape in ("sphere", "disk") else 0.0] + z,
                                   [-far, 0.0] + z]},
        "planner": {"phases": 8, "v_max": 0.01, "Kg": 0.5, "chains": 64},
    }
    if shape not in ("sphere", "disk"):
        d["task"]["goal_contacts"][0] = [far, 0.0] + z
    if dim == 3:
        d["gravity"] = [0.0, -9.81, 0.0]
        d["external_wrench"] = [0.1, 0.0, 0.0, 0.0, 0.0, 0.01]
        d["task"]["start"] = {"position": [0.0, 0.2, 0.0],
                              "quaternion": [0.9998, 0.0, 0.02, 0.0]}  # normalised
        d["task"]["goal"] = {"position": [0.01, 0.2, 0.0], "quaternion": [0.0, 1.0, 0.0, 0.0]}
        d["obstacles"].append({"name": "block", "shape": "box", "mu": 0.3,
                               "position": [0.5, 0.5, 0.5], "half_extents": [0.1, 0.1, 0.1],
                               "quaternion": [0.5, 0.5, 0.5, 0.5]})
    else:
        d["external_wrench"] = [0.1, 0.0, 0.01]
        d["task"]["start"] = {"position": [0.0, 0.2], "angle": 0.0}
        d["task"]["goal"] = {"position": [0.01, 0.2], "angle": -2.0}
        d["obstacles"].append({"name": "block", "shape": "box", "mu": 0.3,
                               "position": [0.5, 0.5], "half_extents": [0.1, 0.1],
                               "angle": 0.3})
    return d


GOOD = [
    ("sphere", {"radius": 0.03}, 3, 0.03),
    ("box", {"half_extents": [0.03, 0.02, 0.01]}, 3, 0.03),
    ("cylinder", {"radius": 0.02, "half_length": 0.05}, 3, 0.02),
    ("ellipsoid", {"semi_axes": [0.04, 0.03, 0.02]}, 3, 0.04),
    ("superquadric", {"semi_axes": [0.03, 0.02, 0.02], "exponents": [0.5, 0.8]}, 3, 0.03),
    ("disk", {"radius": 0.04}, 2, 0.04),
    ("ellipse", {"semi_axes": [0.05, 0.03]}, 2, 0.05),
    ("rectangle", {"half_extents": [0.04, 0.02]}, 2, 0.04),
    ("rectangle", {"half_extents": [0.04, 0.02], "corner_radius": 0.01}, 2, 0.04),
]


def _assert_same(a, b, path="scene"):
    if dataclasses.is_dataclass(a):
        assert type(a) is type(b), path
        for f in dataclasses.fields(a):
            if f.name not in ("source", "path"):
                _assert_same(getattr(a, f.name), getattr(b, f.name), f"{path}.{f.name}")
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            _assert_same(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, tuple):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_same(x, y, f"{path}[{i}]")
    elif isinstance(a, np.ndarray):
        assert a.shape == b.shape, path
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-15, err_msg=path)
    else:
        assert a == b, path


@pytest.mark.parametrize("shape,size,dim,far", GOOD, ids=[f"{g[0]}{i}" for i, g in
                                                          enumerate(GOOD)])
def test_good_scene_round_trip(shape, size, dim, far):
    data = _good(shape, size, dim, far)
    raw = copy.deepcopy(data)
    s = parse_scene(data, "good.toml")
    assert data == raw  # input untouched
    assert s.source == raw
    assert s.dim == dim and s.object.shape == shape and len(s.agents) == 2
    assert s.task.kind == "dextrous_manipulation"
    for name in ("gravity", "external_wrench"):
        arr = getattr(s, name)
        assert arr.dtype == np.float64 and not arr.flags.writeable
    for a in s.agents:
        assert a.contact.shape == (3,)
    assert s.agents[0].f_min == 0.05 and s.agents[1].f_min == 0.0
    assert s.planner.phases == 8 and s.planner.substeps == 8 and s.planner.Kg == 0.5
    assert s.planner.chains == 64 and s.planner.steps == 1000
    q = s.task.start.quaternion
    if dim == 3:
        np.testing.assert_allclose(q, np.array([0.9998, 0, 0.02, 0]) / np.hypot(0.9998, 0.02))
        np.testing.assert_array_equal(s.external_wrench, [0.1, 0, 0, 0, 0, 0.01])
    else:
        np.testing.assert_array_equal(s.gravity, [0.0, -9.81, 0.0])
        np.testing.assert_array_equal(s.external_wrench, [0.1, 0, 0, 0, 0, 0.01])
        ref = Rotation.from_euler("z", -2.0).as_quat()  # scipy: [x, y, z, w]
        g = s.task.goal.quaternion
        np.testing.assert_allclose(np.abs(g @ np.roll(ref, 1)), 1.0, atol=1e-12)
        assert np.all(s.task.goal.position == [0.01, 0.2, 0.0])
    # fingertip centre: contact + radius * outward normal (+x here), at the start pose
    R = Rotation.from_quat(np.roll(q, -1)).as_matrix()
    want = s.task.start.position + R @ (np.array([far, 0, 0]) + 0.01 * np.array([1.0, 0, 0]))
    np.testing.assert_allclose(s.tip_center(0), want, atol=1e-12)
    # round trip through the canonical writer
    text = scene_to_toml(s)
    s2 = parse_scene(tomllib.loads(text), "rt.toml")
    _assert_same(s, s2)


def test_quat_to_matrix_matches_scipy():
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        ref = Rotation.from_quat(np.roll(q, -1)).as_matrix()
        np.testing.assert_allclose(quat_to_matrix(q), ref, atol=1e-12)


def test_import_is_light():
    code = ("import sys, jaxdex; s = jaxdex.load_scene(sys.argv[1]); "
            "assert 'jax' not in sys.modules, 'jax imported'; print(s.name)")
    out = subprocess.run([sys.executable, "-c", code, str(SCENES[0])], capture_output=True,
                         text=True, check=True)
    assert out.stdout.strip() == SCENES[0].stem


# ------------------------------------------------------------- shipped scenes


@pytest.mark.parametrize("path", SCENES, ids=[p.stem for p in SCENES])
def test_config_scene_loads(path):
    s = load_scene(path)
    assert isinstance(s, Scene) and s.name == path.stem and s.path == str(path)
    assert 0.05 <= s.object.mass <= 0.3
    assert s.task.goal is not None
    for a in s.agents:
        assert 0.5 <= a.mu <= 1.0 and 0.05 <= a.f_min <= 0.5 and 0.005 <= a.radius <= 0.015
    assert np.linalg.norm(s.gravity) == pytest.approx(9.81)
    assert s.gravity[2 if s.dim == 3 else 1] == pytest.approx(-9.81)


def _rel_rotation(s: Scene) -> Rotation:
    r0 = Rotation.from_quat(np.roll(s.task.start.quaternion, -1))
    r1 = Rotation.from_quat(np.roll(s.task.goal.quaternion, -1))
    return r1 * r0.inv()


def test_required_scenes_exist_with_their_tasks():
    names = {p.stem for p in SCENES}
    assert {"planar_disk_2f", "planar_box_3f", "box_3f_rotate", "sphere_3f_roll"} <= names
    d = load_scene(ROOT / "configs/scenes/planar_disk_2f.toml")
    assert d.dim == 2 and d.object.shape == "disk" and len(d.agents) == 2
    assert _rel_rotation(d).magnitude() == pytest.approx(np.pi)
    b = load_scene(ROOT / "configs/scenes/planar_box_3f.toml")
    assert b.dim == 2 and b.object.shape == "rectangle" and len(b.agents) == 3
    assert all(a.workspace is not None for a in b.agents)
    assert _rel_rotation(b).magnitude() == pytest.approx(np.pi / 2)
    sp = load_scene(ROOT / "configs/scenes/sphere_3f_roll.toml")
    rv = _rel_rotation(sp).as_rotvec()
    assert sp.object.shape == "sphere" and len(sp.agents) == 3
    assert np.radians(60) <= np.linalg.norm(rv) <= np.radians(90) and abs(rv[2]) < 1e-12


def test_box_3f_rotate_needs_rolling_or_sliding():
    s = load_scene(ROOT / "configs/scenes/box_3f_rotate.toml")
    assert s.object.shape == "box" and len(s.agents) == 3 and s.planner.phases == 16
    h = s.object.size["half_extents"]
    assert np.allclose(h, h[0]) and 0.025 <= h[0] <= 0.035
    rv = _rel_rotation(s).as_rotvec()
    angle = np.linalg.norm(rv)
    assert np.radians(45) <= angle <= np.radians(60)
    assert np.allclose(rv[:2], 0.0)  # about the vertical
    p = s.task.start.position
    np.testing.assert_allclose(s.task.goal.position, p)

    def centre(i, theta, contact):
        a = s.agents[i]
        n = np.zeros(3)
        ax = int(np.argmax(np.abs(contact) - h))
        n[ax] = np.sign(contact[ax])
        return p + Rotation.from_rotvec([0, 0, theta]).apply(contact + a.radius * n)

    # carried along with fixed contacts, some fingertip leaves its workspace
    assert any(not a.workspace.contains(centre(i, angle, a.contact))
               for i, a in enumerate(s.agents))
    # for every intermediate angle each fingertip has a contact on its own face, away
    # from the edges by its radius, whose centre is inside its workspace (no relocation)
    for theta in np.linspace(0.0, angle, 11):
        for i, a in enumerate(s.agents):
            ax = int(np.argmax(np.abs(a.contact) - h))
            others = [j for j in range(3) if j != ax]
            g = np.linspace(-1, 1, 41)
            ok = False
            for u in g:
                for v in g:
                    c = a.contact.copy()
                    c[others[0]] = u * (h[others[0]] - a.radius)
                    c[others[1]] = v * (h[others[1]] - a.radius)
                    ok = ok or a.workspace.contains(centre(i, theta, c))
            assert ok, (i, theta)
    # the fastest symbol covers the face distance needed within n phases
    reach = s.planner.phases * s.planner.phase_time
    need = 2 * h[0]
    assert reach * s.planner.v_max >= need
    assert reach * s.planner.w_max * s.agents[0].radius >= need
