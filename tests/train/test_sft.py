"""Tiny-config smoke runs of `fearl train sft indoor|outdoor` (SFT of the structured Module C, Module S on it frozen)."""

from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")
pytest.importorskip("peft")

from tiny_backbones import TINY_TEXT  # noqa: E402


TINY = f"""
max_steps = 12
val_episodes = 1

[module_c]
yaw = "cos_sin"

{TINY_TEXT}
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
    warm = t["module_s_warm_start"]
    rounds = warm["rounds"]  # round 0: the expert's episodes; round 1: DAgger of Module S on the frozen C
    assert [r["round"] for r in rounds] == [0, 1] and rounds[0]["samples"] < rounds[1]["samples"]
    assert warm["samples"] == rounds[-1]["samples"] and warm["labeller"]["kind"] == "scripted expert"
    assert warm["kept_round"] == max(rounds, key=lambda r: (r["val_success"], -r["round"]))["round"]
    assert t["procedure"] == "sft -> dagger -> ppo (frozen Module C)"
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
    from fearl.errors import ConfigError
    from fearl.train.sft import TextSFT, text_split

    train, test = text_split((6, 7))
    assert not {t for t, _ in train} & {t for t, _ in test}
    assert sorted({g for _, g in test}) == [0, 1, 2]
    # vocabulary = "synonyms": six colour words per goal in every template; held-out templates stay out
    train6, test6 = text_split((6, 7), vocabulary="synonyms")
    assert len(train6) == 6 * len(train) and len(test6) == 6 * len(test)
    assert set(train) <= set(train6) and not {t for t, _ in train6} & {t for t, _ in test6}
    assert {("Go to the cobalt region.", 2), ("Go to the scarlet region.", 0)} <= set(train6)
    with pytest.raises(ConfigError, match="vocabulary"):
        text_split((6, 7), vocabulary="thesaurus")
    with pytest.raises(ConfigError, match="vocabulary"):
        TextSFT(vocabulary="thesaurus")


SPEC_11 = Path(__file__).resolve().parents[2] / "specs" / "outdoor_nav_structured.spec"
# top-level keys first (TOML), then the indoor tables with the outdoor layout, then the tiny teacher
OUTDOOR_TINY = f'spec = "{SPEC_11}"\nlabeller = "teacher"\nregion_states = 4\n' + TINY.replace(
    'yaw = "cos_sin"', 'layout = "outdoor"').replace("max_steps = 12", "max_steps = 8") + """
