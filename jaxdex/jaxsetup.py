"""JAX process settings shared by the CLI, benchmarks and tests."""

from __future__ import annotations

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


def enable_compilation_cache() -> None:
    """Turn on JAX's persistent compilation cache (idempotent)."""
    import jax

    path = cache_dir()
    path.mkdir(parents=True, exist_ok=True)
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

