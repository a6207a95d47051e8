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


def test_token_readout_background_pixels_and_added_condition(tiny_cfg, images, tmp_path):
    import dataclasses

    vis = dataclasses.replace(tiny_cfg.vision, pixels="background", readout="tokens", condition="token+add")
    cfg = dataclasses.replace(tiny_cfg, vision=vis)
    torch.manual_seed(0)
    mc = ModuleC(cfg).eval()
    assert mc.vision.dim == 16 * (96 // 16) ** 2  # every patch token's output, flattened
    with torch.no_grad():
        z, aux = mc.forward_aux(images, ["go to red"] * 4)
        # a uniform shift of every pixel is the background moving: the median subtraction removes it
        shifted = (images.int() // 2 + 40).to(torch.uint8)
        h1 = mc.encode(shifted, ["go to red"] * 4)
        h2 = mc.encode((shifted.int() + 30).to(torch.uint8), ["go to red"] * 4)
    assert z.shape == (4, 8) and aux.shape == (4, 3)
    assert torch.allclose(h1, h2, atol=1e-4)
    # the readout keeps where things are: moving one bright square changes the features
    img = torch.zeros(1, 96, 96, 3, dtype=torch.uint8)
    a, b = img.clone(), img.clone()
    a[0, 4:12, 4:12] = 255
    b[0, 60:68, 60:68] = 255
    with torch.no_grad():
        fa, fb = mc.encode(a, ["x"]), mc.encode(b, ["x"])
    assert not torch.allclose(fa, fb)
    # the config round-trips through the saved folder
    mc.save(tmp_path / "c")
    again = ModuleC.load(tmp_path / "c")
    assert again.cfg.vision == vis
    with torch.no_grad():
        assert torch.equal(again(images, ["go to red"] * 4), mc(images, ["go to red"] * 4))


@pytest.mark.parametrize("field,value", [("pixels", "raw"), ("readout", "mean"), ("condition", "film")])
def test_vision_config_rejects_unknown_modes(field, value):
    import dataclasses

    from fearl.policy.config import VisionConfig

    with pytest.raises(ConfigError, match=field):
        dataclasses.replace(VisionConfig(), **{field: value})


def test_aux_head_on_z_reads_the_context(tiny_cfg, images):
    import dataclasses

    cfg = dataclasses.replace(tiny_cfg, aux_input="z")
    torch.manual_seed(0)
    mc = ModuleC(cfg).eval()
    assert mc.aux.in_features == cfg.d_c
    with torch.no_grad():
        z, aux = mc.forward_aux(images, ["go to red"] * 4)
        assert torch.allclose(aux, mc.aux(z))
    # its gradient reaches the adapter that makes z, and through z only
    z, aux = mc.forward_aux(images, ["go to red"] * 4)
    aux.sum().backward()
    assert mc.adapter.weight.grad is not None and float(mc.adapter.weight.grad.abs().sum()) > 0
    with pytest.raises(ConfigError):
        dataclasses.replace(tiny_cfg, aux_input="w")


def test_load_refuses_weights_that_are_not_the_recorded_ones(tiny_cfg, tmp_path):
    """``module_c.json`` records ``weights_sha256``, but ``load`` never compared it with the file: another
    Module C's weights (same architecture) dropped into a deployed folder ran silently under its card and
    certificate.  Now a mismatch is refused; a folder without the field still loads."""
    import json
    import shutil

    from fearl.policy.module_c import CONFIG_FILE, WEIGHTS_FILE

    torch.manual_seed(0)
    ModuleC(tiny_cfg).save(tmp_path / "a")
    torch.manual_seed(1)
    ModuleC(tiny_cfg).save(tmp_path / "b")
    ModuleC.load(tmp_path / "a")  # untouched: loads
    shutil.copy(tmp_path / "b" / WEIGHTS_FILE, tmp_path / "a" / WEIGHTS_FILE)  # swapped weights, same shapes
    with pytest.raises(ConfigError, match="weights_sha256"):
        ModuleC.load(tmp_path / "a")
    # one byte of one tensor altered (the header still parses)
    w = bytearray((tmp_path / "b" / WEIGHTS_FILE).read_bytes())
    w[-1] ^= 0x01
    (tmp_path / "b" / WEIGHTS_FILE).write_bytes(bytes(w))
    with pytest.raises(ConfigError, match="weights_sha256"):
        ModuleC.load(tmp_path / "b")
    # a config that records no digest (older folders) is read unchecked
    meta = json.loads((tmp_path / "a" / CONFIG_FILE).read_text())
    del meta["weights_sha256"]
    (tmp_path / "a" / CONFIG_FILE).write_text(json.dumps(meta))
    ModuleC.load(tmp_path / "a")


def test_structured_and_vla_loads_refuse_weights_that_are_not_the_recorded_ones(tmp_path):
    """The same check for the other two Module C kinds (loaded through :func:`load_module_c`)."""
    from fearl.policy.config import TextConfig, VisionConfig
    from fearl.policy.module_c import WEIGHTS_FILE
    from fearl.policy.registry import load_module_c
    from fearl.policy.structured import StructuredCConfig, StructuredModuleC
    from fearl.policy.vla import VLAConfig, VLAModuleC

    cfg = StructuredCConfig(layout="playground_plan", vision_head="keypoints",
                            text=TextConfig(backbone="config", hidden=16, heads=2, intermediate=32),
                            vision=VisionConfig(image_size=96, patch_size=24, hidden=16, layers=1, heads=2,
                                                intermediate=32, readout="tokens"))
    torch.manual_seed(0)
    StructuredModuleC(cfg, lora=False).save(tmp_path / "s")
    VLAModuleC(VLAConfig()).save(tmp_path / "v")
    for name in ("s", "v"):
        load_module_c(tmp_path / name)  # untouched: loads
        f = tmp_path / name / WEIGHTS_FILE
        w = bytearray(f.read_bytes())
        w[-1] ^= 0x01
        f.write_bytes(bytes(w))
        with pytest.raises(ConfigError, match="weights_sha256"):
            load_module_c(tmp_path / name)