[teacher]
total_timesteps = 64
n_envs = 1
n_steps = 32
batch_size = 32
n_epochs = 1
val_episodes = 1
"""


def test_outdoor_sft_then_dagger_from_the_ppo_teacher(train_tiny):
    from fearl.nn.onnx_io import load_onnx
    from fearl.policy.deployed import DeployedPolicy
    from fearl.train.common import make_env
    from fearl.train.sft import SFTConfig, train_sft

    card, out = train_tiny(train_sft, SFTConfig, "outdoor", OUTDOOR_TINY)
    t = card["training"]
    assert t["sft_text"]["train_instructions"] == 18 and t["sft_text"]["held_out_instructions"] == 6
    assert "goal_centre_error_m" in t["sft_vision"]["held_out"] and "yaw_error_deg" not in t["sft_vision"]["held_out"]
    assert t["module_s_warm_start"]["labeller"]["kind"].startswith("PPO teacher")
    assert t["module_s_warm_start"]["region_states"]["states"] == 4
    assert "+ 4 labelled states drawn from the spec's preconditions" in (out / "model_card.md").read_text()
    assert (out / "teacher" / "teacher.zip").exists()
    net = load_onnx(out / "module_s.onnx")
    assert (net.input_dim, net.output_dim) == (3 + 11, 4)
    env = make_env("fearl/OutdoorNav-v0", max_steps=8)
    obs, _ = env.reset(seed=3)
    z = DeployedPolicy(out).context([obs])[0]
    assert z.shape == (11,) and np.all(np.abs(z) <= 1.0)
    centres = z[3:9].reshape(3, 2)
    assert np.allclose(z[9:11], z[:3] @ centres, atol=1e-5)  # the instructed target's centre
    assert "target centres" in (out / "model_card.md").read_text()


def test_sft_refuses_a_layout_that_is_not_the_env(train_tiny):
    from fearl.errors import ConfigError
    from fearl.train.sft import SFTConfig, train_sft

    with pytest.raises(ConfigError, match="layout = 'outdoor'"):
        train_tiny(train_sft, SFTConfig, "outdoor", TINY)


def test_outdoor_layout_config_checks():
    from fearl.errors import ConfigError
    from fearl.policy.structured import StructuredCConfig

    assert StructuredCConfig(layout="outdoor").d_c == 11 and StructuredCConfig().d_c == 12
    with pytest.raises(ConfigError, match="layout"):
        StructuredCConfig(layout="kitchen")
    with pytest.raises(ConfigError, match="yaw applies"):
        StructuredCConfig(layout="outdoor", yaw="cos_sin")
    from fearl.train.sft import SFTConfig

    with pytest.raises(ConfigError, match="module_c_layout needs module_c_from"):
        SFTConfig(module_c_layout="indoor_bearing")
    with pytest.raises(ConfigError, match="labeller"):
        SFTConfig(labeller="oracle")


def test_outdoor_label_errors_and_text_split():
    from fearl.envs.prompts import OUTDOOR_TEMPLATES
    from fearl.train.sft import label_errors, text_split

    t = np.zeros((2, 6), dtype=np.float32)
    p = t.copy()
    p[:, 0] = 0.25  # target 0's x off by 0.25 * 8 = 2 m
    e = label_errors(p, t, "outdoor")
    assert abs(e["goal_centre_error_m"] - 2.0 / 3.0) < 1e-5
    train, test = text_split((0,), "outdoor")
    assert len(test) == 3 and len(train) == 3 * (len(OUTDOOR_TEMPLATES) - 1)
    assert test[2] == (OUTDOOR_TEMPLATES[0].format(color="blue"), 2)


def test_indoor_bearing_layout_gives_the_goal_in_the_robot_frame():
    import math

    mc = _tiny_structured("angle")
    with torch.no_grad():  # labels fixed by the bias: goals (1, 0), (0, 1), (-1, 0) m; robot at (0, 0) m facing +y
        mc.vision_head.weight.zero_()
        lab = torch.tensor([1 / 3, 0.0, 0.0, 1 / 3, -1 / 3, 0.0, 0.0, 0.0, 0.5])
        mc.vision_head.bias.copy_(torch.atanh(lab))
        mc.text_head.weight.zero_()
        mc.text_head.bias.copy_(torch.tensor([20.0, 0.0, 0.0]))  # goal 0, at (1, 0) m: on the robot's right
    bearing = mc.with_layout("indoor_bearing")
    assert bearing.cfg.layout == "indoor_bearing" and bearing.d_c == 12 and mc.cfg.layout == "indoor"
    img = torch.zeros(1, 32, 32, 3, dtype=torch.uint8)
    z = bearing(img, ["Go to the red region."]).detach()[0]
    assert torch.allclose(z[:9], mc(img, ["Go to the red region."]).detach()[0, :9], atol=1e-6)
    assert abs(float(z[9])) < 1e-4  # no forward offset
    assert abs(float(z[10]) - math.tanh(-1 / 3)) < 1e-4  # 1 m to the right
    assert abs(float(z[11]) + 0.5) < 1e-4  # bearing -90 degrees
    with pytest.raises(Exception, match="vision labels"):
        bearing.with_layout("outdoor")


def test_outdoor_target_layout_clips_to_the_box_its_spec_declares():
    from fearl.envs.outdoor import OutdoorNavEnv
    from fearl.policy.config import TextConfig, VisionConfig
    from fearl.policy.structured import LAYOUTS, StructuredCConfig, StructuredModuleC
    from fearl.spec import load_spec

    cfg = StructuredCConfig(text=TextConfig(backbone="config", hidden=16, heads=2, intermediate=32),
                            vision=VisionConfig(image_size=32, patch_size=16, hidden=16, layers=1, heads=2,
                                                intermediate=32), layout="outdoor")
    torch.manual_seed(0)
    mc = StructuredModuleC(cfg, lora=False).eval().with_layout("outdoor_target")
    with torch.no_grad():  # every target centre predicted at x/8 - 1 = 0.9, y/8 - 1 = -0.95: outside the region
        mc.vision_head.weight.zero_()
        mc.vision_head.bias.copy_(torch.atanh(torch.tensor([0.9, -0.95] * 3)))
    z = mc(torch.zeros(1, 32, 32, 3, dtype=torch.uint8), ["Walk to the red target."]).detach().numpy()[0]
    clip = LAYOUTS["outdoor_target"].z_clip
    np.testing.assert_allclose(z, [clip, -clip], atol=1e-6)
    spec = load_spec(SPEC_11.with_name("outdoor_nav_target.spec"))
    assert spec.d_c == 2 and np.allclose(spec.z_box.lo, -clip) and np.allclose(spec.z_box.hi, clip)
    env = OutdoorNavEnv(render_image=False)
    for seed in range(20):  # the env draws every target inside the clipped box
        env.reset(seed=seed)
        assert np.all(np.abs(env.privileged_context()[3:9]) <= clip + 1e-12)


SHIPPED_SFT = {  # folder: (spec, env id, max_steps, (d_s, d_c, n_actions))
    "outdoor_sft": ("outdoor_nav_target.spec", "fearl/OutdoorNav-v0", 40, (3, 2, 4)),
    "indoor_sft": ("indoor_nav.spec", "fearl/IndoorNav-v0", 500, (11, 12, 3)),
    "indoor_sft_ppo": ("indoor_nav.spec", "fearl/IndoorNav-v0", 500, (11, 12, 3)),
    "playground_plan": ("playground_plan.spec", "fearl/Playground-v0", 500, (2, 4, 4)),
}


@pytest.mark.parametrize("folder", sorted(SHIPPED_SFT))
def test_shipped_sft_policy_matches_its_card_config_and_certificate(folder):
    """models/<folder>: config parses into the card's, digests match, the certificate is this Module S's,
    and the deployed Module C emits z inside the spec's context box."""
    import hashlib
    import json
    import tomllib

    from fearl.certify.certificate import Certificate
    from fearl.config import from_mapping, to_dict
    from fearl.nn.onnx_io import load_onnx
    from fearl.policy.deployed import DeployedPolicy
    from fearl.spec import load_spec
    from fearl.train.common import make_env
    from fearl.train.sft import SFTConfig

    spec_name, env_id, max_steps, (d_s, d_c, n_actions) = SHIPPED_SFT[folder]
    root = Path(__file__).resolve().parents[2] / "models" / folder
    if not (root / "module_c").is_dir():
        pytest.skip(f"{folder} not shipped")
    cfg = from_mapping(SFTConfig, tomllib.loads((root / "train_config.toml").read_text()))
    card = json.loads((root / "model_card.json").read_text())
    assert card["config"] == json.loads(json.dumps(to_dict(cfg)))
    net = load_onnx(root / "module_s.onnx")
    assert card["module_s"]["digest"] == net.digest and (net.input_dim, net.output_dim) == (d_s + d_c, n_actions)
    meta = json.loads((root / "module_c" / "module_c.json").read_text())
    assert meta["weights_sha256"] == hashlib.sha256((root / "module_c" / "module_c.safetensors").read_bytes()).hexdigest()
    cert_file = root / "certificate.enumerate.json.gz"
    cert = Certificate.load(cert_file if cert_file.exists() else cert_file.with_suffix(""))
    assert cert.model["digest"] == net.digest
    spec = load_spec(SPEC_11.with_name(spec_name))
    env = make_env(env_id, max_steps=max_steps)
    obs, _ = env.reset(seed=5)
    z = DeployedPolicy(root).context([obs])[0]
    assert z.shape == (d_c,) and np.all(z >= spec.z_box.lo) and np.all(z <= spec.z_box.hi)


