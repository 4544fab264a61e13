"""Importing sago_core must stay light: no torch, onnxruntime, viser or numba until a backend needs them."""

import subprocess
import sys

HEAVY = ("torch", "onnxruntime", "viser", "numba")


def test_import_sago_core_loads_no_heavy_backend():
    code = "import sys, sago_core; print(','.join(m for m in %r if m in sys.modules))" % (HEAVY,)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"importing sago_core pulled in: {out.stdout.strip()}"


def test_cli_help_runs():
    out = subprocess.run([sys.executable, "-m", "sago_core.cli.main", "--help"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "sago" in out.stdout
