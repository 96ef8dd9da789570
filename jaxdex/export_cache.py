"""Traced and lowered jitted functions kept on disk (``jax.export``), so that a new
process skips tracing and lowering (``jaxdex msrs`` on a 6-joint spline, improved
mode: 2-3 s of its 4.5-12 s, by machine state).

For use only while JAX's persistent compilation cache is on (``enabled``;
``jaxdex.jaxsetup.enable_compilation_cache``): the entries lie in its folder under
``exports/``, and the executable of an exported module comes from that cache. An
entry's name hashes all that changes the lowered module: the function, its static
arguments, the pytree, shapes and dtypes of its arguments, the jax and jaxlib versions,
the backend and the source files given. Entries are pickled ``jax.export.Exported``
(``Exported.serialize`` needs the flatbuffers package, not a jaxdex dependency),
written atomically; one that cannot be read is exported again and rewritten. Names
start with the function and the fingerprint of its code; storing an entry removes the
function's entries of other fingerprints (edited sources, other jax versions), so the
folder does not grow with every change (two versions of jaxdex sharing one cache folder
would evict each other's entries and export again).
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import pickle
import tempfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import jaxlib


def enabled() -> bool:
    """Whether JAX's persistent compilation cache (and so this one) is on."""
    return bool(jax.config.jax_compilation_cache_dir) and jax.config.jax_enable_compilation_cache


def export_dir() -> Path:
    """``exports/`` in the persistent compilation cache folder."""
    return Path(jax.config.jax_compilation_cache_dir) / "exports"


def _fingerprint(sources: Sequence[str]) -> str:
    """Hash of the jax/jaxlib versions, the backend and the bytes of the sources."""
    h = hashlib.sha256(f"{jax.__version__} {jaxlib.__version__} {jax.default_backend()}"
                       .encode())
    for s in sources:
        h.update(Path(s).read_bytes())
    return h.hexdigest()


def _export(fun: Callable, specs: Any, static: Mapping[str, Any]) -> jax.export.Exported:
    return jax.export.export(fun)(*specs, **static)


def _load(path: Path) -> jax.export.Exported | None:
    """The stored export, None when missing or unreadable."""
    try:
        exp = pickle.loads(path.read_bytes())
    except Exception:  # a cache entry: any failure means export it again
        return None
    return exp if isinstance(exp, jax.export.Exported) else None


def _store(path: Path, exp: jax.export.Exported) -> None:
    """Pickle exp to path atomically (no VJP: it is a closure); failures are ignored."""
    try:
        data = pickle.dumps(dataclasses.replace(exp, _get_vjp=None))
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".export-", dir=path.parent)
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(data)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    except (OSError, TypeError, pickle.PicklingError):
        pass


def _evict_stale(folder: Path, name: str, prefix: str) -> None:
    """Remove the entries of function ``name`` whose names do not start with ``prefix``
    (the function and its code fingerprint): those stored for other sources, jax
    versions or backend, so that the folder holds one code's entries per function
    (failures are ignored)."""
    try:
        for p in folder.glob(f"{name}-*.pkl"):
            if not p.name.startswith(prefix):
                p.unlink(missing_ok=True)
    except OSError:
        pass


def exported(fun: Callable, static_argnames: Sequence[str], sources: Sequence[str]
             ) -> Callable:
    """A jit of fun(*arrays, **static) (fun jitted) that calls fun's export on disk: each
    time it traces (new shapes, dtypes or static arguments; once per process), it loads
    the export for them, or exports fun (its one trace) and stores it. Call it only while
    ``enabled()``. sources: the files of the code that fun traces, hashed now (when
    that code has just been imported; a file edited later does not key a stale trace)."""
    qualname = f"{fun.__module__}.{fun.__qualname__}"
    code = _fingerprint(sources)
    prefix = f"{fun.__name__}-{code[:12]}-"  # every entry of fun for this code

    def via_export(*args, **static):
        specs = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), args)
        leaves, tree = jax.tree.flatten(specs)
        key = repr((qualname, sorted(static.items()), tree,
                    [(x.shape, x.dtype.str) for x in leaves], code))
        path = export_dir() / f"{prefix}{hashlib.sha256(key.encode()).hexdigest()[:32]}.pkl"
        exp = _load(path)
        if exp is None:
            exp = _export(fun, specs, static)
            _store(path, exp)
            _evict_stale(path.parent, fun.__name__, prefix)
        return exp.call(*args)

    return jax.jit(via_export, static_argnames=tuple(static_argnames))
