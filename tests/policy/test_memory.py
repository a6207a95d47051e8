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


def test_last_proposal_must_be_a_count():
    for bad in (-1, True, 2.0):
        with pytest.raises(ConfigError, match="last_proposal"):
            dataclasses.replace(cfg(1.0), last_proposal=bad)
    assert has_memory(ModuleC(dataclasses.replace(cfg(1.0), last_proposal=4)))


def test_last_proposal_is_read_from_the_previous_step_of_the_same_episode(images):
    """z reads the one-hot of the previous step's argmax (zeros at an episode's first step), per episode."""
    torch.manual_seed(0)
    mc = ModuleC(cfg(1.0)).eval()
    o = obs(images, 0, (0.2, 0.3))
    z_plain = context(mc, [o])
    mc.with_last_proposal(4)
    assert mc.feature_dim == mc.vision.dim + 4 and mc.adapter.in_features == mc.feature_dim
    np.testing.assert_allclose(context(mc, [o]), z_plain, rtol=0, atol=1e-6)  # zero columns: z unchanged
    with torch.no_grad():
        mc.adapter.weight[:, -4:] = torch.randn(8, 4)
    mem = EpisodeMemory(mc)
    z0 = mem.context([o, o], ["a", "b"])
    np.testing.assert_allclose(z0[0], context(mc, [o])[0], rtol=0, atol=1e-6)  # first step: no proposal yet
    mem.propose(["a", "b"], np.array([[0.0, 0, 3, 1], [5.0, 0, 0, 0]]))  # a proposed 2, b proposed 0
    z1 = mem.context([o, o], ["a", "b"])
    with torch.no_grad():
        from fearl.policy.acting import batch_obs

        h = mc.encode(*batch_obs([o]))
        for row, a in ((0, 2), (1, 0)):
            hh = h.clone()
            hh[0, -4 + a] = 1.0
            np.testing.assert_allclose(z1[row], torch.tanh(mc.adapter(hh))[0].double().numpy(), rtol=0, atol=1e-6)
    assert not np.allclose(z1[0], z1[1])
    # the acting helper records its own argmax: the next call reads it
    head = torch.nn.Linear(2 + 8, 4)
    mem2 = EpisodeMemory(mc)
    sc = scores(mc, head, [o], mem2, ["e"])
    assert mem2._last == {"e": int(np.argmax(sc[0]))}
    with pytest.raises(ValueError, match="scores of shape"):
        mem2.propose(["e"], np.zeros((1, 3)))


def test_a_module_c_reading_the_last_proposal_saves_and_loads(tmp_path):
    from fearl.policy.module_c import ModuleC as MC

    torch.manual_seed(0)
    mc = ModuleC(cfg(1.0)).with_last_proposal(4)
    mc.save(tmp_path / "c")
    back = MC.load(tmp_path / "c")
    assert back.cfg.last_proposal == 4 and back.adapter.in_features == mc.feature_dim
    with pytest.raises(ConfigError, match="already"):
        back.with_last_proposal(4)
