"""``fearl train head``: DAgger of Module S alone on a shipped, frozen Module C (fearl.train.head)."""

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")

from fearl.errors import ConfigError  # noqa: E402

PLAYGROUND = Path(__file__).resolve().parents[2] / "models" / "playground"

TINY = f"""
policy = "{PLAYGROUND}"
episodes = 2
rounds = 1
round_episodes = 2
val_episodes = 2
max_steps = 15
val_max_steps = 20
head_epochs = 2
[certified]
samples = 8
final_steps = 5
"""


def test_head_dagger_smoke_and_determinism(train_tiny):
    from fearl.nn.onnx_io import load_onnx
    from fearl.policy.deployed import DeployedPolicy
    from fearl.train.head import HeadConfig, train_head

    card, out = train_tiny(train_head, HeadConfig, "playground", TINY, "a")
    assert card["training"]["procedure"] == "head"
    assert 0 < card["training"]["dagger"]["samples"] <= 2 * 15 + 2 * 15
    src, new = load_onnx(PLAYGROUND / "module_s.onnx"), load_onnx(out / "module_s.onnx")
    assert (new.input_dim, new.hidden_sizes, new.output_dim) == (src.input_dim, src.hidden_sizes, src.output_dim)
    # Module C is kept as it was: same weights
    shipped = json.loads((PLAYGROUND / "model_card.json").read_text())
    assert card["module_c"]["weights_sha256"] == shipped["module_c"]["weights_sha256"]
    pol = DeployedPolicy(out)
    assert pol.memory is not None  # memory = 0 travels with Module C
    assert (out / "training_curve.png").is_file() and (out / "train_config.toml").read_text() == TINY
    _, out_b = train_tiny(train_head, HeadConfig, "playground", TINY, "b")
    assert (out / "module_s.onnx").read_bytes() == (out_b / "module_s.onnx").read_bytes()


def test_the_buffer_holds_z_as_deployed_with_memory():
    """States are recorded with the z of the deployed Module C, i.e. with its episode memory."""
    from fearl.envs.experts import expert_for
    from fearl.policy.deployed import DeployedPolicy
    from fearl.policy.module_s import from_network
    from fearl.train.common import make_env
    from fearl.train.head import DeployedBuffer, rollout

    pol = DeployedPolicy(PLAYGROUND)
    env = make_env("fearl/Playground-v0", max_steps=50)
    ex = expert_for(env, clearance=20)
    buf = DeployedBuffer()
    rollout(env, seed=7, module_c=pol.module_c, head=from_network(pol.module_s), expert=lambda e: ex.act(e.unwrapped),
            expert_set=lambda e: ex.action_set(e.unwrapped), beta=1.0, rng=np.random.default_rng(0),
            max_steps=6, buffer=buf)
    # replay the same (expert) episode through the deployed policy with one episode key
    obs, _ = env.reset(seed=7)
    x = buf.x(pol.module_c.adapter).numpy()
    for t in range(len(buf)):
        z = pol.context([obs], ["ep"])[0]
        assert np.allclose(x[t, pol.d_s:], z, atol=1e-6)
        assert np.allclose(x[t, : pol.d_s], obs["safety"], atol=1e-6)
        obs, *_ = env.step(buf.a[t])
    memoryless = pol.context([obs], None)[0]  # a later frame read alone differs from the remembered one
    assert not np.allclose(memoryless, pol.context([obs], ["ep"])[0], atol=1e-6)


def test_adapter_training_changes_module_c_only_in_its_adapter(train_tiny):
    import torch

    from fearl.policy.registry import load_module_c
    from fearl.train.head import HeadConfig, train_head

    # init = "fresh": the starting head is no candidate, so a trained adapter is kept
    toml = TINY.replace("[certified]", 'init = "fresh"\nadapter = true\nadapter_lr = 1e-2\n[certified]')
    card, out = train_tiny(train_head, HeadConfig, "playground", toml, "c")
    assert card["training"]["module_c_changed"].startswith("adapter")
    old, new = load_module_c(PLAYGROUND / "module_c"), load_module_c(out / "module_c")
    so, sn = old.state_dict(), new.state_dict()
    changed = {k for k in so if not torch.equal(so[k], sn[k])}
    assert changed and all(k.startswith("adapter.") for k in changed), changed


def test_from_network_reproduces_the_onnx_head():
    import torch

    from fearl.nn.onnx_io import load_onnx
    from fearl.policy.module_s import from_network

    net = load_onnx(PLAYGROUND / "module_s.onnx")
    x = np.random.default_rng(0).uniform(-1, 1, (64, net.input_dim))
    with torch.no_grad():
        y = from_network(net)(torch.from_numpy(x).float()).double().numpy()
    assert np.allclose(y, net.forward(x), atol=1e-5)


def test_head_config_errors_are_listed_together():
    from fearl.train.head import HeadConfig

    with pytest.raises(ConfigError) as e:
        HeadConfig(init="warm", beta=2.0, labels="sets")
    msg = str(e.value)
    assert "policy" in msg and "init" in msg and "beta" in msg and "labels" in msg


def test_head_refuses_to_overwrite_its_source(tmp_path):
    import shutil

    from fearl.train.head import HeadConfig, train_head

    src = tmp_path / "pol"
    shutil.copytree(PLAYGROUND / "module_c", src / "module_c")
    shutil.copy(PLAYGROUND / "module_s.onnx", src / "module_s.onnx")
    with pytest.raises(ConfigError, match="policy folder being refined"):
        train_head("playground", HeadConfig(policy=str(src)), src, log=lambda m: None)



