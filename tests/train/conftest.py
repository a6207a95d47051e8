"""Fixtures shared by the procedure smoke tests (``fearl train ppo / vla / sft / dagger``)."""

import pytest


@pytest.fixture
def train_tiny(tmp_path):
    """Run a procedure from a tiny TOML config, as ``fearl train`` does; returns ``(card, out folder)``.

    Call as ``train_tiny(train_fn, ConfigClass, env, toml_text, out_name="out")``: the TOML is
    written to ``tmp_path/tiny.toml``, loaded with :func:`fearl.train.common.load_config` (unknown
    keys are errors) and stored verbatim as the run's ``train_config.toml``.
    """

    def run(train, cfg_cls, env: str, toml: str, out_name: str = "out"):
        from fearl.train.common import load_config

        (tmp_path / "tiny.toml").write_text(toml)
        cfg = load_config(cfg_cls, tmp_path / "tiny.toml")
        out = tmp_path / out_name
        return train(env, cfg, out, log=lambda m: None, config_text=toml), out

    return run