def test_region_states_lie_in_the_spec_preconditions_and_carry_the_expert_label():
    """``region_states``: each added state's ``s`` is in its property's precondition, the label is the
    expert's action there (never the forbidden one), and the same rng gives the same states."""
    from fearl.envs.experts import OutdoorExpert
    from fearl.envs.outdoor import OutdoorNavEnv
    from fearl.spec import load_spec
    from fearl.train.imitation import Buffer
    from fearl.train.sft import add_region_states

    spec = load_spec(SPEC_11.with_name("outdoor_nav_target.spec"))
    props = [p for p in spec.properties if p.sensor_boxes]
    expert = OutdoorExpert()
    bufs = []
    for _ in range(2):
        env, buf = OutdoorNavEnv(), Buffer()
        summary = add_region_states(env, spec, 2 * len(props), lambda e: expert.act(e), buf, np.random.default_rng(3))
        bufs.append(buf)
    assert summary == {"states": 2 * len(props), "per_property": [2] * len(props)}
    for i, (s, a) in enumerate(zip(bufs[0].s, bufs[0].a)):
        p = props[i % len(props)]
        assert any(b.contains(np.asarray(s, dtype=np.float64)) for b in p.sensor_boxes), (i, s)
        assert a not in p.unsafe.forbidden_actions
    np.testing.assert_array_equal(np.stack(bufs[0].s), np.stack(bufs[1].s))
    assert bufs[0].a == bufs[1].a


