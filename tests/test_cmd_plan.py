"""``jaxdex plan``: bad input -> one line + exit 2 with nothing touched; a run directory
with every output (planner replaced by a hand-made plan); Ctrl-C leaves a readable MCAP
file; and (slow) a real end-to-end run on a small scene."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from jaxdex import planjson, validate
from jaxdex.mcaplog import read_mcap
from jaxdex.timing import read_trajectory_csv

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "configs" / "scenes" / "planar_disk_2f.toml"
TESTS = Path(__file__).resolve().parent

FAKE = r"""
import dataclasses, sys, time, types
sys.path.insert(0, {tests!r})
from test_planjson import make_plan
import jaxdex
fake = types.ModuleType("jaxdex.local_plan")
fake.DEFAULT_STEPS, fake.DEFAULT_T0, fake.DEFAULT_T_END = 1000, 3.0, 0.01
HANG = {hang!r}

def plan(scene, *, chains, seed, steps, schedule, mode, chunk, callback):
    chunks = 10**6 if HANG else max(steps // chunk, 1)
    for c in range(chunks):
        callback(dict(chunk=c, step=min((c + 1) * chunk, steps), n_steps=steps,
                      best=10.0 / (c + 1), q10=11.0, q50=12.0, q90=13.0, acceptance=0.5,
                      temperature=1.0 / (c + 1), evaluations=chains * chunk))
        if HANG:
            if c == 0:
                print("READY", flush=True)
            time.sleep(0.02)
    p = make_plan()
    stats = dict(p.stats, chains=chains, steps=steps)
    return dataclasses.replace(p, seed=seed, stats=stats)

fake.plan = plan
sys.modules["jaxdex.local_plan"] = fake
jaxdex.local_plan = fake
from jaxdex.cli import main
sys.exit(main(sys.argv[1:]))
"""


def jaxdex_cli(*args, cwd=None, timeout=120):
    return subprocess.run([sys.executable, "-m", "jaxdex.cli", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout)


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def fake_cli(tmp_path, *args, hang=False, cwd=None):
    script = tmp_path / "fake_jaxdex.py"
    script.write_text(FAKE.format(tests=str(TESTS), hang=hang))
    cmd = [sys.executable, str(script), *map(str, args)]
    if hang:
        # SIG_DFL for SIGINT: a background shell (CI) may start us with it ignored, and
        # Python only turns SIGINT into KeyboardInterrupt when it starts as SIG_DFL.
        return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                preexec_fn=_default_sigint)
    return subprocess.run(cmd, capture_output=True, text=True, timeout=180, cwd=cwd)


def one_line_error(r):
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.stderr and r.stdout == ""
    return lines[0]


# ----------------------------------------------------------------------------- bad input


def test_unknown_option(tmp_path):
    msg = one_line_error(jaxdex_cli("plan", SCENE, "--bogus", "--out", tmp_path / "o"))
    assert "--bogus" in msg
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("args, needle", [
    (["--chains", "0"], "--chains"),
    (["--seed", "x"], "--seed"),
    (["--mode", "fast"], "--mode"),
    (["--mode", "tempering", "--chains", "12"], "multiple of 8"),
    (["--mu-margin", "1.5"], "--mu-margin"),
])
def test_bad_option_values(tmp_path, args, needle):
    msg = one_line_error(jaxdex_cli("plan", SCENE, *args, "--out", tmp_path / "o"))
    assert needle in msg
    assert not (tmp_path / "o").exists()


def test_missing_and_bad_scene(tmp_path):
    msg = one_line_error(jaxdex_cli("plan", tmp_path / "nope.toml", "--out", tmp_path / "o"))
    assert "nope.toml" in msg
    bad = tmp_path / "bad.toml"
    bad.write_text(SCENE.read_text().replace("radius = 0.04", "radius = -0.04", 1))
    msg = one_line_error(jaxdex_cli("plan", bad, "--out", tmp_path / "o"))
    assert "bad.toml" in msg and "radius" in msg
    (tmp_path / "syntax.toml").write_text("[object\nshape = 1\n")
    one_line_error(jaxdex_cli("plan", tmp_path / "syntax.toml", "--out", tmp_path / "o"))
    one_line_error(jaxdex_cli("plan", tmp_path, "--out", tmp_path / "o"))  # a directory
    assert not (tmp_path / "o").exists()


def test_non_empty_out_dir_is_left_intact(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "plan.json").write_text('{"precious": true}\n')
    (out / "notes.txt").write_text("mine\n")
    before = {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in out.iterdir()}
    msg = one_line_error(jaxdex_cli("plan", SCENE, "--out", out))
    assert "--force" in msg and "not empty" in msg
    after = {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in out.iterdir()}
    assert after == before
    (tmp_path / "afile").write_text("x")
    one_line_error(jaxdex_cli("plan", SCENE, "--out", tmp_path / "afile"))
    assert (tmp_path / "afile").read_text() == "x"


# ----------------------------------------------------------------------------- outputs


def test_run_directory_outputs(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "notes.txt").write_text("kept\n")
    r = fake_cli(tmp_path, "plan", SCENE, "--chains", "4", "--steps", "30", "--chunk", "10",
                 "--seed", "3", "--out", out, "--force", "--quiet")
    assert r.returncode == 0, r.stderr
    assert f"results in {out}" in r.stdout
    names = {p.name for p in out.iterdir()}
    assert names == {"notes.txt", "plan.json", "summary.json", "config.json", "scene.toml",
                     "run.mcap", "traces.csv", "energy.png", "acceptance.png",
                     "temperature.png", "plan.png", "trajectory.csv"}
    assert (out / "notes.txt").read_text() == "kept\n"
    assert (out / "scene.toml").read_bytes() == SCENE.read_bytes()
    d = planjson.read_plan(out / "plan.json")
    assert d["seed"] == 3
    assert validate.validate(out / "plan.json")["pass"]
    summary = json.loads((out / "summary.json").read_text())
    for key in ("chains", "steps", "energy_evaluations", "compile_s", "run_s", "best_energy",
                "feasible", "device", "outputs"):
        assert key in summary, key
    assert summary["chains"] == 4 and summary["steps"] == 30 and summary["feasible"] is True
    assert summary["validation"]["pass"] is True and summary["interrupted"] is False
    assert Path(summary["outputs"]["plan.json"]) == out / "plan.json"
    config = json.loads((out / "config.json").read_text())
    assert config["settings"]["chains"] == 4 and config["settings"]["seed"] == 3
    assert config["settings"]["scene_file"] == str(SCENE)
    msgs = read_mcap(out / "run.mcap")
    assert [m[2]["step"] for m in msgs["/anneal/stats"]] == [10, 20, 30]
    assert len(msgs["/scene"]) == len(d["phases"])
    assert (out / "traces.csv").read_text().splitlines()[0].split(",")[:2] == ["step", "best"]
    # timed by MSRS: trajectory.csv passes through every phase; duration in summary.json
    traj = read_trajectory_csv(out / "trajectory.csv")
    assert traj["names"] == [a["name"] for a in d["phases"][0]["agents"]]
    times = summary["timing"]["phase_times"]
    assert summary["duration"] > 0 and summary["timing"]["msrs_duration"] == summary["duration"]
    assert summary["check"] is None and summary["polish"] is None
    for j, ph in enumerate(d["phases"]):
        row = int(np.argmin(np.abs(traj["t"] - times[j])))
        assert abs(traj["t"][row] - times[j]) < 1e-6
        np.testing.assert_allclose(traj["position"][row], ph["object_pose"]["position"],
                                   atol=1e-7)
        np.testing.assert_allclose(traj["centres"][row],
                                   [a["fingertip_center"] for a in ph["agents"]], atol=1e-7)
    # the limits hold between samples (finite differences of the written positions); tips
    # in contact ride with the object (timing.py) on arcs over the timed chords, a few
    # per cent longer for the phase rotations here (measured: 1.2 % over vmax)
    v = np.diff(traj["centres"], axis=0) / np.diff(traj["t"])[:, None, None]
    assert np.max(np.abs(v)) <= summary["timing"]["limits"]["vmax"] * 1.03


def test_check_option_records_verdict_exit_0(tmp_path):
    """--check: verdict in summary.json; a failing check keeps exit status 0 (planning
    succeeded) and says so on stderr. The fake plan does not match the scene's sphere
    (another radius), so it cannot be expected to pass."""
    out = tmp_path / "run"
    scene = ROOT / "configs" / "scenes" / "sphere_3f_roll.toml"
    r = fake_cli(tmp_path, "plan", scene, "--steps", "10", "--chunk", "10", "--no-plots",
                 "--quiet", "--out", out, "--check", "--check-randomise", "1")
    assert r.returncode == 0, r.stderr
    summary = json.loads((out / "summary.json").read_text())
    v = summary["check"]
    assert isinstance(v["pass"], bool) and v["backend"] == "mujoco" and v["randomised"] == 1
    assert "check=" in r.stdout
    if not v["pass"]:
        assert "physics check failed" in r.stderr and "planning itself succeeded" in r.stderr
    # the run directory is self-contained: jaxdex check gives the same verdict
    from jaxdex.cli import main

    rc = main(["check", str(out), "--backend", "mujoco", "--randomise", "1", "--brief"])
    assert rc == (0 if v["pass"] else 1)


def test_default_out_dir(tmp_path):
    r = fake_cli(tmp_path, "plan", SCENE, "--steps", "10", "--chunk", "10", "--no-plots",
                 "--quiet", "--seed", "5", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    out = Path("runs") / "planar_disk_2f-5"
    assert f"results in {out}/" in r.stdout
    assert (tmp_path / out / "plan.json").exists()
    assert not (tmp_path / out / "plan.png").exists()  # --no-plots


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_ctrl_c_leaves_readable_mcap(tmp_path, sig):
    out = tmp_path / "run"
    proc = fake_cli(tmp_path, "plan", SCENE, "--steps", "100", "--chunk", "10", "--out", out,
                    hang=True)
    try:
        line = proc.stdout.readline()
        assert line.strip() == "READY", proc.stderr.read() if proc.poll() is not None else line
        time.sleep(0.3)
        os.kill(proc.pid, sig)
        _, err = proc.communicate(timeout=240)  # generous: exit can be slow on a loaded machine
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "interrupted" in err
    with open(out / "run.mcap", "rb") as fh:  # seeking reader: needs the summary/footer
        reader = make_reader(fh)
        assert reader.get_summary() is not None
        n = sum(1 for _ in reader.iter_messages(topics=["/anneal/stats"]))
    assert n >= 2
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True and summary["stats_logged"] >= n
    assert not (out / "plan.json").exists()


# ----------------------------------------------------------------------------- end to end


@pytest.mark.slow
def test_end_to_end_small_scene(tmp_path):
    out = tmp_path / "run"
    r = jaxdex_cli("plan", SCENE, "--chains", "8", "--steps", "40", "--chunk", "20",
                   "--top", "2", "--out", out, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "results in" in r.stdout
    assert "[" in r.stderr and "100.0%" in r.stderr  # progress bar
    d = planjson.read_plan(out / "plan.json")
    assert len(d["phases"]) == 17 and d["scene"] == "planar_disk_2f"
    rep = validate.validate(d)
    # every phase the planner calls ok passes the independent physics check
    assert rep["ok_but_failed"] == [], rep["failures"]
    assert rep["pass"] or not d["feasible"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["chains"] == 8 and summary["steps"] == 40
    assert summary["energy_evaluations"] > 0 and summary["compile_s"] >= 0
    assert len(read_mcap(out / "run.mcap")["/anneal/stats"]) == 2
    for name in ("energy.png", "acceptance.png", "temperature.png", "plan.png"):
        assert (out / name).stat().st_size > 1000


def test_progress_bar_text():
    import io

    from jaxdex.progress import Progress

    buf = io.StringIO()  # not a terminal: whole lines, throttled, the last one always
    bar = Progress(200, "plan x", stream=buf, min_interval=3600)
    bar.update(0, status="compiling")
    bar.update(100, best=1.5)  # throttled away
    bar.update(200, best=1.25, acc=0.5)
    bar.close("done")
    lines = buf.getvalue().splitlines()
    assert len(lines) == 3
    assert lines[0].startswith("plan x [") and "0/200" in lines[0] and "compiling" in lines[0]
    assert "100.0% 200/200" in lines[1] and "best 1.25" in lines[1] and "acc 0.5" in lines[1]
    assert lines[2] == "done"


def test_polish_failure_keeps_plan(tmp_path):
    """--polish on a plan the polisher cannot rebuild (the fake plan's scene is not a
    Scene): warning on stderr, the annealed plan written, exit 0, error in summary.json."""
    out = tmp_path / "run"
    r = fake_cli(tmp_path, "plan", SCENE, "--steps", "10", "--chunk", "10", "--no-plots",
                 "--quiet", "--out", out, "--polish", "--polish-steps", "2")
    assert r.returncode == 0, r.stderr
    assert "polishing failed" in r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["polish"]["accepted"] is False and summary["polish"]["error"]
    assert validate.validate(out / "plan.json")["pass"]
    assert not (out / "plan_unpolished.json").exists()
    assert (out / "trajectory.csv").is_file()
