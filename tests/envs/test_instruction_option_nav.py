"""Indoor and Outdoor take the instruction text through reset(options={"instruction": ...}) (held-out eval)."""

import pytest

from fearl.errors import EnvError


@pytest.mark.parametrize("env_id", ["fearl/OutdoorNav-v0", "fearl/IndoorNav-v0"])
def test_reset_instruction_option(env_id):
    from fearl.envs.text import tokenize
    from fearl.train.common import make_env

    env = make_env(env_id)
    text = "Please make your way over to the green one"
    obs, _ = env.reset(seed=3, options={"goal": 1, "instruction": text})
    assert obs["instruction"] == text and env.unwrapped.goal == 1
    assert (obs["instruction_tokens"] == tokenize(text)).all()
    obs2, _ = env.reset(seed=3, options={"goal": 1})
    assert obs2["instruction"] != text  # without the option the sampled template is used
    with pytest.raises(EnvError):
        env.reset(seed=3, options={"instruction": "  "})
