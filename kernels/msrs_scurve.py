"""Closed forms of 1-D zero-to-zero acceleration S-curves (constant jerk pieces):
time, distance, reach within a distance, position at which a speed is passed."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array
from jaxdex.kernels.msrs_profile import TINY


def scurve_time(dv: Array, A: Array, J: Array) -> Array:
    """Time of a zero-to-zero acceleration S-curve changing speed by dv >= 0."""
    dv = jnp.maximum(dv, 0.0)
    return jnp.where(dv * J >= A * A, dv / A + A / J, 2.0 * jnp.sqrt(dv / J))


def scurve_dist(v1: Array, v2: Array, A: Array, J: Array) -> Array:
    """Distance covered by the S-curve between speeds v1 and v2."""
    return 0.5 * (v1 + v2) * scurve_time(jnp.abs(v2 - v1), A, J)


def cbrt_up(z: Array) -> Array:
    """cbrt(z) for z > 0 to ~1e-6 (from above in exact arithmetic): an exponent-bit
    estimate and two Newton steps, elementwise arithmetic only (jnp.cbrt is a scalar
    library call on XLA CPU, ~25x the cost of a multiply-add here)."""
    it, c = (jnp.int64, 0x2A9F7893782DA1CE) if z.dtype == jnp.float64 else (jnp.int32,
                                                                         0x2A5137A0)
    y = jax.lax.bitcast_convert_type(jax.lax.bitcast_convert_type(z, it) // 3 + c, z.dtype)
    for _ in range(2):
        y = y - (y * y * y - z) / (3.0 * y * y)
    return y


def cbrt0_up(z: Array) -> Array:
    """``cbrt_up`` for z >= 0 (0 at 0)."""
    return jnp.where(z > 0, cbrt_up(jnp.maximum(z, jnp.finfo(z.dtype).tiny)), 0.0)


def reach_consts(d: Array, A: Array, J: Array, cbrt=jnp.cbrt) -> tuple[Array, ...]:
    """The parts of ``reach`` that do not depend on the start speed w (a pass scan
    computes them for all its steps before the scan; cbrt: as in ``reach``)."""
    q = d / J
    return A * A / J, A * A, 2.0 * d * A * J, 8.0 * d * A * J * J, q, 0.25 * q * q, cbrt(q)


def cbrt_exp(z: Array) -> Array:
    """cbrt(z) for z >= 0 as exp(log(z) / 3) (XLA CPU vectorises exp and log; jnp.cbrt is
    a scalar library call): within ~1e-15 relative of the exact root, not a bound."""
    return jnp.exp(jnp.log(z) / 3.0)


def reach(w: Array, d: Array, A: Array, J: Array, consts: tuple | None = None,
          cbrt=jnp.cbrt, newton: int = 3) -> Array:
    """Highest speed reachable from w (zero acceleration) within distance d >= 0;
    consts: ``reach_consts(d, A, J)`` if computed beforehand. Short case: the real root
    of J s^3 + 2 w s - d = 0 by Cardano in the form without cancellation,
    s = q / (u^2 + p/3 + (p / 3u)^2) (q = d / J, p = 2 w / J, u the cube root by
    ``cbrt``), then ``newton`` Newton steps (``scan_reach``: cbrt_exp and none, within
    ~6e-15 of the polished root on 2e6 random cases, one fusion less per step each)."""
    aaj, aa, daj2, daj8, q, qq, cq = reach_consts(d, A, J) if consts is None else consts
    dstar = (2.0 * w + aaj) * A / J
    b = 2.0 * w * J + aa
    c = 2.0 * w * A * A - daj2
    disc = (2.0 * w * J - aa) ** 2 + daj8
    dl = -2.0 * c / (b + jnp.sqrt(disc))
    # short case: J s^3 + 2 w s - d = 0, dv = J s^2
    p = 2.0 * w / J
    r = jnp.sqrt(qq + (p / 3.0) ** 3)
    u = jnp.maximum(cbrt(0.5 * q + r), 1e-300)
    pu = p / (3.0 * u)
    s = jnp.minimum(q / jnp.maximum(u * u + p / 3.0 + pu * pu, 1e-300), cq)
    for _ in range(newton):
        f = J * s**3 + 2.0 * w * s - d
        s = jnp.maximum(s - f / jnp.maximum(3.0 * J * s * s + 2.0 * w, 1e-300), 0.0)
    ds = J * s * s
    return w + jnp.maximum(jnp.where(d >= dstar, dl, ds), 0.0)


def scan_consts(d: Array, A: Array, J: Array) -> tuple[Array, ...]:
    """``reach_consts`` as the pass scans compute them before their scans (cube root by
    ``cbrt0_up``: d = 0 in empty cells)."""
    return reach_consts(d, A, J, cbrt0_up)


def scan_reach(w: Array, d: Array, A: Array, J: Array, consts: tuple) -> Array:
    """``reach`` as the pass scan steps take it: consts from ``scan_consts``, the cube root
    by ``cbrt_exp``, no Newton steps."""
    return reach(w, d, A, J, consts, cbrt_exp, 0)


def scurve_pos(v0: Array, v1: Array, A: Array, J: Array, U: Array) -> Array:
    """Distance after which the zero-to-zero S-curve from v0 up to v1 (A, J) first reaches
    speed U (v0 <= U <= v1; closed form on its three phases)."""
    dv = jnp.maximum(v1 - v0, 0.0)
    ap = jnp.minimum(A, jnp.sqrt(dv * J))
    t1 = ap / J
    dva = 0.5 * ap * t1
    tA = jnp.maximum(dv - 2.0 * dva, 0.0) / jnp.maximum(ap, TINY)
    u = jnp.clip(U - v0, 0.0, dv)
    x1 = v0 * t1 + J * t1**3 / 6.0
    va = v0 + dva
    x2 = x1 + va * tA + 0.5 * ap * tA**2
    t = jnp.sqrt(2.0 * jnp.minimum(u, dva) / J)
    p1 = v0 * t + J * t**3 / 6.0
    tau = jnp.clip(u - dva, 0.0, jnp.maximum(dv - 2.0 * dva, 0.0)) / jnp.maximum(ap, TINY)
    p2 = x1 + va * tau + 0.5 * ap * tau**2
    t3 = t1 - jnp.sqrt(2.0 * jnp.clip(dv - u, 0.0, dva) / J)
    vb = va + ap * tA
    p3 = x2 + vb * t3 + 0.5 * ap * t3**2 - J * t3**3 / 6.0
    return jnp.where(u <= dva, p1, jnp.where(u <= dv - dva, p2, p3))
