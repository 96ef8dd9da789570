"""JAX process settings shared by the CLI, benchmarks and tests."""

from __future__ import annotations

import math
import os
import re
from pathlib import Path


def cache_dir() -> Path:
    """Folder of JAX's persistent compilation cache.

    ``$JAXDEX_CACHE`` if set, else ``<venv>/jax_cache`` when running inside a virtual
    environment, else ``~/.cache/jaxdex/jax``.
    """
    env = os.environ.get("JAXDEX_CACHE")
    if env:
        return Path(env)
    venv = os.environ.get("VIRTUAL_ENV")
    import sys

    if venv or sys.prefix != sys.base_prefix:
        return Path(venv or sys.prefix) / "jax_cache"
    return Path.home() / ".cache" / "jaxdex" / "jax"


CACHE_MAX_MB = 2048  # default bound of the persistent compilation cache (MB)


def cache_max_bytes() -> int:
    """Bound of the persistent compilation cache in bytes: ``$JAXDEX_CACHE_MAX_MB`` MB if
    set (0: no bound), else ``CACHE_MAX_MB``; -1 for no bound (JAX's convention)."""
    from jaxdex.errors import user_error

    env = os.environ.get("JAXDEX_CACHE_MAX_MB")
    if env is None:
        return CACHE_MAX_MB << 20
    try:
        mb = float(env)
    except ValueError:
        mb = math.nan
    if not (math.isfinite(mb) and mb >= 0):
        raise user_error("", "JAXDEX_CACHE_MAX_MB", env, "a number of MB >= 0 (0: no bound)")
    return max(1, int(mb * 2**20)) if mb > 0 else -1


def _stamp_untracked(path: Path) -> None:
    """Give every entry of the cache folder without one an access-time file (its
    modification time), as JAX's eviction reads one for each entry and entries written
    while the cache was unbounded have none."""
    for entry in path.glob("*-cache"):
        atime = entry.with_name(entry.name.removesuffix("-cache") + "-atime")
        if not atime.exists():
            try:
                atime.write_bytes(entry.stat().st_mtime_ns.to_bytes(8, "little"))
            except FileNotFoundError:  # evicted meanwhile by another process
                pass


def enable_compilation_cache() -> None:
    """Turn on JAX's persistent compilation cache (idempotent), bounded by
    ``cache_max_bytes`` (JAX evicts the least recently used entries)."""
    import jax

    path = cache_dir()
    path.mkdir(parents=True, exist_ok=True)
    limit = cache_max_bytes()
    if limit > 0:
        _stamp_untracked(path)
    jax.config.update("jax_compilation_cache_max_size", limit)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


def use_host_devices(n: int | None = None) -> int:
    """Expose ``n`` CPU devices to XLA (default ``$JAXDEX_DEVICES``, else the usable
    cores), so that ``anneal.run(shard=True)`` runs one share of the chains per core.

    Adds ``--xla_force_host_platform_device_count=n`` to ``XLA_FLAGS``; it takes effect
    only if JAX has not initialised its CPU backend yet (call it first). No-op when
    ``XLA_FLAGS`` already sets a count. Returns the count in effect (as far as known).
    """
    flags = os.environ.get("XLA_FLAGS", "")
    m = re.search(r"--xla_force_host_platform_device_count=(\d+)", flags)
    if m:
        return int(m.group(1))
    if n is None:
        env = os.environ.get("JAXDEX_DEVICES", "")
        n = int(env) if env.isdigit() and int(env) > 0 else len(os.sched_getaffinity(0))
    os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={n}".strip()
    return n

