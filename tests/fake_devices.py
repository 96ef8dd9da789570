"""Run a Python snippet in a subprocess with n fake CPU devices; its last stdout line is JSON."""

import json
import os
import subprocess
import sys


def run_with_devices(script: str, n: int, timeout: float = 600) -> dict:
    """Run ``script`` with JAX on n host CPU devices; returns its last stdout line as JSON."""
    env = dict(os.environ)
    env["XLA_FLAGS"] = env.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={n}"
    env["JAX_PLATFORMS"] = "cpu"
    proc = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                          text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])
