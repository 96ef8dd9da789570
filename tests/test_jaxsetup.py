"""The persistent compilation cache is bounded (jaxdex.jaxsetup), in fresh processes."""

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# compiles 40 small programs (an entry each in the cache) into $JAXDEX_CACHE
CHILD = """
import jax, jax.numpy as jnp
from jaxdex.jaxsetup import enable_compilation_cache
enable_compilation_cache()
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
for k in range(40):
    jax.jit(lambda x, k=k: jnp.sin(x) * k + jnp.cumsum(x) ** 2).lower(
        jnp.ones(64 + k)).compile()
"""


def run(cache: Path, max_mb: str, code: str = CHILD, *args: str):
    env = dict(os.environ, JAXDEX_CACHE=str(cache), JAXDEX_CACHE_MAX_MB=max_mb)
    return subprocess.run([sys.executable, *(["-c", code] if code else args)], env=env,
                          cwd=ROOT, capture_output=True, text=True, timeout=300)


def size(cache: Path) -> int:
    return sum(p.stat().st_size for p in cache.glob("*-cache"))


def test_cache_is_bounded_and_old_entries_go_first(tmp_path):
    legacy = tmp_path / "legacy-cache"  # written while the cache was unbounded: no -atime
    legacy.write_bytes(b"x" * 100_000)
    os.utime(legacy, (1e9, 1e9))
    free = tmp_path / "free"
    free.mkdir()
    r = run(free, "0")  # 0: no bound
    assert r.returncode == 0, r.stderr
    assert size(free) > 2 * 0.15 * 2**20 and not list(free.glob("*-atime"))

    r = run(tmp_path, "0.15")  # 0.15 MB
    assert r.returncode == 0, r.stderr
    assert size(tmp_path) <= 0.15 * 2**20
    assert not legacy.exists()  # the least recently used entry was evicted first
    assert len(list(tmp_path.glob("*-cache"))) >= 5


def test_bad_bound_is_a_one_line_error(tmp_path):
    spline = ROOT / "configs" / "paths" / "spline6.toml"
    out = tmp_path / "samples.csv"
    out.write_text("kept\n")
    r = run(tmp_path, "lots", "", "-m", "jaxdex.cli", "msrs", str(spline), "--out", str(out))
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        "jaxdex msrs: error: JAXDEX_CACHE_MAX_MB = 'lots': expected a number of MB >= 0 "
        "(0: no bound)"]
    assert out.read_text() == "kept\n"
