"""``jaxdex check DIR``: JSON verdict on stdout, exit 0 pass / 1 fail / 2 user error."""

import json

import pytest

from jaxdex.cli import main
from jaxdex.mjcheck import demo_run, perturb_run


@pytest.fixture(scope="module")
def run_dirs(tmp_path_factory):
    root = tmp_path_factory.mktemp("check")
    box = demo_run(root / "box", shape="box", lift=0.01, turn_deg=10.0, phases=2)
    return {"box": box, "no_friction": perturb_run(box, root / "nf", "no_friction")}


def _run(capsys, *argv):
    rc = main(["check", *map(str, argv)])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_pass_exit_0_json(run_dirs, capsys):
    rc, out, err = _run(capsys, run_dirs["box"], "--backend", "mujoco", "--randomise", "2")
    v = json.loads(out)
    assert rc == 0 and v["pass"] is True and v["backend"] == "mujoco"
    assert {"worst_pos_error", "worst_ang_error_deg", "worlds"} <= set(v)
    assert len(v["worlds"]) == 3


def test_fail_exit_1(run_dirs, capsys):
    rc, out, _ = _run(capsys, run_dirs["no_friction"], "--backend", "mujoco", "--randomise",
                      "0", "--brief")
    v = json.loads(out)
    assert rc == 1 and v["pass"] is False and "worlds" not in v


def test_tolerance_options(run_dirs, capsys):
    rc, out, _ = _run(capsys, run_dirs["box"], "--backend", "mujoco", "--randomise", "0",
                      "--pos-tol", "1e-5", "--ang-tol", "0.001")
    v = json.loads(out)
    assert rc == 1 and v["pos_tol"] == 1e-5 and v["ang_tol_deg"] == 0.001


def test_user_errors_exit_2(run_dirs, tmp_path, capsys):
    rc, out, err = _run(capsys, tmp_path / "missing")
    assert rc == 2 and out == "" and len(err.strip().splitlines()) == 1
    (tmp_path / "scene.toml").write_text((run_dirs["box"] / "scene.toml").read_text())
    (tmp_path / "plan.json").write_text("{not json")
    (tmp_path / "trajectory.csv").write_text((run_dirs["box"] / "trajectory.csv").read_text())
    rc, out, err = _run(capsys, tmp_path, "--backend", "mujoco")
    assert rc == 2 and len(err.strip().splitlines()) == 1
    rc, out, err = _run(capsys, run_dirs["box"], "--backend", "mujoco", "--patch", "-0.001")
    assert rc == 2 and out == "" and "patch" in err and len(err.strip().splitlines()) == 1
    with pytest.raises(SystemExit) as exc:
        main(["check", str(tmp_path), "--backend", "gpu"])
    assert exc.value.code == 2
    with pytest.raises(SystemExit) as exc:
        main(["check", str(tmp_path), "--pos-tol", "-1"])
    assert exc.value.code == 2


@pytest.mark.slow
def test_mjx_backend(run_dirs, capsys):
    rc, out, _ = _run(capsys, run_dirs["box"], "--randomise", "1")
    v = json.loads(out)
    assert rc == 0 and v["pass"] is True and v["backend"] == "mjx"
