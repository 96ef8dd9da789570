"""The one error type for user mistakes (bad scene, bad path, bad option)."""

from __future__ import annotations

import numpy as np


class UserError(ValueError):
    """A mistake in user input; the CLI prints it as one line and exits with status 2.

    Messages name the file (when there is one), the key, the bad value and what was
    expected, e.g. ``scene.toml: object.radius = -1.0: expected a positive number``.
    """


def user_error(where: str, key: str, value: object, expected: str) -> UserError:
    """Build a UserError in the house format ``where: key = value: expected ...``."""
    prefix = f"{where}: " if where else ""
    return UserError(f"{prefix}{key} = {_one_line(value)}: expected {expected}")


def _one_line(value: object) -> str:
    """repr of value on one line (numpy arrays summarised beyond 12 entries)."""
    if isinstance(value, np.ndarray):
        text = "array(" + np.array2string(value, separator=", ", threshold=12,
                                          max_line_width=10**6) + ")"
    else:
        text = repr(value)
    return " ".join(text.split())
