"""The SmolVLM (VLA) Module C and `fearl train vla` on a tiny random-init SmolVLM config (no download)."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")
pytest.importorskip("peft")
pytest.importorskip("transformers")

TINY = """
total_timesteps = 32
n_envs = 1
n_steps = 32
batch_size = 16
n_epochs = 1
max_steps = 12
val_episodes = 1
env_image_size = 32
device = "cpu"

[certified]
samples = 8
steps_per_update = 1
"""


def test_vla_module_c_lora_targets_and_frozen_vision():
    from fearl.policy.vla import VLAConfig, VLAModuleC

    torch.manual_seed(0)
    m = VLAModuleC(VLAConfig())
    trainable = {n for n, p in m.named_parameters() if p.requires_grad}
    assert trainable and all("lora_" in n or n.startswith("adapter.") for n in trainable)
    lora_leaves = {n.split(".lora_")[0].rsplit(".", 1)[-1] for n in trainable if "lora_" in n}
    assert lora_leaves == {"q_proj", "k_proj", "v_proj", "o_proj"}
    assert all(".text_model." in f".{n}" for n in trainable if "lora_" in n)  # LM only, vision frozen
    lora = next(mod for n, mod in m.named_modules() if n.endswith("q_proj") and hasattr(mod, "r"))
    assert lora.r["default"] == 8 and lora.lora_alpha["default"] == 16
    img = (torch.rand(2, 40, 40, 3) * 255).to(torch.uint8)
    z = m(img, ["Go to the red region.", "Reach the blue goal region."])
    assert z.shape == (2, 16) and float(z.detach().abs().max()) < 1.0
    z.sum().backward()  # gradients reach the LoRA adapters (end to end)
    assert any(p.grad is not None and float(p.grad.abs().sum()) > 0 for n, p in m.named_parameters() if "lora_B" in n
               or "adapter" in n)
    # the instruction matters: different prompts, same image -> different z
    m.eval()
    with torch.no_grad():
        a = m(img[:1], ["Go to the red region."])
        b = m(img[:1], ["Go to the blue region."])
    assert not torch.allclose(a, b)


def test_vla_pipeline_end_to_end(train_tiny, tmp_path):
    from fearl.nn.onnx_io import load_onnx
    from fearl.policy.deployed import DeployedPolicy
    from fearl.train.common import make_env
    from fearl.train.vla import VLATrainConfig, train_vla

    card, _ = train_tiny(train_vla, VLATrainConfig, "indoor", TINY)
    t = card["training"]
    assert t["ppo_timesteps"] >= 32 and t["seconds_per_env_step"] > 0 and t["device"] == "cpu"
    assert "RANDOM-INIT" in (tmp_path / "out" / "model_card.md").read_text()
    net = load_onnx(tmp_path / "out" / "module_s.onnx")
    assert (net.input_dim, net.output_dim) == (11 + 16, 3)
    env = make_env("fearl/IndoorNav-v0", max_steps=12)
    obs, _ = env.reset(seed=4)
    pol = DeployedPolicy(tmp_path / "out")
    sc = pol.scores([obs])
    assert sc.shape == (1, 3) and np.isfinite(sc).all()


def test_device_resolution():
    from fearl.errors import ConfigError
    from fearl.train.vla import VLATrainConfig, resolve_device

    assert resolve_device("cpu") == "cpu"
    assert resolve_device("auto") in ("cpu", "cuda")
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError):
            resolve_device("cuda")
    with pytest.raises(ConfigError):
        VLATrainConfig(device="tpu")


def test_folder_backbone_missing_is_a_config_error(tmp_path):
    from fearl.errors import ConfigError
    from fearl.policy.vla import VLAConfig, VLAModuleC

    with pytest.raises(ConfigError):
        VLAModuleC(VLAConfig(backbone=str(tmp_path / "nope")))