def test_region_states_need_an_env_whose_safety_vector_is_its_pose(train_tiny):
    from fearl.errors import ConfigError
    from fearl.train.sft import SFTConfig, train_sft

    with pytest.raises(ConfigError, match="region_states"):
        train_tiny(train_sft, SFTConfig, "indoor", "region_states = 4\n" + TINY)


def test_indoor_waypoint_layout_hands_over_the_planner_s_waypoint():
    import math

    from fearl.envs.indoor import IndoorNavEnv
    from fearl.policy.waypoint import WaypointPlanner

    env = IndoorNavEnv(image_size=96)
    obs, _ = env.reset(seed=4, options={"goal": 1})
    x, y, yaw = env.pose
    goals = env.layout.goals
    mc = _tiny_structured("angle")
    with torch.no_grad():  # the vision head emits the true goal centres and pose (labels fixed by the bias)
        mc.vision_head.weight.zero_()
        lab = torch.tensor([*(goals.reshape(-1) / 3), x / 3, y / 3, yaw / math.pi], dtype=torch.float32)
        mc.vision_head.bias.copy_(torch.atanh(lab.clamp(-0.999, 0.999)))
        mc.text_head.weight.zero_()
        mc.text_head.bias.copy_(torch.tensor([0.0, 20.0, 0.0]))
    wp = mc.with_layout("indoor_waypoint")
    img, s = torch.from_numpy(obs["image"][None]), torch.from_numpy(obs["safety"][None])
    z = wp(img, [obs["instruction"]], s).detach()[0]
    assert z.shape == (12,) and float(z.abs().max()) <= 1.0
    (w, pose) = WaypointPlanner().plan(obs["image"], obs["safety"], tuple(goals[1]), (x, y, yaw))
    want = math.atan2(w[1] - pose[1], w[0] - pose[0]) - pose[2]
    assert abs((float(z[11]) * math.pi - want + math.pi) % (2 * math.pi) - math.pi) < 1e-3
    with pytest.raises(Exception, match="needs the LiDAR"):
        wp(img, [obs["instruction"]])
    env.close()


def test_uniform_vision_views_cover_the_floor_and_the_goal_discs():
    from fearl.envs.indoor import IndoorNavEnv
    from fearl.errors import ConfigError
    from fearl.train.sft import VisionSFT, collect_views

    env = IndoorNavEnv(image_size=32)
    img, lab = collect_views(env, 30, 4, 0, np.random.default_rng(0), 9, "uniform")
    assert img.shape == (120, 32, 32, 3) and lab.shape == (120, 9)
    pos = lab[:, 6:8] * 3.0
    goals = lab[:, :6].reshape(-1, 3, 2) * 3.0
    # some views put the robot on a goal disc, which start poses (0.3 m off the discs) never do
    on_disc = (np.linalg.norm(goals - pos[:, None, :], axis=2) < 0.4).any(axis=1)
    assert on_disc.any()
    walk_img, walk_lab = collect_views(env, 30, 4, 0, np.random.default_rng(0), 9, "walk")
    walk_goals = walk_lab[:, :6].reshape(-1, 3, 2) * 3.0
    assert not (np.linalg.norm(walk_goals - walk_lab[:, None, 6:8] * 3.0, axis=2) < 0.25).any()
    again, lab2 = collect_views(env, 30, 4, 0, np.random.default_rng(0), 9, "uniform")
    assert np.array_equal(again, img) and np.array_equal(lab2, lab)  # same seed, same bytes
    with pytest.raises(ConfigError, match="poses"):
        VisionSFT(poses="random")
    env.close()


