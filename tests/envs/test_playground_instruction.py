import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")


def test_reset_instruction_option():
    import fearl.envs  # noqa: F401
    from fearl.envs.text import tokenize
    from fearl.errors import EnvError

    env = gym.make("fearl/Playground-v0")
    obs, _ = env.reset(seed=1, options={"goal": 2, "instruction": "Head for the blue disc, please."})
    assert obs["instruction"] == "Head for the blue disc, please."
    assert env.unwrapped.goal == 2
    np.testing.assert_array_equal(obs["instruction_tokens"], tokenize("Head for the blue disc, please."))
    # the layout does not depend on the option (same seed, same layout)
    obs2, _ = env.reset(seed=1, options={"goal": 2})
    np.testing.assert_array_equal(obs["image"], obs2["image"])
    with pytest.raises(EnvError):
        env.reset(seed=1, options={"instruction": ""})
