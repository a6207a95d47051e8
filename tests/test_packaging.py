"""Packaging: shipped specs as package data, network formats, extras, env options, gym ids."""

from __future__ import annotations

import inspect
import os
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import numpy as np
import pytest

import fearl
from fearl.resources import SPECS_DIR, shipped_spec, shipped_specs

ROOT = Path(__file__).resolve().parents[1]


def test_specs_are_package_data_and_one_source_of_truth():
    # inside the package (found from an installed fearl), not <repo>/specs via parents[2]
    assert Path(fearl.__file__).resolve().parent in SPECS_DIR.parents
    assert shipped_specs() == sorted(p.name for p in (ROOT / "specs").glob("*.spec"))
    for name in shipped_specs():  # the same files as the user-facing specs/ folder (a link, not a copy)
        assert shipped_spec(name).read_bytes() == (ROOT / "specs" / name).read_bytes()
    assert (ROOT / "fearl" / "data" / "specs").is_symlink()
    assert shipped_spec("playground") == SPECS_DIR / "playground.spec"
    with pytest.raises(FileNotFoundError, match="playground.spec"):
        shipped_spec("nope")


def test_env_default_spec_comes_from_package_data():
    from fearl.envs import SPECS_DIR as env_dir

    assert env_dir == SPECS_DIR


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """A wheel built from this checkout (offline, no build isolation), in a temporary folder."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    shutil.copytree(ROOT / "specs", src / "specs")
    shutil.copytree(ROOT / "fearl", src / "fearl", symlinks=True,
                    ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    out = tmp / "dist"
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                           "--no-index", "-q", "-w", str(out), str(src)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    (whl,) = out.glob("fearl-*.whl")
    return whl


def test_built_wheel_contains_specs(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for spec in shipped_specs():
        assert f"fearl/data/specs/{spec}" in names
    assert "fearl/py.typed" in names
    meta = next(n for n in names if n.endswith(".dist-info/METADATA"))
    text = zipfile.ZipFile(wheel).read(meta).decode()
    assert "solvers-extra" not in text and "Provides-Extra: envs" in text


@pytest.mark.slow
def test_installed_wheel_finds_and_loads_the_specs(wheel, tmp_path):
    # installed from the wheel (no checkout around it), the shipped specs are found and load
    target = tmp_path / "site"
    proc = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-index", "-q", "--target",
                           str(target), str(wheel)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    code = ("import fearl, fearl.resources as r\n"
            "from fearl.spec import load_spec\n"
            f"assert fearl.__file__.startswith({str(target)!r}), fearl.__file__\n"
            "assert r.shipped_specs() == " + repr(shipped_specs()) + "\n"
            "print(load_spec(r.shipped_spec('playground')).d_s)\n")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"} | {"PYTHONPATH": str(target)}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=tmp_path,
                          env=env)
    assert proc.returncode == 0 and proc.stdout.strip() == "2", proc.stderr[-2000:]


def test_no_unused_extras():
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    assert "solvers-extra" not in extras
    assert set(extras) == {"envs", "train", "dev", "distributed", "peers"}
    # [peers] is used by the peer column of a benchmark, never by fearl itself
    assert "maraboupy" in (ROOT / "benchmarks" / "bench_fearl_hard.py").read_text()
    assert not any("maraboupy" in p.read_text() for p in (ROOT / "fearl").rglob("*.py"))
    # [distributed] is used (fearl.parallel's --ray) and pins the Ray release the code names
    from fearl.parallel import RAY_VERSION

    assert extras["distributed"] == [f"ray=={RAY_VERSION}"]
    assert "import ray" in (ROOT / "fearl" / "parallel.py").read_text()
    assert not any("ray" in d for d in extras["dev"])  # the default install stays without it


def test_load_network_reads_every_documented_format(tmp_path):
    from fearl.nn.network import Network
    from fearl.nn.onnx_io import save_npz, save_onnx

    net = Network.random([4, 8, 3], 0)
    x = np.random.default_rng(0).uniform(-1, 1, (5, 4))
    for path in (save_npz(net, tmp_path / "n.npz"), save_onnx(net, tmp_path / "n.onnx")):
        got = fearl.load_network(path)
        np.testing.assert_allclose(got.forward(x), net.forward(x), rtol=1e-6, atol=1e-6)
    with pytest.raises(fearl.FearlError, match="unknown network format"):
        fearl.load_network(tmp_path / "n.txt")


def test_max_steps_named_the_same_in_every_env():
    pytest.importorskip("gymnasium")
    from fearl.envs.indoor import IndoorNavEnv
    from fearl.envs.outdoor import OutdoorNavEnv
    from fearl.envs.playground import PlaygroundEnv

    for cls in (PlaygroundEnv, IndoorNavEnv, OutdoorNavEnv):
        params = inspect.signature(cls.__init__).parameters
        assert "max_steps" in params and "max_episode_steps" not in params, cls.__name__


def test_gym_make_without_importing_fearl_envs_first():
    # Gymnasium >= 1.0 has no plugin entry points any more; its documented way to make a
    # third-party id without importing the package first is "module:id".
    pytest.importorskip("gymnasium")
    code = (
        "import sys, gymnasium as gym\n"
        "assert 'fearl.envs' not in sys.modules\n"
        "env = gym.make('fearl.envs:fearl/Playground-v0')\n"
        "obs, info = env.reset(seed=0)\n"
        "assert env.spec.max_episode_steps == 500 and 'safety' in obs\n"
        "env.close()\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 0, proc.stderr[-1500:]