def test_last_proposal_head_run_grows_the_adapter_and_acts_with_it(train_tiny):
    """``last_proposal = true``: the saved Module C reads the previous proposal; the deployed policy remembers it."""
    from fearl.policy.deployed import DeployedPolicy
    from fearl.train.head import HeadConfig, train_head

    toml = TINY.replace("[certified]", 'init = "fresh"\nadapter = true\nadapter_lr = 1e-2\nlast_proposal = true\n'
                                       'feature_shuffle = 0.5\n[certified]')
    card, out = train_tiny(train_head, HeadConfig, "playground", toml, "lp")
    assert "previous proposal" in card["training"]["module_c_changed"]
    pol = DeployedPolicy(out)
    assert pol.module_c.cfg.last_proposal == 4 and pol.memory is not None
    from fearl.train.common import make_env

    env = make_env("fearl/Playground-v0", max_steps=50)
    o, _ = env.reset(seed=3)
    sc = pol.scores([o], ["ep"])
    assert pol.memory._last == {"ep": int(np.argmax(sc[0]))}
    with pytest.raises(ConfigError, match="needs adapter"):
        HeadConfig(policy="x", last_proposal=True)
    with pytest.raises(ConfigError, match="feature_shuffle"):
        HeadConfig(policy="x", feature_shuffle=0.3)
    with pytest.raises(ConfigError, match="feature_shuffle"):
        HeadConfig(policy="x", adapter=True, feature_shuffle=1.0)
    with pytest.raises(ConfigError, match="not_reverse' needs"):
        HeadConfig(policy="x", adapter=True, last_proposal=True, shuffle_labels="not_reverse")
    with pytest.raises(ConfigError, match="shuffle_labels must"):
        HeadConfig(policy="x", shuffle_labels="reverse")


def test_collecting_remembers_the_executed_action():
    """With last_proposal, the features of step t+1 end with the one-hot of the action executed at step t (the
    expert's here, beta = 1), and the first step's with zeros."""
    from fearl.envs.experts import expert_for
    from fearl.policy.deployed import DeployedPolicy
    from fearl.policy.module_s import from_network
    from fearl.train.common import make_env
    from fearl.train.head import DeployedBuffer, rollout

    pol = DeployedPolicy(PLAYGROUND)
    mc = pol.module_c.with_last_proposal(4)
    env = make_env("fearl/Playground-v0", max_steps=50)
    ex = expert_for(env, clearance=20)
    buf = DeployedBuffer()
    rollout(env, seed=7, module_c=mc, head=from_network(pol.module_s), expert=lambda e: ex.act(e.unwrapped),
            expert_set=lambda e: ex.action_set(e.unwrapped), beta=1.0, rng=np.random.default_rng(0),
            max_steps=6, buffer=buf)
    tail = np.stack(buf.h)[:, -4:]
    assert len(buf) == 6 and not tail[0].any()
    np.testing.assert_array_equal(tail[1:], np.eye(4, dtype=np.float32)[buf.a[:-1]])


def test_shuffled_samples_learn_not_to_undo_the_remembered_action():
    """``h_allowed``: a sample whose features were shuffled is labelled "anything but the reverse of its
    remembered action", so the head learns that rule from the kept columns. Here every sample's own label
    IS the reverse, so the head follows ``h_allowed`` only where it is applied (and copies the labels without it)."""
    import torch

    from fearl.envs.playground import REVERSE_ACTIONS
    from fearl.policy.module_s import ModuleS
    from fearl.train.imitation import ImitationConfig, fit_head_cached

    assert REVERSE_ACTIONS == (1, 0, 3, 2)
    allowed = ~torch.eye(4, dtype=torch.bool)[list(REVERSE_ACTIONS)]
    n, d_s, d_h = 512, 2, 3
    g = torch.Generator().manual_seed(0)
    prev = torch.randint(0, 4, (n,), generator=g)
    h = torch.cat([torch.randn(n, d_h, generator=g), torch.nn.functional.one_hot(prev, 4).float()], 1)
    s = torch.rand(n, d_s, generator=g)
    rev = torch.tensor(REVERSE_ACTIONS)[prev]
    sets = torch.nn.functional.one_hot(rev, 4).bool()
    cfg = ImitationConfig(head_epochs=60, head_lr=1e-2, labels="set")

    def greedy_reverses(h_allowed):
        torch.manual_seed(0)
        head = ModuleS(d_s + 4, (32, 32), 4)
        adapter = torch.nn.Linear(d_h + 4, 4)
        fit_head_cached(head, s, rev, sets, cfg=cfg, cert=None, g=torch.Generator().manual_seed(1), log=lambda m: None,
                        stage="t", history=[], t0=0.0, adapter=adapter, h=h, adapter_lr=1e-2, h_shuffle=0.9,
                        h_keep=4, h_allowed=h_allowed)
        with torch.no_grad():
            a = head(torch.cat([s, torch.tanh(adapter(h))], 1)).argmax(1)
        return float((a == rev).float().mean())

    assert greedy_reverses(None) > 0.9  # own labels: the head copies them (undoes its move)
    assert greedy_reverses(allowed) < 0.1  # shuffled rows labelled "not the reverse" outweigh them