TINY_PLAYGROUND = f"""
spec = "specs/playground_plan.spec"
max_steps = 30
val_episodes = 1

[module_c]
layout = "playground_plan"
vision_head = "keypoints"

{TINY_TEXT}
[module_c.vision]
image_size = 96
patch_size = 24
hidden = 16
layers = 1
heads = 2
intermediate = 32
pixels = "background"
readout = "tokens"

[text]
epochs = 2
held_out_templates = [8, 9]

[vision]
layouts = 2
states_per_layout = 2
val_layouts = 1
epochs = 1

[warm]
episodes = 2
rounds = 1
round_episodes = 1
max_steps = 30
head_epochs = 2
head_spec_warmup = 0
head_spec_ramp = 1
labels = "set"
expert_clearance = 20
val_episodes = 1

[ppo]
total_timesteps = 0

[certified]
samples = 8
steps_per_update = 1
"""


@pytest.mark.parametrize("labeller", ["expert", "plan"])
def test_playground_plan_sft_then_dagger(train_tiny, labeller):
    """`fearl train sft playground`: the planning Module C, set-valued labels (the privileged expert's or
    Module C's own plan), region states in the spec's preconditions, z of 4."""
    from fearl.nn.onnx_io import load_onnx
    from fearl.policy.deployed import DeployedPolicy
    from fearl.train.common import make_env
    from fearl.train.sft import SFTConfig, train_sft

    toml = f'labeller = "{labeller}"\nregion_states = 4\n' + TINY_PLAYGROUND
    card, out = train_tiny(train_sft, SFTConfig, "playground", toml)
    t = card["training"]
    assert t["sft_text"]["held_out_instructions"] == 6 and t["sft_text"]["train_instructions"] == 24
    assert set(t["sft_vision"]["held_out"]) == {"goal_centre_error_px", "goal_centre_error_p90_px", "mse"}
    warm = t["module_s_warm_start"]
    assert warm["region_states"] == {"states": 4, "per_property": [1, 1, 1, 1]}
    if labeller == "expert":
        assert warm["labeller"] == {"kind": "scripted expert", "class": "PlaygroundExpert", "clearance_px": 20}
    else:
        assert warm["labeller"]["kind"].startswith("Module C's own plan")
    assert t["procedure"] == "sft -> dagger (frozen Module C)"
    assert "This Module C plans" in (out / "model_card.md").read_text()
    assert "keypoint head" in card["module_c"]["vision_backbone"]
    net = load_onnx(out / "module_s.onnx")
    assert (net.input_dim, net.output_dim) == (2 + 4, 4)
    obs, _ = make_env("fearl/Playground-v0", max_steps=30).reset(seed=3)
    z = DeployedPolicy(out).context([obs])
    assert z.shape == (1, 4) and set(np.unique(z[0])) <= {-1.0, 0.0, 1.0}


def test_playground_text_split_and_label_errors_in_px():
    from fearl.errors import ConfigError
    from fearl.envs.prompts import PLAYGROUND_PROMPTS
    from fearl.train.sft import label_errors, text_split

    train, test = text_split((8, 9), "playground")
    assert len(train) == 24 and len(test) == 6
    assert {t for t, _ in test} == {PLAYGROUND_PROMPTS[g][k] for g in range(3) for k in (8, 9)}
    with pytest.raises(ConfigError, match="verbatim"):
        text_split((8,), "playground", "synonyms")
    target = np.zeros((2, 6), dtype=np.float32)
    pred = target.copy()
    pred[:, 0] = 0.1  # x of goal 0 off by 0.1 label units = 52.4 px
    e = label_errors(pred, target, "playground")
    assert abs(e["goal_centre_error_px"] - 52.4 / 3) < 1e-3 and abs(e["goal_centre_error_p90_px"] - 52.4) < 1e-3


