"""Tiny-config smoke runs of `fearl train sft indoor` (SFT of the structured Module C, PPO on it frozen)."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")
pytest.importorskip("peft")

TINY = """
max_steps = 12
val_episodes = 1

[module_c.text]
backbone = "config"
hidden = 16
heads = 2
intermediate = 32

[module_c.vision]
image_size = 32
patch_size = 16
hidden = 16
layers = 1
heads = 2
intermediate = 32

[text]
epochs = 2

[vision]
layouts = 2
states_per_layout = 2
val_layouts = 1
epochs = 1

[warm]
episodes = 1
max_steps = 12
head_epochs = 2
head_spec_warmup = 0
head_spec_ramp = 1

[ppo]
total_timesteps = 32
n_envs = 1
n_steps = 32
batch_size = 32
n_epochs = 1

[certified]
samples = 8
steps_per_update = 1
"""


def test_sft_then_ppo_on_frozen_c(train_tiny):
    from fearl.nn.onnx_io import load_onnx
    from fearl.policy.deployed import DeployedPolicy
    from fearl.train.common import make_env
    from fearl.train.sft import SFTConfig, train_sft

    card, out = train_tiny(train_sft, SFTConfig, "indoor", TINY)
    t = card["training"]
    assert t["sft_text"]["held_out_instructions"] == 6 and t["sft_text"]["train_instructions"] == 18
    assert 0.0 <= t["sft_text"]["held_out_accuracy"] <= 1.0
    assert t["sft_vision"]["held_out_images"] == 2
    assert t["ppo_timesteps"] >= 32
    md = (out / "model_card.md").read_text()
    assert "SFT stages (held out)" in md and "for-all-z certificate" in md
    net = load_onnx(out / "module_s.onnx")
    assert (net.input_dim, net.output_dim) == (11 + 12, 3)
    env = make_env("fearl/IndoorNav-v0", max_steps=12)
    obs, _ = env.reset(seed=2)
    pol = DeployedPolicy(out)
    z = pol.context([obs])
    assert z.shape == (1, 12) and np.all(np.abs(z) <= 1.0)
    assert abs(z[0, :3].sum() - 1.0) < 1e-5  # the goal part is a distribution over the three goals


def test_structured_c_round_trip_and_layout(tmp_path):
    from fearl.policy.config import TextConfig, VisionConfig
    from fearl.policy.registry import load_module_c
    from fearl.policy.structured import StructuredCConfig, StructuredModuleC

    cfg = StructuredCConfig(text=TextConfig(backbone="config", hidden=16, heads=2, intermediate=32),
                            vision=VisionConfig(image_size=32, patch_size=16, hidden=16, layers=1, heads=2,
                                                intermediate=32))
    torch.manual_seed(0)
    mc = StructuredModuleC(cfg).eval()
    assert mc.lora_params > 0
    img = (torch.rand(2, 32, 32, 3) * 255).to(torch.uint8)
    z = mc(img, ["Go to the red region.", "Reach the blue goal region."])
    assert z.shape == (2, 12)
    mc.save(tmp_path / "c")
    back = load_module_c(tmp_path / "c")
    assert isinstance(back, StructuredModuleC)
    assert torch.allclose(back(img, ["Go to the red region.", "Reach the blue goal region."]), z, atol=1e-6)


def test_label_errors_units():
    from fearl.train.sft import label_errors

    t = np.zeros((1, 9), dtype=np.float32)
    p = t.copy()
    p[0, 6] = 1.0 / 3.0  # robot x off by 1 m
    p[0, 8] = 0.999  # yaw +179.8 deg vs 0 -> 179.8 deg
    t2 = t.copy()
    t2[0, 8] = -0.999  # -179.8 deg: the circular error to +179.8 is 0.36 deg
    e = label_errors(p, t2)
    assert abs(e["position_error_m"] - 1.0) < 1e-5
    assert e["yaw_error_deg"] < 0.5


def test_text_split_holds_templates_out():
    from fearl.train.sft import text_split

    train, test = text_split((6, 7))
    assert not {t for t, _ in train} & {t for t, _ in test}
    assert sorted({g for _, g in test}) == [0, 1, 2]
