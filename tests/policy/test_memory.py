"""Module C with memory over an episode (``ModuleCConfig.memory``, fearl.policy.memory)."""

import dataclasses

import numpy as np
import pytest
import torch

from fearl.errors import ConfigError
from fearl.policy.acting import context, scores
from fearl.policy.config import ModuleCConfig, TextConfig, VisionConfig
from fearl.policy.memory import EpisodeMemory, episode_memory, has_memory
from fearl.policy.module_c import ModuleC


def cfg(memory: float) -> ModuleCConfig:
    return ModuleCConfig(d_c=8, text=TextConfig(backbone="config", hidden=16, layers=1, heads=2, intermediate=32),
                         vision=VisionConfig(hidden=16, layers=1, heads=2, intermediate=32, patch_size=16, ego=16,
                                             ego_patch=8), memory=memory)


def obs(images, k: int, xy) -> dict:
    return {"image": images[k].numpy(), "instruction": "go to the red circle", "safety": np.asarray(xy, np.float32)}


def test_memory_must_lie_in_0_1():
    for bad in (-0.1, 1.5, True, "0"):
        with pytest.raises(ConfigError, match="memory"):
            cfg(bad)
    assert not has_memory(ModuleC(cfg(1.0))) and has_memory(ModuleC(cfg(0.0)))


def test_without_memory_it_is_the_plain_module_c(images):
    torch.manual_seed(0)
    mc = ModuleC(cfg(1.0)).eval()
    o = [obs(images, 0, (0.2, 0.3)), obs(images, 1, (0.6, 0.5))]
    np.testing.assert_array_equal(EpisodeMemory(mc).context(o, ["a", "b"]), context(mc, o))
    assert episode_memory(mc) is None


def test_memory_0_reads_the_scene_once_and_the_agent_view_every_step(images):
    torch.manual_seed(0)
    mc = ModuleC(cfg(0.0)).eval()
    mem = EpisodeMemory(mc)
    first, later = obs(images, 0, (0.2, 0.3)), obs(images, 1, (0.6, 0.5))  # another frame, the agent moved
    z0 = mem.context([first], ["ep"])
    z1 = mem.context([later], ["ep"])
    with torch.no_grad():
        from fearl.policy.acting import batch_obs

        h0 = mc.encode(*batch_obs([first]))
        h1 = mc.encode(*batch_obs([later]))
        n = mc.vision.whole_dim
        assert 0 < n < h0.shape[1]  # whole-image features first, then the agent-centred view's
        want = torch.tanh(mc.adapter(torch.cat([h0[:, :n], h1[:, n:]], 1))).double().numpy()
    np.testing.assert_allclose(z1, want, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(z0, context(mc, [first]))  # an episode's first frame: no memory yet
    assert not np.allclose(z1, context(mc, [later]))  # the memoryless z differs
    # a new key is a new episode; an episode missing from a call is forgotten
    np.testing.assert_array_equal(mem.context([later], ["new"]), context(mc, [later]))
    np.testing.assert_array_equal(mem.context([later], ["ep"]), context(mc, [later]))


def test_running_average(images):
    torch.manual_seed(0)
    mc = ModuleC(cfg(0.25)).eval()
    mem = EpisodeMemory(mc)
    a, b = obs(images, 0, (0.2, 0.3)), obs(images, 1, (0.2, 0.3))
    mem.context([a], [0])
    z = mem.context([b], [0])
    from fearl.policy.acting import batch_obs

    with torch.no_grad():
        ha, hb = mc.encode(*batch_obs([a])), mc.encode(*batch_obs([b]))
        n = mc.vision.whole_dim
        mix = torch.cat([0.25 * hb[:, :n] + 0.75 * ha[:, :n], hb[:, n:]], 1)
        np.testing.assert_allclose(z, torch.tanh(mc.adapter(mix)).double().numpy(), atol=1e-6)


def test_scores_with_memory_and_deployed_policy(images, tmp_path):
    from fearl.policy.deployed import DeployedPolicy
    from fearl.policy.module_s import ModuleS, export_onnx

    torch.manual_seed(0)
    mc = ModuleC(cfg(0.0)).eval()
    head = ModuleS(2 + 8, n_actions=4).eval()
    o1, o2 = obs(images, 0, (0.2, 0.3)), obs(images, 1, (0.6, 0.5))
    mem = episode_memory(mc)
    scores(mc, head, [o1], mem)
    with_mem = scores(mc, head, [o2], mem)
    assert not np.allclose(with_mem, scores(mc, head, [o2]))
    # the shipped form: module_c/ + module_s.onnx; keys name the episodes
    mc.save(tmp_path / "pol" / "module_c")
    export_onnx(head, tmp_path / "pol" / "module_s.onnx")
    pol = DeployedPolicy(tmp_path / "pol")
    assert pol.memory is not None
    pol.scores([o1], [("run", 0)])
    np.testing.assert_allclose(pol.scores([o2], [("run", 0)]), with_mem, atol=1e-5)
    np.testing.assert_allclose(pol.scores([o2]), scores(mc, head, [o2]), atol=1e-5)  # no keys: no memory
    loaded = ModuleC.load(tmp_path / "pol" / "module_c")
    assert loaded.cfg.memory == 0.0 and dataclasses.asdict(loaded.cfg) == dataclasses.asdict(mc.cfg)
