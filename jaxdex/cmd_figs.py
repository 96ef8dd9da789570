"""``jaxdex figs [NAME ...] [--out DIR]``: regenerate the paper figures of ``paper_figs/``.

Figures are the scripts ``paper_figs/fig*.py`` (thesis figures) and
``paper_figs/stats_*.py`` (statistical plots from sweep tables) of a jaxdex repository
checkout; ``paper_figs/`` is not part of the installed package. The checkout is
``--repo DIR``, else ``$JAXDEX_REPO``, else the first folder holding ``paper_figs/``
from the current directory upwards, else the checkout of an editable install.

Each script defines ``main()``; it runs in its own Python process (one failing figure
does not stop the others), with the repository root as working directory. If ``main``
takes an ``out_dir`` argument it gets the output folder (and its real ``__file__``);
otherwise the script writes next to ``__file__``, which (with ``--out``) then points
into the output folder.
``--table DIR`` is passed to the statistical scripts as ``$JAXDEX_FIGS_TABLE`` (a sweep
directory with ``results.csv``/``results.parquet``; default: the committed table).
Prints one line per figure (``ok`` or ``failed``); exit status 1 if any failed.
"""

from __future__ import annotations

import argparse
import inspect
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

FIG_DIR = "paper_figs"
PATTERNS = ("fig*.py", "stats_*.py")
IMAGE_SUFFIXES = (".png", ".pdf", ".svg")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("figs", help="regenerate the paper figures of paper_figs/",
                              description=__doc__.splitlines()[0])
    p.add_argument("names", nargs="*", metavar="NAME",
                   help="figures to make: script names or prefixes, e.g. fig6 stats "
                        "(default: all)")
    p.add_argument("--out", default=None, help="output folder (default: paper_figs/)")
    p.add_argument("--repo", default=None, help="jaxdex repository checkout")
    p.add_argument("--table", default=None,
                   help="sweep directory for the statistical figures ($JAXDEX_FIGS_TABLE)")
    p.add_argument("--timeout", type=float, default=900.0,
                   help="seconds per figure before it counts as failed (default 900)")
    p.add_argument("--list", action="store_true", help="list the figures and exit")
    p.set_defaults(func=run)


def find_repo(explicit: str | None = None) -> Path | None:
    """The repository checkout holding ``paper_figs/`` (see module docstring), or None."""
    if explicit is not None:
        p = Path(explicit).resolve()
        return p if (p / FIG_DIR).is_dir() else None
    env = os.environ.get("JAXDEX_REPO")
    if env:
        p = Path(env).resolve()
        return p if (p / FIG_DIR).is_dir() else None
    here = Path.cwd().resolve()
    for d in (here, *here.parents):
        if (d / FIG_DIR).is_dir() and (d / "jaxdex").is_dir():
            return d
    pkg = Path(__file__).resolve().parents[1]
    return pkg if (pkg / FIG_DIR).is_dir() else None


def discover(repo: Path) -> list[Path]:
    """Figure scripts of ``repo/paper_figs``: fig*.py then stats_*.py, each sorted."""
    d = repo / FIG_DIR
    out: list[Path] = []
    for pat in PATTERNS:
        out += sorted(p for p in d.glob(pat) if p.is_file())
    return out


def select(scripts: Sequence[Path], names: Sequence[str]) -> list[Path]:
    """Scripts whose stem equals or starts with one of ``names`` (all when empty)."""
    from jaxdex.errors import user_error

    if not names:
        return list(scripts)
    chosen: list[Path] = []
    for n in names:
        stem = Path(n).stem if n.endswith(".py") else n
        hit = [p for p in scripts if p.stem == stem] or [
            p for p in scripts if p.stem.startswith(stem)]
        if not hit:
            raise user_error("", "NAME", n, "a figure of paper_figs/: " + ", ".join(
                p.stem for p in scripts))
        chosen += [p for p in hit if p not in chosen]
    return chosen


def _images(folder: Path) -> dict[Path, float]:
    if not folder.is_dir():
        return {}
    return {p: p.stat().st_mtime for p in folder.rglob("*")
            if p.suffix in IMAGE_SUFFIXES and p.is_file()}


def takes_out_dir(source: str) -> bool:
    """Whether the module-level ``def main`` of ``source`` has an ``out_dir`` parameter."""
    import ast

    for node in ast.parse(source).body:
        if isinstance(node, ast.FunctionDef) and node.name == "main":
            a = node.args
            return any(x.arg == "out_dir" for x in (*a.posonlyargs, *a.args, *a.kwonlyargs))
    return False


