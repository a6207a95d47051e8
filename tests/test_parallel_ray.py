"""The same work on a local Ray cluster (``ray.init(num_cpus=2)``): the single-process answers.

Needs the optional extra ``fearl[distributed]`` (skipped without it) and starts
a Ray cluster (~5-10 s), so every test here is ``slow``: ``make test-distributed``.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from result_docs import strip_timing

ray = pytest.importorskip("ray")

pytestmark = pytest.mark.slow

DATA = Path(__file__).resolve().parent / "data"
VNN = DATA / "vnncomp" / "test"


@pytest.fixture(scope="module", autouse=True)
def cluster():
    import os

    root = str(Path(__file__).resolve().parents[1])
    # the workers import this checkout's fearl
    env = {"PYTHONPATH": os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH", "")) if p)}
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, runtime_env={"env_vars": env})
    yield
    ray.shutdown()




def test_the_executor_uses_the_running_session():
    from fearl.parallel import RayExecutor, executor

    ex = executor(None, ray="auto")
    assert isinstance(ex, RayExecutor) and ex.workers == 2  # the cluster's CPUs
    ex.close()
    assert ray.is_initialized()  # a session it did not start is left running


def test_sweep_on_ray_equals_one_process():
    from fearl.vnncomp import read_instances_csv, solve_instances

    todo = read_instances_csv(VNN / "instances.csv")
    one = solve_instances(todo, backend="milp", seed=2, workers=1)
    two = solve_instances(todo, backend="milp", seed=2, ray="auto")
    assert [strip_timing(r.to_json()) for _, r in two] == [strip_timing(r.to_json()) for _, r in one]


def test_verify_and_certify_on_ray_equal_one_process():
    from fearl.api import verify
    from fearl.certify import certify

    one = verify(DATA / "tiny_unsafe.onnx", DATA / "tiny.spec", "milp", seed=1)
    two = verify(DATA / "tiny_unsafe.onnx", DATA / "tiny.spec", "milp", seed=1, ray="auto")
    assert strip_timing(two.to_json()) == strip_timing(one.to_json()) and one.status.value == "violated"
    c1 = certify(DATA / "tiny_unsafe.onnx", DATA / "tiny.spec", "enumerate", seed=3)
    c2 = certify(DATA / "tiny_unsafe.onnx", DATA / "tiny.spec", "enumerate", seed=3, ray="auto", workers=2)
    assert c2.content_digest() == c1.content_digest()


def test_cli_ray_auto(tmp_path):
    import json

    from typer.testing import CliRunner

    from fearl.cli.main import app

    docs = []
    for extra in (["--workers", "1"], ["--ray", "auto"]):
        out = tmp_path / "r.json"
        r = CliRunner().invoke(app, ["verify", str(DATA / "tiny_unsafe.onnx"), str(DATA / "tiny.spec"), "-b", "milp",
                                     "--json", str(out), "-q", *extra])
        assert r.exit_code == 1, r.output
        docs.append(strip_timing(json.loads(out.read_text())))
    assert docs[0] == docs[1]
