import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("transformers")
pytest.importorskip("peft")


@pytest.fixture
def tiny_cfg():
    from fearl.policy.config import ModuleCConfig, TextConfig, VisionConfig

    return ModuleCConfig(d_c=8, text=TextConfig(backbone="config", hidden=16, layers=1, heads=2, intermediate=32),
                         vision=VisionConfig(hidden=16, layers=1, heads=2, intermediate=32, patch_size=16),
                         aux_dim=3)


@pytest.fixture
def images():
    g = torch.Generator().manual_seed(0)
    return (torch.rand(4, 96, 96, 3, generator=g) * 255).to(torch.uint8)
