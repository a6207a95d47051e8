"""Tiny-config smoke run of `fearl train dagger outdoor` (random-init BERT/ViT from config: no download)."""

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")

TINY = """
max_steps = 8

[teacher]
total_timesteps = 64
n_envs = 2
n_steps = 32
batch_size = 32
n_epochs = 1
val_episodes = 2

[module_c]
d_c = 128
aux_dim = 10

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

[dagger]
episodes = 2
random_states = 3
rounds = 1
round_episodes = 2
beta = 0.5
max_steps = 8
epochs = 1
round_epochs = 1
head_epochs = 2
head_spec_warmup = 0
head_spec_ramp = 1
val_episodes = 1

[certified]
samples = 8
"""


def test_dagger_smoke(tmp_path):
    from fearl.nn.onnx_io import load_onnx
    from fearl.policy.deployed import DeployedPolicy
    from fearl.train.common import load_config
    from fearl.train.dagger import DAggerConfig, train_dagger

    (tmp_path / "tiny.toml").write_text(TINY)
    cfg = load_config(DAggerConfig, tmp_path / "tiny.toml")
    card = train_dagger("outdoor", cfg, tmp_path / "out", log=lambda m: None, config_text=TINY)
    out = tmp_path / "out"
    for f in ("module_s.onnx", "module_c/module_c.json", "teacher/teacher.zip", "model_card.md",
              "training_curve.png", "train_config.toml", "checkpoints/round1/module_s.onnx"):
        assert (out / f).is_file(), f
    t = card["training"]
    assert t["procedure"] == "dagger"
    # round 0 is the teacher alone; round 1 mixes with beta = 0.5 and aggregates
    assert [r["beta"] for r in t["dagger_rounds"]] == [1.0, 0.5]
    assert t["dagger_rounds"][1]["samples"] > t["dagger_rounds"][0]["samples"]
    assert t["dagger_rounds"][0]["samples"] >= 3 + 2  # random layout views + teacher episodes
    assert "## DAgger" in (out / "model_card.md").read_text()
    net = load_onnx(out / "module_s.onnx")
    assert (net.input_dim, net.output_dim) == (3 + 128, 4)
    # the shipped folder runs on the raw env (full-size images) through fearl eval's loader
    from fearl.train.common import make_env

    env = make_env("fearl/OutdoorNav-v0", max_steps=8)
    obs, _ = env.reset(seed=1)
    sc = DeployedPolicy(out).scores([obs])
    assert sc.shape == (1, 4) and np.isfinite(sc).all()


def test_teacher_labels_respect_the_spec():
    """The masked teacher never returns an action the spec forbids at the current s."""
    from fearl.envs import outdoor as od
    from fearl.train.common import make_env
    from fearl.train.teacher import Teacher, TeacherConfig, train_teacher

    teacher, _ = train_teacher("fearl/OutdoorNav-v0", TeacherConfig(total_timesteps=0, val_episodes=0), seed=0,
                               max_steps=8, log=lambda m: None)
    env = make_env("fearl/OutdoorNav-v0", max_steps=8, render_image=False)
    hits = 0
    for x, psi in ((0.5, 0.0), (0.5, np.pi), (15.5, 0.0), (15.5, np.pi), (8.0, 0.5 * np.pi)):
        env.reset(seed=0, options={"pose": (x, 8.0, psi)})
        st = env.unwrapped.privileged_state()
        forb = env.unwrapped.monitor.forbidden(od.safety_vector(*st["pose"]))
        hits += bool(forb)
        a = teacher.act(env)
        assert a not in forb
    assert hits >= 3


def test_resize_matches_module_c_resize():
    """ResizeImage uses the resize Module C applies to full-size images (equal up to uint8 rounding)."""
    import torch

    from fearl.train.common import make_env
    from fearl.train.dagger import ResizeImage

    env = make_env("fearl/OutdoorNav-v0", max_steps=8)
    small = ResizeImage(env, 32)
    obs, _ = small.reset(seed=3)
    raw, _ = env.reset(seed=3)
    t = torch.from_numpy(raw["image"]).permute(2, 0, 1)[None].float() / 255.0
    ref = torch.nn.functional.interpolate(t, size=(32, 32), mode="bilinear", align_corners=False)[0].permute(1, 2, 0)
    assert obs["image"].shape == (32, 32, 3)
    assert float((torch.from_numpy(obs["image"]).float() / 255.0 - ref).abs().max()) <= 0.5 / 255 + 1e-6
