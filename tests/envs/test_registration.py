import subprocess
import sys

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

import fearl.envs  # noqa: E402
from fearl.envs import ENV_IDS  # noqa: E402
from fearl.envs.wrappers import NoText, PrivilegedContext  # noqa: E402
from fearl.errors import EnvError  # noqa: E402

EXPECTED = {
    "fearl/Playground-v0": ("fearl.envs.playground:PlaygroundEnv", 500, {}),
    "fearl/IndoorNav-v0": ("fearl.envs.indoor:IndoorNavEnv", 500, {}),
    "fearl/IndoorNavMapless-v0": ("fearl.envs.indoor:IndoorNavEnv", 500, {"mapless": True}),
    "fearl/OutdoorNav-v0": ("fearl.envs.outdoor:OutdoorNavEnv", 40, {}),
}


def test_all_ids_registered_lazily():
    assert set(ENV_IDS) == set(EXPECTED)
    for env_id, (entry, steps, kwargs) in EXPECTED.items():
        spec = gym.spec(env_id)
        assert spec.entry_point == entry and spec.max_episode_steps == steps and spec.kwargs == kwargs
    assert fearl.envs.register_envs() is True  # idempotent


@pytest.mark.parametrize("env_id", sorted(EXPECTED))
def test_check_env(env_id):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(env_id, render_mode="rgb_array")
    try:
        check_env(env.unwrapped, skip_render_check=False)
        obs, info = env.reset(seed=0)
        space = env.observation_space
        assert isinstance(space, gym.spaces.Dict)
        assert {"instruction", "instruction_tokens", "safety"} <= set(space.spaces)
        assert ("image" in space.spaces) == (env_id != "fearl/IndoorNavMapless-v0")
        assert space["safety"].dtype == np.float32 and space["instruction_tokens"].dtype == np.int64
        assert env.metadata["render_fps"] > 0
        for k in ("success", "collision", "out_of_bounds", "spec_violations", "cost", "s", "goal", "privileged"):
            assert k in info, (env_id, k)
        z = env.unwrapped.privileged_context()
        assert np.all(np.abs(z) <= 1)
    finally:
        env.close()


@pytest.mark.parametrize("env_id", sorted(EXPECTED))
def test_wrappers(env_id):
    env = NoText(gym.make(env_id))
    obs, _ = env.reset(seed=1)
    assert "instruction" not in obs and "instruction" not in env.observation_space.spaces
    assert env.observation_space.contains(obs)
    obs, *_ = env.step(0)
    assert env.observation_space.contains(obs)
    env = PrivilegedContext(env)
    obs, _ = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    np.testing.assert_allclose(obs["context"], env.unwrapped.privileged_context().astype(np.float32))
    with pytest.raises(EnvError):
        NoText(NoText(gym.make(env_id)))


def test_cli_module_does_not_pull_gymnasium():
    # `fearl verify` loads every CLI module: `fearl envs` must import gymnasium only when run.
    # (Importing the fearl.envs package itself registers the ids, which needs gymnasium.)
    code = (
        "import sys, fearl, fearl.cli.envs_cmd;"
        "bad=[m for m in ('gymnasium','torch','mujoco') if m in sys.modules];"
        "assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
