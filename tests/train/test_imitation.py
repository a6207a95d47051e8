"""The certified head stage makes Module S provably safe for all z without losing the labels."""

import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("transformers")
gym = pytest.importorskip("gymnasium")


@pytest.mark.slow
def test_fit_head_certifies_module_s(tmp_path):
    import fearl.envs  # noqa: F401
    from fearl.envs.experts import expert_for
    from fearl.policy.config import ModuleCConfig, TextConfig, VisionConfig
    from fearl.policy.module_c import ModuleC
    from fearl.policy.module_s import ModuleS, export_onnx
    from fearl.spec import load_spec
    from fearl.train.imitation import Buffer, ImitationConfig, aux_labels, fit_head
    from fearl.train.losses import CertifiedTerm

    torch.manual_seed(0)
    spec = load_spec("specs/playground.spec")
    mc = ModuleC(ModuleCConfig(d_c=64, text=TextConfig(backbone="config", hidden=16, heads=2, intermediate=32),
                               vision=VisionConfig(hidden=16, layers=1, heads=2, intermediate=32)))
    env = gym.make("fearl/Playground-v0")
    ex = expert_for(env)
    buf = Buffer()
    for i in range(64):
        obs, _ = env.reset(seed=300_000 + i)
        buf.add(obs, ex.act(env.unwrapped), aux_labels(env))
    head = ModuleS(66, (32, 32), 4)
    cert = CertifiedTerm(spec, 64, samples=64, seed=0)
    before = cert.share(head)
    cfg = ImitationConfig(head_epochs=100, head_batch=8, head_spec_warmup=0, head_spec_ramp=30)
    fit_head(mc, head, buf, cfg=cfg, cert=cert, g=torch.Generator().manual_seed(0), log=lambda m: None,
             stage="t", history=[], t0=0.0)
    assert before < 1.0 and cert.share(head) == 1.0
    # and the verifier agrees: every property holds for every z
    from fearl.certify.api import certify

    path = export_onnx(head, tmp_path / "s.onnx")
    c = certify(str(path), "specs/playground.spec", "enumerate", seed=0)
    assert c.weighted_shares()[0] == 1.0


def test_playground_aux_labels_layout():
    import numpy as np

    import fearl.envs  # noqa: F401
    from fearl.train.imitation import FREE_CLIP, aux_labels

    env = gym.make("fearl/Playground-v0")
    env.reset(seed=5)
    e = env.unwrapped
    lab = aux_labels(env)
    st = e.privileged_state()
    g = st["goals"][st["goal"]]
    assert lab.shape == (33,)
    assert lab[:2] == pytest.approx(2 * (g - st["pos"]) / 1048)
    assert lab[2:25] == pytest.approx(e.privileged_context())
    assert lab[25:27] == pytest.approx(2 * g / 1048 - 1)
    assert lab[27:31] == pytest.approx(e.free_distance(FREE_CLIP) / FREE_CLIP)
    assert ((lab[27:31] >= 0) & (lab[27:31] <= 1)).all()
    assert lab[31:33] == pytest.approx(np.clip((g - st["pos"]) / 192, -1, 1))


def _fit_shuffled(h_shuffle: float, h_keep: int) -> float:
    """Accuracy on inputs whose features contradict their kept columns, after training on data where both
    say the label (4 feature columns, the 2 kept last columns one-hot)."""
    import time

    import torch

    from fearl.train.imitation import ImitationConfig, fit_head_cached

    g = torch.Generator().manual_seed(0)
    n = 1024
    y = torch.randint(0, 2, (n,), generator=g)
    onehot = torch.nn.functional.one_hot(y, 2).float()
    h = torch.cat([onehot, onehot, onehot], 1)  # features (4 columns) and kept columns (2) agree
    s = torch.zeros(n, 1)
    torch.manual_seed(0)
    adapter = torch.nn.Linear(6, 4)
    head = torch.nn.Sequential(torch.nn.Linear(5, 16), torch.nn.ReLU(), torch.nn.Linear(16, 2))
    cfg = ImitationConfig(labels="action", head_epochs=40, head_batch=128, head_lr=1e-2, head_spec_weight=0.0)
    fit_head_cached(head, s, y, None, cfg=cfg, cert=None, g=g, log=lambda m: None, stage="t", history=[],
                    t0=time.perf_counter(), adapter=adapter, h=h, adapter_lr=1e-2, h_shuffle=h_shuffle, h_keep=h_keep)
    conflict = torch.cat([1 - onehot, 1 - onehot, onehot], 1)  # features say the other label
    with torch.no_grad():
        return float((head(torch.cat([s, torch.tanh(adapter(conflict))], 1)).argmax(1) == y).float().mean())


def test_feature_shuffle_teaches_the_head_what_the_kept_columns_say_alone():
    """``h_shuffle``: most samples carry another sample's features but their own kept (last) columns, so the
    head learns to follow the kept columns where the features contradict them."""
    assert _fit_shuffled(0.7, 2) > 0.95
    assert _fit_shuffled(0.7, 0) < 0.8  # nothing kept: the shuffled samples teach nothing about the kept columns