def test_keypoint_head_config_checks_and_outputs():
    from fearl.errors import ConfigError
    from fearl.policy.config import TextConfig, VisionConfig
    from fearl.policy.structured import StructuredCConfig, StructuredModuleC

    tokens = VisionConfig(image_size=32, patch_size=8, hidden=16, layers=1, heads=2, intermediate=32, readout="tokens")
    with pytest.raises(ConfigError, match="image points"):
        StructuredCConfig(layout="indoor", vision_head="keypoints", vision=tokens)
    with pytest.raises(ConfigError, match="readout = 'tokens'"):
        StructuredCConfig(layout="playground_plan", vision_head="keypoints",
                          vision=VisionConfig(image_size=32, patch_size=8, hidden=16, layers=1, heads=2,
                                              intermediate=32))
    with pytest.raises(ConfigError, match="vision_head"):
        StructuredCConfig(layout="playground_plan", vision_head="soft")
    mc = StructuredModuleC(StructuredCConfig(layout="playground_plan", vision_head="keypoints", vision=tokens,
                                             text=TextConfig(backbone="config", hidden=16, heads=2,
                                                             intermediate=32)), lora=False)
    img = torch.randint(0, 255, (3, 32, 32, 3), dtype=torch.uint8)
    out = mc.labels(img)
    assert out.shape == (3, 6) and bool((out.abs() <= 1).all())
    mc.label_loss(img, torch.zeros(3, 6)).backward()
    assert mc.vision_offset.weight.grad is not None and mc.vision_head.weight.grad.abs().sum() > 0
    # a token that takes all the weight puts the point at its patch centre (+- half a patch)
    with torch.no_grad():
        tok = torch.zeros(1, 16, 16)
        tok[0, 5, 0] = 50.0  # row 1, column 1 of the 4 x 4 patches
        mc.vision_head.weight.zero_()
        mc.vision_head.bias.zero_()
        mc.vision_head.weight[:, 0] = 1.0
        mc.vision_offset.weight.zero_()
        mc.vision_offset.bias.zero_()
        p = mc._keypoints(tok)[0, :2]
    assert torch.allclose(p, torch.tensor([-0.25, 0.25]), atol=1e-4)


def test_playground_region_states_are_free_starts_in_the_preconditions_with_the_expert_s_set():
    from fearl.envs import playground as pg
    from fearl.envs.experts import PlaygroundExpert
    from fearl.envs.playground import PlaygroundEnv
    from fearl.spec import load_spec
    from fearl.train.imitation import Buffer
    from fearl.train.sft import add_region_states

    spec = load_spec(SPEC_11.with_name("playground_plan.spec"))
    env = PlaygroundEnv()
    expert = PlaygroundExpert(clearance=20)
    buf = Buffer()
    out = add_region_states(env, spec, 24, lambda e: expert.act(e), buf, np.random.default_rng(0),
                            lambda e: expert.action_set(e))
    assert out == {"states": 24, "per_property": [6, 6, 6, 6]}
    sets = buf.action_sets(4)
    for i, (s, m) in enumerate(zip(buf.s, sets)):
        prop = spec.properties[i % 4]
        box = prop.sensor_boxes[0]
        assert np.all(s >= box.lo - 1e-6) and np.all(s <= box.hi + 1e-6)
        assert not m[prop.unsafe.forbidden_actions[0]] and m.any()  # the forbidden move is never a label
    env.reset(seed=600_003)
    obstacles = env.privileged_state()["obstacles"]
    x, y = np.rint(buf.s[3] * pg.ARENA).astype(int)
    assert not any(pg.disc_hits_rect(int(x), int(y), pg.AGENT_RADIUS, o) for o in obstacles)


def test_plan_labeller_labels_the_moves_of_highest_gain_and_needs_the_planning_layout(train_tiny):
    from fearl.errors import ConfigError
    from fearl.train.sft import LastObservation, PlanLabeller, SFTConfig, train_sft

    class FakeC:
        def __call__(self, img, texts, s):
            return torch.tensor([[1.0, -1.0, 1.0, 0.0]]).expand(len(texts), 4)

    from fearl.envs.playground import PlaygroundEnv

    env = LastObservation(PlaygroundEnv())
    env.reset(seed=0)
    lab = PlanLabeller(FakeC())
    assert lab.action_set(env).tolist() == [True, False, True, False] and lab.act(env) == 0
    with pytest.raises(ConfigError, match="labeller 'plan'"):
        train_tiny(train_sft, SFTConfig, "indoor", 'labeller = "plan"\n' + TINY)


