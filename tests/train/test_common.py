"""start_run: the run set-up every train_<name> shares."""

import pytest

from fearl.errors import ConfigError
from fearl.train.common import ENVS, start_run


def test_start_run_creates_out_and_loads_the_default_spec(tmp_path):
    out = tmp_path / "a" / "b"
    run = start_run("playground", None, out, d_c=_d_c("playground"))
    assert out.is_dir() and run.out == out
    assert (run.env_id, run.spec_path) == ENVS["playground"]
    assert run.spec.d_c == _d_c("playground")


def test_start_run_rejects_a_wrong_context_dimension(tmp_path):
    d = _d_c("indoor")
    with pytest.raises(ConfigError, match=rf"module_c.d_c = {d + 1} but specs/indoor_nav.spec declares context z {d}"):
        start_run("indoor", None, tmp_path, d_c=d + 1)
    with pytest.raises(ConfigError, match=rf"^the structured Module C gives d_c = {d + 1} but"):
        start_run("indoor", None, tmp_path, d_c=d + 1, d_c_source="the structured Module C gives d_c =")


def test_start_run_unknown_env(tmp_path):
    with pytest.raises(ConfigError, match="unknown environment"):
        start_run("moon", None, tmp_path, d_c=1)


def _d_c(env: str) -> int:
    from fearl.spec import load_spec

    return load_spec(ENVS[env][1]).d_c
