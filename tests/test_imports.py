"""The core verifier stays light: no torch / gymnasium / mujoco on the verification paths."""

import subprocess
import sys

import pytest

HEAVY = ("torch", "gymnasium", "mujoco", "transformers", "ray")


@pytest.mark.parametrize(
    "modules",
    [
        "fearl",
        "fearl.cli.main",  # registers every sub-command (what `fearl verify` imports)
        "fearl.cli.spec_cmd",
        "fearl.api, fearl.solvers.bab, fearl.solvers.smt, fearl.solvers.milp",
        "fearl.certify.api, fearl.certify.eprove, fearl.certify.enumerate, fearl.shield.shield",
        "fearl.parallel, fearl.vnncomp",
    ],
)
def test_no_heavy_imports(modules):
    code = (
        f"import sys; import {modules}; "
        f"bad = [m for m in {HEAVY!r} if m in sys.modules]; "
        "print(','.join(bad)); sys.exit(1 if bad else 0)"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, f"{modules} imported heavy modules: {proc.stdout.strip()} {proc.stderr[-500:]}"


def test_fearl_verify_help_has_no_torch():
    code = (
        "import sys\n"
        "from typer.testing import CliRunner\n"
        "from fearl.cli.main import app\n"
        "r = CliRunner().invoke(app, ['verify', '--help'])\n"
        "assert r.exit_code == 0, r.output\n"
        "sys.exit(1 if 'torch' in sys.modules else 0)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-800:]
