"""The agent-centred view of the ViT Module C (``VisionConfig.ego``)."""

import pytest
import torch

from fearl.errors import ConfigError
from fearl.policy.config import ModuleCConfig, TextConfig, VisionConfig
from fearl.policy.module_c import ModuleC
from fearl.policy.vision import OUTSIDE, agent_crop


def ego_cfg(**kw):
    return ModuleCConfig(d_c=8, text=TextConfig(backbone="config", hidden=16, layers=1, heads=2, intermediate=32),
                         vision=VisionConfig(hidden=16, layers=1, heads=2, intermediate=32, patch_size=16, ego=16,
                                             ego_patch=8, **kw), aux_dim=3)


def test_crop_is_centred_on_the_agent_with_y_up():
    img = torch.zeros(1, 3, 96, 96)
    img[0, :, 10, 70] = 1.0  # row 10 = near the top = large y; column 70 = large x
    xy = torch.tensor([[(70 + 0.5) / 96, 1 - (10 + 0.5) / 96]])
    out = agent_crop(img, xy, size=8, crop=8 / 96)  # 8 px crop at 1 px per px
    assert out.shape == (1, 3, 8, 8)
    assert float(out[0, 0].max()) > 0.2
    r, c = divmod(int(out[0, 0].argmax()), 8)
    assert {r, c} <= {3, 4}  # the marked pixel sits at the centre


def test_crop_beyond_the_image_reads_outside():
    img = torch.zeros(1, 3, 96, 96)
    out = agent_crop(img, torch.tensor([[0.0, 1.0]]), size=8, crop=0.5)  # agent in the top-left corner
    assert float(out[0, 0, 0, 0]) == pytest.approx(OUTSIDE)  # up-left of the corner is outside
    assert float(out[0, 0, -1, -1]) == pytest.approx(0.0)  # down-right is inside


def test_ego_module_c_needs_and_reads_s(images):
    torch.manual_seed(0)
    mc = ModuleC(ego_cfg()).eval()
    assert mc.reads_s and not ModuleC(ModuleCConfig(text=ego_cfg().text, vision=VisionConfig(
        hidden=16, layers=1, heads=2, intermediate=32, patch_size=16), d_c=8)).reads_s
    texts = ["go to red"] * 4
    with pytest.raises(ConfigError, match="needs s"):
        mc(images, texts)
    s1, s2 = torch.full((4, 2), 0.3), torch.full((4, 2), 0.7)
    with torch.no_grad():
        z1, z2 = mc(images, texts, s1), mc(images, texts, s2)
    assert z1.shape == (4, 8) and float(z1.abs().max()) <= 1.0
    assert not torch.allclose(z1, z2)  # the crop moved with the agent


def test_ego_save_load_roundtrip(images, tmp_path):
    torch.manual_seed(0)
    mc = ModuleC(ego_cfg()).eval()
    s = torch.rand(4, 2)
    with torch.no_grad():
        z = mc(images, ["go to red"] * 4, s)
    mc.save(tmp_path / "c")
    with torch.no_grad():
        torch.testing.assert_close(ModuleC.load(tmp_path / "c")(images, ["go to red"] * 4, s), z)


@pytest.mark.parametrize("bad", [dict(ego=12), dict(ego=-8), dict(ego_crop=0.0)])
def test_bad_ego_settings_are_refused(bad):
    with pytest.raises(ConfigError):
        VisionConfig(ego_patch=8, **{"ego": 16, **bad})


def test_ego_view_can_read_the_instruction(images):
    torch.manual_seed(0)
    mc = ModuleC(ego_cfg(ego_condition=True)).eval()
    s = torch.rand(4, 2)
    with torch.no_grad():
        h_red = mc.encode(images, ["go to red"] * 4, s)
        h_blue = mc.encode(images, ["go to blue"] * 4, s)
    ego = slice(mc.vision.dim - 16 * 4, mc.vision.dim)  # the ego view's 4 patch tokens of width 16
    assert not torch.allclose(h_red[:, ego], h_blue[:, ego])
    plain = ModuleC(ego_cfg()).eval()
    with torch.no_grad():
        a, b = plain.encode(images, ["go to red"] * 4, s), plain.encode(images, ["go to blue"] * 4, s)
    torch.testing.assert_close(a[:, ego], b[:, ego])  # without it the ego tokens ignore the instruction