def run_one(script: Path, out_dir: Path) -> int:
    """In-process: load ``script`` and call its ``main`` (used by the child process)."""
    import types

    fig_dir = script.parent
    sys.path[:0] = [str(fig_dir), str(fig_dir.parent)]
    out_dir.mkdir(parents=True, exist_ok=True)
    mod = types.ModuleType(script.stem)
    src = script.read_text()
    code = compile(src, str(script), "exec")
    # only a main() without out_dir gets __file__ in the output folder (it writes next to
    # __file__); scripts taking out_dir keep their real __file__ (repo-relative inputs)
    takes_out = takes_out_dir(src)
    redirected = out_dir.resolve() != fig_dir.resolve() and not takes_out
    mod.__file__ = str(out_dir / script.name) if redirected else str(script)
    sys.modules[script.stem] = mod
    exec(code, mod.__dict__)
    main = getattr(mod, "main", None)
    if not callable(main):
        sys.stderr.write(f"{script.name}: no main() function\n")
        return 1
    params = inspect.signature(main).parameters
    rc = main(out_dir=out_dir) if "out_dir" in params else main()
    return int(rc or 0)


def run(args: argparse.Namespace) -> int:
    from jaxdex.errors import user_error

    repo = find_repo(args.repo)
    if repo is None:
        raise user_error("", "--repo", args.repo or os.environ.get("JAXDEX_REPO"),
                         "a jaxdex repository checkout with paper_figs/ (run from it or "
                         "pass --repo DIR)")
    scripts = discover(repo)
    if not scripts:
        raise user_error("", "paper_figs", str(repo / FIG_DIR), "fig*.py or stats_*.py scripts")
    if args.list:
        for p in scripts:
            first = (p.read_text().split('"""')[1].strip().splitlines() or [""])[0] \
                if '"""' in p.read_text() else ""
            sys.stdout.write(f"{p.stem}\t{first}\n")
        return 0
    chosen = select(scripts, args.names)
    if not args.timeout > 0:
        raise user_error("", "--timeout", args.timeout, "a positive number of seconds")
    out = Path(args.out).resolve() if args.out else repo / FIG_DIR
    env = dict(os.environ)
    if args.table:
        t = Path(args.table).resolve()
        if not t.exists():
            raise user_error("", "--table", args.table, "a sweep directory or results file")
        env["JAXDEX_FIGS_TABLE"] = str(t)
    env.setdefault("MPLBACKEND", "Agg")
    failed = 0
    t_all = time.perf_counter()
    for script in chosen:
        before = {**_images(repo / FIG_DIR), **_images(out)}
        t0 = time.perf_counter()
        cmd = [sys.executable, "-m", "jaxdex.cmd_figs", "--run-one", str(script), str(out)]
        try:
            r = subprocess.run(cmd, cwd=repo, env=env, capture_output=True, text=True,
                               timeout=args.timeout)
            rc, err = r.returncode, r.stderr
        except subprocess.TimeoutExpired as exc:
            rc = -1
            err = (exc.stderr.decode() if isinstance(exc.stderr, bytes) else exc.stderr or "")
            err += f"\ntimed out after {args.timeout:g} s"
        dt = time.perf_counter() - t0
        after = {**_images(repo / FIG_DIR), **_images(out)}
        made = sorted(p for p, m in after.items() if before.get(p) != m)
        shown = [os.path.relpath(p, Path.cwd()) for p in made if p.suffix == ".png"] or [
            os.path.relpath(p, Path.cwd()) for p in made]
        if rc == 0 and made:
            sys.stdout.write(f"{script.stem}: ok ({dt:.1f} s) -> {', '.join(shown[:4])}"
                             + (f" (+{len(shown) - 4} more)" if len(shown) > 4 else "") + "\n")
        else:
            failed += 1
            lines = [ln for ln in (err or "").strip().splitlines() if ln.strip()]
            why = lines[-1].strip() if lines else "no error output"
            if rc == 0:
                why = "exit 0 but wrote no image file"
            sys.stdout.write(f"{script.stem}: failed ({dt:.1f} s, exit {rc}): {why}\n")
        sys.stdout.flush()
    n = len(chosen)
    sys.stderr.write(f"figs: {n - failed} of {n} figures ok in "
                     f"{time.perf_counter() - t_all:.0f} s -> {out}\n")
    return 1 if failed else 0


def _child(argv: Sequence[str]) -> int:
    script, out = Path(argv[0]).resolve(), Path(argv[1])
    return run_one(script, out)


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "--run-one":
        raise SystemExit(_child(sys.argv[2:]))
    sys.stderr.write("usage: jaxdex figs [NAME ...] (this module is run by jaxdex figs)\n")
    raise SystemExit(2)
