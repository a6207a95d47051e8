import numpy as np
import pytest
import torch

pytest.importorskip("stable_baselines3")
gym = pytest.importorskip("gymnasium")


def _model(tiny_cfg):
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    import fearl.envs  # noqa: F401
    from fearl.policy.module_c import ModuleC
    from fearl.policy.sb3 import SB3Observation, policy_kwargs

    torch.manual_seed(0)
    mc = ModuleC(tiny_cfg)
    before = {k: v.clone() for k, v in mc.state_dict().items()}
    venv = make_vec_env(lambda: SB3Observation(gym.make("fearl/Playground-v0")), n_envs=2, seed=0)
    model = PPO("MultiInputPolicy", venv, n_steps=8, batch_size=16, policy_kwargs=policy_kwargs(mc), device="cpu")
    return model, mc, before, venv


def test_ppo_construction_keeps_module_c_weights(tiny_cfg):
    """Regression: SB3's ortho_init re-initialised every Linear of the extractor (pretrained backbones)."""
    model, mc, before, _ = _model(tiny_cfg)
    assert model.policy.features_extractor.module_c is mc
    after = mc.state_dict()
    changed = [k for k in before if not torch.equal(before[k], after[k])]
    assert changed == []


def test_policy_head_is_module_s_and_exports(tiny_cfg, tmp_path):
    from fearl.nn.onnx_io import load_onnx
    from fearl.policy.module_s import export_onnx
    from fearl.policy.sb3 import module_s_of

    model, mc, _, venv = _model(tiny_cfg)
    obs = venv.reset()
    obs_t, _ = model.policy.obs_to_tensor(obs)
    model.policy.set_training_mode(False)
    with torch.no_grad():
        logits = model.policy.get_distribution(obs_t).distribution.logits
        x = model.policy.extract_features(obs_t)
    assert x.shape == (2, 2 + 8)
    torch.testing.assert_close(x[:, :2], obs_t["safety"])
    head = module_s_of(model.policy)
    net = load_onnx(export_onnx(head, tmp_path / "s.onnx"))
    got = net.forward(x.double().numpy())
    # Categorical logits are normalised log-probabilities: compare up to a per-row constant
    ref = logits.double().numpy()
    np.testing.assert_allclose(got - got.max(1, keepdims=True), ref - ref.max(1, keepdims=True), atol=1e-5)


def test_texts_from_tokens_roundtrip():
    from fearl.envs.text import tokenize
    from fearl.policy.sb3 import texts_from_tokens
    from fearl.policy.text import normalise

    texts = ["Move to the red circle labeled 0.", "Go toward the blue goal with the digit 2."] * 3
    toks = torch.from_numpy(np.stack([tokenize(t) for t in texts])).float()
    assert texts_from_tokens(toks) == [normalise(t) for t in texts]


def test_extractor_passes_s_to_an_agent_centred_module_c(tiny_cfg):
    """The SB3 features extractor gives Module C the sensors (the ego view crops around s)."""
    import dataclasses

    cfg = dataclasses.replace(tiny_cfg, vision=dataclasses.replace(tiny_cfg.vision, ego=16, ego_patch=8))
    model, mc, _, venv = _model(cfg)
    assert mc.reads_s
    obs_t, _ = model.policy.obs_to_tensor(venv.reset())
    with torch.no_grad():
        x = model.policy.extract_features(obs_t)
        moved = dict(obs_t, safety=1.0 - obs_t["safety"])
        x2 = model.policy.extract_features(moved)
    assert x.shape == (2, 2 + 8)
    assert not torch.allclose(x[:, 2:], x2[:, 2:])  # same image, other s: other z
