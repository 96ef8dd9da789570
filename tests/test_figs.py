"""``jaxdex figs``: discovery, selection, per-figure ok/failed, output folder, errors."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from jaxdex import cmd_figs, tables
from jaxdex.cli import main

ROOT = Path(__file__).resolve().parents[1]
PNG = b"\x89PNG\r\n\x1a\n"

NEXT_TO_FILE = f'''
from pathlib import Path
def main():
    Path(__file__).with_suffix(".png").write_bytes({PNG!r} + b"next to file")
    return 0
'''
OUT_DIR_ARG = f'''
from pathlib import Path
def main(out_dir=None):
    assert Path(__file__).parent.name == "paper_figs"  # real __file__: repo-relative inputs
    Path(out_dir, "stats_demo").mkdir(parents=True, exist_ok=True)
    for name in ("a", "b"):
        Path(out_dir, "stats_demo", name + ".png").write_bytes({PNG!r})
'''
BOOM = '''
def main():
    raise RuntimeError("figure 2 exploded")
'''
NOTHING = '''
def main():
    return 0
'''


@pytest.fixture()
def repo(tmp_path):
    d = tmp_path / "repo" / "paper_figs"
    d.mkdir(parents=True)
    (d / "fig1_ok.py").write_text(NEXT_TO_FILE)
    (d / "fig2_boom.py").write_text(BOOM)
    (d / "fig3_nothing.py").write_text(NOTHING)
    (d / "stats_demo.py").write_text(OUT_DIR_ARG)
    (d / "helper.py").write_text("raise SystemExit('not a figure')\n")
    return d.parent


def _lines(capsys):
    return dict(ln.split(": ", 1) for ln in capsys.readouterr().out.splitlines())


def test_all_figures_report_ok_or_failed_and_exit_1(repo, capsys):
    assert [p.stem for p in cmd_figs.discover(repo)] == [
        "fig1_ok", "fig2_boom", "fig3_nothing", "stats_demo"]
    assert main(["figs", "--repo", str(repo)]) == 1
    res = _lines(capsys)
    assert set(res) == {"fig1_ok", "fig2_boom", "fig3_nothing", "stats_demo"}
    assert res["fig1_ok"].startswith("ok") and res["stats_demo"].startswith("ok")
    assert res["fig2_boom"].startswith("failed") and "figure 2 exploded" in res["fig2_boom"]
    assert res["fig3_nothing"].startswith("failed") and "no image" in res["fig3_nothing"]
    figs = repo / "paper_figs"
    assert (figs / "fig1_ok.png").read_bytes().startswith(PNG)
    assert (figs / "stats_demo" / "a.png").is_file()  # default output: paper_figs/


def test_selection_and_output_folder(repo, tmp_path, capsys):
    out = tmp_path / "figs_out"
    assert main(["figs", "fig1", "stats", "--repo", str(repo), "--out", str(out)]) == 0
    res = _lines(capsys)
    assert set(res) == {"fig1_ok", "stats_demo"}
    assert (out / "fig1_ok.png").is_file() and (out / "stats_demo" / "b.png").is_file()
    assert not (repo / "paper_figs" / "fig1_ok.png").exists()  # redirected, not beside
    assert main(["figs", "fig9", "--repo", str(repo)]) == 2
    err = capsys.readouterr().err
    assert "fig9" in err and "fig1_ok" in err and len(err.strip().splitlines()) == 1


def test_no_checkout_is_a_one_line_error(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("JAXDEX_REPO", raising=False)
    assert main(["figs", "--repo", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "paper_figs" in err and len(err.splitlines()) == 1
    # outside a checkout the editable install's checkout is found
    monkeypatch.chdir(tmp_path)
    assert cmd_figs.find_repo() == ROOT
    monkeypatch.setenv("JAXDEX_REPO", str(tmp_path))
    assert cmd_figs.find_repo() is None


def _sweep_table():
    rng = np.random.default_rng(1)
    rows = []
    for scene in ("a", "b"):
        for cfg, fail in (("default", 0.4), ("linear", 0.1)):
            for seed in range(5):
                ok = rng.uniform() > fail
                rows.append(dict(scene=scene, config_id=cfg, seed=seed,
                                 evaluations_to_feasible=float(rng.integers(20, 900))
                                 if ok else np.inf, evaluations=1000.0,
                                 best_energy=float(rng.uniform(0, 1) if ok else 5.0),
                                 feasible_threshold=1.0, feasible=bool(ok)))
    return tables.from_rows(rows)


def test_stats_script_from_a_given_table(tmp_path, capsys):
    tdir = tmp_path / "sweep"
    tdir.mkdir()
    tables.write_csv(tdir / "results.csv", _sweep_table())
    out = tmp_path / "out"
    assert main(["figs", "stats_schedules", "--repo", str(ROOT), "--out", str(out),
                 "--table", str(tdir)]) == 0
    assert _lines(capsys)["stats_schedules"].startswith("ok")
    names = {p.stem for p in (out / "stats_schedules").glob("*.png")}
    assert {"ecdf_evaluations", "success_vs_budget", "iqm",
            "probability_of_improvement"} <= names


@pytest.mark.slow
def test_real_thesis_figures(tmp_path):
    """A real thesis figure (Fig. 7, MSRS) comes out of `jaxdex figs --out`."""
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "jaxdex.cli", "figs", "fig7", "--out",
                        str(out)], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr[-2000:]
    assert r.stdout.startswith("fig7_msrs_before_after: ok")
    assert (out / "fig7_msrs_before_after.png").read_bytes().startswith(PNG)
