import pytest
import torch

from fearl.errors import ConfigError
from fearl.policy.config import LoRASettings
from fearl.policy.lora import attention_targets
from fearl.policy.module_c import ModuleC


def test_context_is_bounded_and_shaped(tiny_cfg, images):
    mc = ModuleC(tiny_cfg).eval()
    with torch.no_grad():
        z, aux = mc.forward_aux(images, ["go to red", "go to blue", "go to red", "go to green"])
    assert z.shape == (4, 8) and aux.shape == (4, 3)
    assert float(z.abs().max()) <= 1.0


def test_instruction_changes_z(tiny_cfg, images):
    torch.manual_seed(0)
    mc = ModuleC(tiny_cfg).eval()
    img = images[:1].repeat(2, 1, 1, 1)
    with torch.no_grad():
        z = mc(img, ["go to the red goal", "go to the blue goal"])
    assert not torch.allclose(z[0], z[1])


def test_lora_targets_are_the_real_module_names(tiny_cfg):
    mc = ModuleC(tiny_cfg)
    assert attention_targets(mc.text.model) == ["key", "query", "value"]
    assert attention_targets(mc.vision.vit) == ["k_proj", "o_proj", "q_proj", "v_proj"]
    n = mc.add_lora(LoRASettings())
    assert n["text"] > 0 and n["vision"] > 0
    trainable = {k for k, p in mc.named_parameters() if p.requires_grad}
    assert all("lora_" in k for k in trainable if k.startswith(("text.model", "vision.vit")))
    assert "adapter.weight" in trainable and "vision.cond.weight" in trainable
    with pytest.raises(ConfigError):
        mc.add_lora(LoRASettings())


def test_save_load_roundtrip(tiny_cfg, images, tmp_path):
    torch.manual_seed(0)
    mc = ModuleC(tiny_cfg)
    mc.add_lora(LoRASettings())
    with torch.no_grad():  # make the adapters non-trivial
        for k, p in mc.named_parameters():
            if "lora_B" in k:
                p.normal_(0, 0.1)
    mc.eval()
    texts = ["go to red", "go to blue", "go to red", "go to green"]
    with torch.no_grad():
        z = mc(images, texts)
    mc.save(tmp_path / "c")
    back = ModuleC.load(tmp_path / "c")
    with torch.no_grad():
        torch.testing.assert_close(back(images, texts), z)


def test_load_rejects_a_non_folder(tmp_path):
    with pytest.raises(ConfigError):
        ModuleC.load(tmp_path)
