"""Tiny-config smoke runs of `fearl train sft indoor` (SFT of the structured Module C, PPO on it frozen)."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")
pytest.importorskip("peft")

TINY = """
max_steps = 12
val_episodes = 1

[module_c]
yaw = "cos_sin"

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
rounds = 1
round_episodes = 1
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
    rounds = t["module_s_warm_start"]["rounds"]  # DAgger of Module S on the frozen C
    assert [r["round"] for r in rounds] == [1] and rounds[0]["samples"] > 1
    assert t["module_s_warm_start"]["samples"] == rounds[0]["samples"]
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


def test_module_s_retrained_on_a_reused_module_c(train_tiny):
    """``module_c_from``: both SFT stages skipped, the earlier run's Module C reused unchanged."""
    from fearl.train.sft import SFTConfig, train_sft

    first, out1 = train_tiny(train_sft, SFTConfig, "indoor", TINY, out_name="first")
    toml = f'module_c_from = "{out1}"\n' + TINY.replace("[ppo]\ntotal_timesteps = 32", "[ppo]\ntotal_timesteps = 0")
    card, out2 = train_tiny(train_sft, SFTConfig, "indoor", toml, out_name="second")
    w1 = (out1 / "module_c" / "module_c.safetensors").read_bytes()
    assert (out2 / "module_c" / "module_c.safetensors").read_bytes() == w1
    t = card["training"]
    assert t["sft_text"]["from"] == str(out1) and t["sft_vision"]["held_out"] == first["training"]["sft_vision"]["held_out"]
    assert t["ppo_timesteps"] == 0 and (out2 / "module_s.onnx").exists()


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


def _tiny_structured(yaw):
    from fearl.policy.config import TextConfig, VisionConfig
    from fearl.policy.structured import StructuredCConfig, StructuredModuleC

    cfg = StructuredCConfig(text=TextConfig(backbone="config", hidden=16, heads=2, intermediate=32),
                            vision=VisionConfig(image_size=32, patch_size=16, hidden=16, layers=1, heads=2,
                                                intermediate=32), yaw=yaw)
    torch.manual_seed(0)
    return StructuredModuleC(cfg, lora=False).eval()


def test_cos_sin_yaw_reads_out_the_angle_and_has_no_jump_at_pi():
    import math

    mc = _tiny_structured("cos_sin")
    assert mc.vision_head.out_features == 10
    with torch.no_grad():
        mc.vision_head.weight.zero_()
        th = 2.5  # rad
        mc.vision_head.bias.copy_(torch.tensor([0.0] * 8 + [math.atanh(0.5 * math.cos(th)),
                                                            math.atanh(0.5 * math.sin(th))]))
    img = torch.zeros(1, 32, 32, 3, dtype=torch.uint8)
    lab = mc.labels(img).detach()
    assert lab.shape == (1, 9) and abs(float(lab[0, 8]) - th / math.pi) < 1e-5
    # the target yaw/pi = 0.999 and -0.999 are 0.36 degrees apart: cos_sin's loss barely differs,
    # the angle head's target jumps from +1 to -1
    t_pos, t_neg = torch.zeros(1, 9), torch.zeros(1, 9)
    t_pos[0, 8], t_neg[0, 8] = 0.999, -0.999
    with torch.no_grad():
        d_cs = abs(float(mc.label_loss(img, t_pos)) - float(mc.label_loss(img, t_neg)))
        angle = _tiny_structured("angle")
        angle.vision_head.weight.zero_()
        angle.vision_head.bias.copy_(torch.tensor([0.0] * 8 + [math.atanh(0.9)]))  # predicts yaw/pi = 0.9
        d_angle = abs(float(angle.label_loss(img, t_pos)) - float(angle.label_loss(img, t_neg)))
    assert d_cs < 1e-3 and d_angle > 1e-2


def test_structured_config_rejects_an_unknown_yaw_encoding():
    from fearl.errors import ConfigError
    from fearl.policy.structured import StructuredCConfig

    with pytest.raises(ConfigError, match="yaw"):
        StructuredCConfig(yaw="degrees")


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