def test_plan_rows_never_label_a_forbidden_move_and_follow_the_highest_gain():
    from fearl.envs.spec_monitor import SpecMonitor
    from fearl.errors import ConfigError
    from fearl.spec import load_spec
    from fearl.train.sft import SFTConfig, plan_rows

    spec = load_spec(SPEC_11.with_name("playground_plan.spec"))
    x, first, sets = plan_rows(spec, 3000, np.random.default_rng(0))
    x2, _, _ = plan_rows(spec, 3000, np.random.default_rng(0))
    assert x.shape == (3000, 6) and np.array_equal(x, x2)  # same seed, same rows
    monitor = SpecMonitor(spec)
    for row, a, m in zip(x[:500], first, sets):
        s, z = row[:2].astype(np.float64), row[2:]
        forbidden = monitor.forbidden(s)
        assert all(z[f] == -1 and not m[f] for f in forbidden)
        assert m[a] and z[m].min() == z[[k for k in range(4) if k not in forbidden]].max()
    assert (x[:, 1] <= 0.1).sum() > 100  # the wall bands are covered
    with pytest.raises(ConfigError, match="plan_rows"):
        SFTConfig(plan_rows=10)  # only with labeller = "plan"


def test_plan_labeller_never_labels_a_move_the_spec_forbids():
    from fearl.envs.playground import PlaygroundEnv
    from fearl.train.sft import LastObservation, PlanLabeller

    class Blocked:  # a plan that (wrongly) says every move is uphill
        def __call__(self, img, texts, s):
            return -torch.ones(len(texts), 4)

    env = LastObservation(PlaygroundEnv())
    env.reset(seed=0, options={"start": (50, 50)})  # in the bottom-left corner: Left and Down forbidden
    assert PlanLabeller(Blocked()).action_set(env).tolist() == [True, False, True, False]


def test_ppo_fine_tunes_an_earlier_head_and_keeps_it_unless_validation_improves(train_tiny):
    """``module_s_from`` + ``ppo.val_every``: PPO starts from the earlier run's head; the start is validated
    first and competes, so with a learning rate of 0 (PPO cannot change the head) the start is kept."""
    from fearl.nn.onnx_io import load_onnx
    from fearl.train.sft import SFTConfig, train_sft

    _, out1 = train_tiny(train_sft, SFTConfig, "indoor", TINY, out_name="first")
    toml = (f'module_c_from = "{out1}"\nmodule_s_from = "{out1}"\n'
            + TINY.replace("[warm]\nepisodes = 1", "[warm]\nepisodes = 0")
                  .replace("[ppo]\ntotal_timesteps = 32", "[ppo]\ntotal_timesteps = 64\nval_every = 1\nlr = 0.0")
                  .replace("[certified]\nsamples = 8", "[certified]\nweight = 0.0\nsamples = 8"))
    card, out2 = train_tiny(train_sft, SFTConfig, "indoor", toml, out_name="second")
    t = card["training"]
    assert t["module_s_from"] == {"folder": str(out1), "module_s_digest": load_onnx(out1 / "module_s.onnx").digest}
    assert t["procedure"] == f"sft -> Module S of {out1} -> ppo (frozen Module C)"
    assert t["ppo_timesteps"] >= 64 and t["best_checkpoint_step"] == 0
    rows = [r for r in card_history(out2) if r.get("stage") == "ppo"]
    assert [r["timesteps"] for r in rows][:2] == [0, 32] and rows[-1]["timesteps"] == t["ppo_timesteps"]
    assert load_onnx(out2 / "module_s.onnx").digest == load_onnx(out1 / "module_s.onnx").digest
    assert "Module S start" in (out2 / "model_card.md").read_text()


def card_history(out: Path) -> list[dict]:
    import json

    return json.loads((out / "training_history.json").read_text())


def test_module_s_from_needs_module_c_from_and_no_warm_start(tmp_path):
    from fearl.errors import ConfigError
    from fearl.train.sft import SFTConfig, FrozenPPO
    from fearl.train.imitation import ImitationConfig

    with pytest.raises(ConfigError, match="module_s_from needs module_c_from"):
        SFTConfig(module_s_from=str(tmp_path))
    with pytest.raises(ConfigError, match="module_s_from needs module_c_from"):
        SFTConfig(module_s_from=str(tmp_path), module_c_from=str(tmp_path), warm=ImitationConfig(episodes=3))
    with pytest.raises(ConfigError, match="val_every"):
        FrozenPPO(val_every=-1)
