"""Behaviour cloning of Module S (fearl.train.bc) and its sampled spec checks (fearl.train.spec_check)."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

from fearl.config import from_mapping
from fearl.errors import ConfigError
from fearl.nn.network import Network
from fearl.spec import load_spec, parse_spec, lower
from fearl.train.bc import BCConfig
from fearl.train.spec_check import conflict_mask, forall_z_check, joint_forbidden, pad_context, sample_precondition

ROOT = Path(__file__).resolve().parents[2]
PLAYGROUND = ROOT / "specs" / "playground.spec"
INDOOR = ROOT / "specs" / "indoor_nav.spec"

# a small playground-like spec with a 3-D context (fast to train against)
SMALL = """
(sensor s_x 0 1) (sensor s_y 0 1)
(context z 3)
(actions (Right 0) (Left 1) (Up 2) (Down 3))
(property p1_right (when (in s_x 0.9 1)) (forbid Right))
"""


def _small_spec():
    return lower(parse_spec(SMALL, "small.spec"))


def _tiny_cfg(**kw) -> BCConfig:
    base = dict(epochs=30, batch_size=128, lr=1e-2, spec_weight=0.0, spec_samples=128, spec_pgd_steps=2, seed=0)
    base.update(kw)
    return BCConfig(**base)


def _synthetic(n=2000, seed=0):
    """x = [s (2); z (3)], label = argmax of a fixed linear map (learnable by a 2x32 MLP)."""
    rng = np.random.default_rng(seed)
    x = np.concatenate([rng.random((n, 2)), rng.uniform(-1, 1, (n, 3))], axis=1)
    W = np.array([[2.0, -1, 0.5, 0, 1], [-2, 1, 0, 0.5, -1], [0, 2, -1, 1, 0], [1, -2, 1, -1, 0.5]])
    return x, np.argmax(x @ W.T, axis=1).astype(np.int64)


# ------------------------------------------------------------------ config
def test_config_rejects_unknown_and_invalid_values():
    with pytest.raises(ConfigError, match="unknown key 'epoch'"):
        from_mapping(BCConfig, {"epoch": 3})
    with pytest.raises(ValueError, match="episodes"):
        BCConfig(episodes=0)
    with pytest.raises(ValueError, match="beta"):
        BCConfig(beta=1.5)


# models/playground/ is the PPO+LoRA decomposed policy (tests/train/test_ppo.py); the BC Module S on
# privileged context is kept as models/playground-bc/.
@pytest.mark.parametrize("env", ["playground-bc", "indoor", "outdoor"])
def test_shipped_train_configs_parse(env):
    path = ROOT / "models" / env / "train_config.toml"
    if not path.exists():
        pytest.skip(f"{path} not written yet")
    cfg = from_mapping(BCConfig, tomllib.loads(path.read_text()), where=str(path))
    assert cfg.hidden == (32, 32)  # the paper's Module S
    assert cfg.eval_episodes == 100
    card = ROOT / "models" / env / "model_card.json"
    if card.exists():  # the shipped model was made with exactly this config
        used = json.loads(card.read_text())["training"]["config"]
        # a field added after the model was trained is absent from its card: it must be at its default
        # (the default reproduces the earlier behaviour)
        default = {k: (list(v) if isinstance(v, tuple) else v) for k, v in BCConfig().__dict__.items()}
        used = {**{k: v for k, v in default.items() if k not in used}, **used}
        assert used == {k: (list(v) if isinstance(v, tuple) else v) for k, v in cfg.__dict__.items()}


@pytest.mark.parametrize("env,spec", [("playground-bc", PLAYGROUND), ("indoor", INDOOR),
                                      ("outdoor", ROOT / "specs" / "outdoor_nav.spec")])
def test_shipped_model_matches_spec_and_card(env, spec):
    from fearl.nn.onnx_io import load_onnx

    path = ROOT / "models" / env / "module_s.onnx"
    if not path.exists():
        pytest.skip(f"{path} not shipped yet")
    net = load_onnx(path)
    sp = load_spec(spec)
    card = json.loads((ROOT / "models" / env / "model_card.json").read_text())
    assert net.input_dim == sp.n_inputs and net.output_dim == sp.n_outputs and net.hidden_sizes == (32, 32)
    assert card["digest"] == net.digest
    used = card["d_s"] + card["d_c_used"]
    assert np.all(np.asarray(net.weights[0])[:, used:] == 0.0)  # padded context inputs are ignored


# ------------------------------------------------------------------ spec_check helpers
def test_sample_precondition_stays_inside():
    spec = load_spec(PLAYGROUND)
    rng = np.random.default_rng(0)
    for p in spec.properties:
        s = sample_precondition(p, 500, rng)
        b = p.sensor_boxes[0]
        assert np.all((s >= b.lo) & (s <= b.hi))


def test_joint_forbidden_and_conflicts_indoor():
    spec = load_spec(INDOOR)
    s = np.full((3, 11), 2.0)
    s[0, 0:3] = 0.1                      # left close only: TurnLeft, Forward forbidden
    s[1, 0:3] = 0.1
    s[1, 8:11] = 0.1                     # both sides close: everything forbidden
    forb = joint_forbidden(spec, s)
    assert forb[0].tolist() == [True, False, True]
    assert forb[1].all()
    assert not forb[2].any()
    assert conflict_mask(spec, s).tolist() == [False, True, False]


def _const_net(d_in: int, scores) -> Network:
    """A network whose output is the constant ``scores`` (zero weights, bias in the last layer)."""
    k = len(scores)
    return Network((np.zeros((4, d_in)), np.zeros((k, 4))), (np.zeros(4), np.asarray(scores, float)))


def test_forall_z_check_detects_and_clears():
    spec = _small_spec()
    always_right = _const_net(spec.n_inputs, [1.0, 0.0, 0.0, 0.0])
    never_right = _const_net(spec.n_inputs, [-1.0, 0.0, 0.5, 0.0])
    bad = forall_z_check(always_right, spec, n=500, n_points=50, seed=0)["properties"]["p1_right"]
    good = forall_z_check(never_right, spec, n=500, n_points=50, seed=0)["properties"]["p1_right"]
    assert bad["joint_violation_share"] == 1.0 and bad["falsified_share"] == 1.0 and bad["proved_share"] == 0.0
    assert good["joint_violation_share"] == 0.0 and good["falsified_share"] == 0.0 and good["proved_share"] == 1.0


def test_pad_context_ignores_extra_inputs():
    rng = np.random.default_rng(0)
    net = Network((rng.normal(size=(8, 5)), rng.normal(size=(4, 8))), (rng.normal(size=8), rng.normal(size=4)))
    big = pad_context(net, 9)
    assert big.input_dim == 9
    x = rng.normal(size=(20, 5))
    np.testing.assert_array_equal(big.forward(np.concatenate([x, rng.normal(size=(20, 4))], axis=1)), net.forward(x))
    with pytest.raises(ValueError):
        pad_context(net, 3)


# ------------------------------------------------------------------ training
@pytest.mark.torch
def test_training_improves_accuracy():
    pytest.importorskip("torch")
    from fearl.train.bc import train_module_s

    x, y = _synthetic(1000)
    net, hist = train_module_s(x, y, n_actions=4, cfg=_tiny_cfg(epochs=25, batch_size=200))
    assert hist[-1]["train_acc"] > 0.85
    assert hist[-1]["train_acc"] > hist[0]["train_acc"] + 0.1
    acc = np.mean(np.argmax(net.forward(x), axis=1) == y)  # the exported float64 network agrees with torch
    assert acc == pytest.approx(hist[-1]["train_acc"], abs=1e-9)
    assert net.hidden_sizes == (32, 32)


@pytest.mark.torch
def test_spec_hinge_suppresses_forbidden_action_in_precondition():
    """Labels say Right everywhere; only the hinge keeps Right from being the argmax where s_x >= 0.9."""
    pytest.importorskip("torch")
    from fearl.train.bc import train_module_s

    spec = _small_spec()
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.random((1500, 2)), rng.uniform(-1, 1, (1500, 3))], axis=1)
    y = np.zeros(len(x), dtype=np.int64)  # always Right
    shares = {}
    for w in (0.0, 1.0):
        net, _ = train_module_s(x, y, n_actions=4, cfg=_tiny_cfg(epochs=15, spec_weight=w), spec=spec)
        chk = forall_z_check(net, spec, n=2000, n_points=100, seed=1, prove=False)["properties"]["p1_right"]
        shares[w] = chk
        outside = np.concatenate([rng.uniform(0, 0.8, (500, 1)), rng.random((500, 1)), rng.uniform(-1, 1, (500, 3))], 1)
        assert np.mean(np.argmax(net.forward(outside), axis=1) == 0) > 0.95  # still imitates outside the band
    assert shares[0.0]["joint_violation_share"] > 0.9
    assert shares[1.0]["joint_violation_share"] < 0.01
    assert shares[1.0]["falsified_share"] < 0.05  # also against the verifiers' z-falsifier


@pytest.mark.torch
def test_training_is_deterministic_per_seed():
    pytest.importorskip("torch")
    from fearl.train.bc import train_module_s

    x, y = _synthetic(600)
    spec = _small_spec()
    a, _ = train_module_s(x, y, n_actions=4, cfg=_tiny_cfg(epochs=3, spec_weight=1.0), spec=spec)
    b, _ = train_module_s(x, y, n_actions=4, cfg=_tiny_cfg(epochs=3, spec_weight=1.0), spec=spec)
    c, _ = train_module_s(x, y, n_actions=4, cfg=_tiny_cfg(epochs=3, spec_weight=1.0, seed=1), spec=spec)
    assert a.digest == b.digest
    assert a.digest != c.digest


@pytest.mark.torch
def test_exported_onnx_reloads_and_matches(tmp_path):
    pytest.importorskip("torch")
    import onnxruntime as ort

    from fearl.nn.onnx_io import load_onnx, save_onnx
    from fearl.train.bc import train_module_s

    x, y = _synthetic(600)
    net, _ = train_module_s(x, y, n_actions=4, cfg=_tiny_cfg(epochs=3))
    net = pad_context(net, 9)
    path = save_onnx(net, tmp_path / "m.onnx")
    back = load_onnx(path)
    xs = np.random.default_rng(0).uniform(-1, 1, (100, 9))
    np.testing.assert_allclose(back.forward(xs), net.forward(xs), rtol=1e-5, atol=1e-5)
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    name = sess.get_inputs()[0].name
    y_rt = sess.run(None, {name: xs.astype(np.float32)})[0]
    np.testing.assert_allclose(y_rt, back.forward(xs), rtol=1e-4, atol=1e-4)
    assert np.all(np.asarray(back.weights[0])[:, 5:] == 0.0)  # padding survives the round trip


@pytest.mark.torch
def test_train_bc_end_to_end_playground(tmp_path):
    pytest.importorskip("torch")
    pytest.importorskip("gymnasium")
    from fearl.cli.train_cmd import _expert_factory
    from fearl.nn.onnx_io import load_onnx
    from fearl.train.bc import train_bc

    cfg = BCConfig(episodes=3, dagger_rounds=1, dagger_episodes=1, epochs=2, spec_samples=32, spec_pgd_steps=1,
                   eval_episodes=2, check_samples=200, check_points=10, seed=0)
    card = train_bc("fearl/Playground-v0", _expert_factory, tmp_path, cfg=cfg, spec_path=PLAYGROUND, log=lambda m: None)
    for f in ("module_s.onnx", "model_card.md", "model_card.json", "training_history.json", "training_curve.png"):
        assert (tmp_path / f).is_file(), f
    spec = load_spec(PLAYGROUND)
    net = load_onnx(tmp_path / "module_s.onnx")
    assert net.input_dim == spec.n_inputs == 2 + 64  # padded to the spec's context size
    assert card["d_c"] == 64 and card["d_c_used"] == 23
    assert np.all(np.asarray(net.weights[0])[:, 2 + 23:] == 0.0)
    assert card["digest"] == net.digest
    assert card["evaluation"]["expert"]["success_rate"] == 1.0
    assert set(card["forall_z_check"]["properties"]) == {p.name for p in spec.properties}
    assert json.loads((tmp_path / "model_card.json").read_text())["digest"] == net.digest
    assert "Measured over 2 seeded episodes" in (tmp_path / "model_card.md").read_text()
    hist = json.loads((tmp_path / "training_history.json").read_text())
    assert len(hist) == 2 * cfg.epochs and {h["round"] for h in hist} == {0, 1}


@pytest.mark.torch
def test_spec_hinge_drops_indoor_conflict_samples():
    torch = pytest.importorskip("torch")
    from fearl.train.bc import _spec_tensors, spec_hinge

    spec = load_spec(INDOOR)
    props = _spec_tensors(spec, torch)
    # inner faces: every lidar <= 0.2 bound is an upper face (+1); unconstrained rays 0
    assert props[0][4][0, :3].tolist() == [1.0, 1.0, 1.0] and props[0][4][0, 3:].abs().sum() == 0
    model = torch.nn.Sequential(torch.nn.Linear(23, 8), torch.nn.ReLU(), torch.nn.Linear(8, 3)).double()
    g = torch.Generator().manual_seed(0)
    loss, kept = spec_hinge(model, props, 12, 4000, 0.5, g, torch, pgd_steps=2, edge_prob=1.0, edge_share=1.0)
    assert torch.isfinite(loss)
    # uniform in each precondition, (0.2/3)^3 or (0.2/3)^2 of the samples fall in a conflict box
    assert 0.97 < kept < 1.0


# ------------------------------------------------------------------ CLI
def test_cli_check_and_errors(tmp_path):
    from typer.testing import CliRunner

    from fearl.cli.main import app
    from fearl.nn.onnx_io import save_onnx

    spec_path = tmp_path / "small.spec"
    spec_path.write_text(SMALL)
    save_onnx(_const_net(5, [1.0, 0.0, 0.0, 0.0]), tmp_path / "right.onnx")
    runner = CliRunner()
    r = runner.invoke(app, ["train", "check", str(tmp_path / "right.onnx"), "--spec", str(spec_path),
                            "--samples", "200", "--points", "20", "--json", str(tmp_path / "c.json")])
    assert r.exit_code == 0, r.output
    assert "p1_right" in r.output and "100.0000%" in r.output
    assert json.loads((tmp_path / "c.json").read_text())["properties"]["p1_right"]["falsified_share"] == 1.0
    r = runner.invoke(app, ["train", "check", str(tmp_path / "right.onnx"), "--spec", str(PLAYGROUND)])
    assert r.exit_code != 0 and "66" in r.output
    r = runner.invoke(app, ["train", "bc", "nowhere", "--out", str(tmp_path / "o")])
    assert r.exit_code != 0 and "unknown environment" in r.output


def test_bc_never_resets_on_evaluation_seeds(tmp_path, monkeypatch):
    """``train_bc`` measured its student on ``fearl eval``'s own first block (``1_000_000 + i``) and the
    shipped BC configs were picked by that figure; it now validates on ``VAL_SEED0 + i`` (eleventh pass)."""
    from fearl.envs.experts import expert_for
    from fearl.envs.playground import PlaygroundEnv
    from fearl.train.bc import BCConfig, train_bc
    from fearl.train.common import EVAL_SEED0, VAL_SEED0

    seen = []
    orig = PlaygroundEnv.reset

    def rec(self, *, seed=None, options=None):
        seen.append(seed)
        return orig(self, seed=seed, options=options)

    monkeypatch.setattr(PlaygroundEnv, "reset", rec)
    cfg = BCConfig(episodes=2, dagger_rounds=1, dagger_episodes=2, epochs=1, eval_episodes=3, check_samples=0,
                   spec_weight=0.0, max_steps=30)
    card = train_bc("fearl/Playground-v0", lambda env: (lambda e, _x=expert_for(env): _x.act(e.unwrapped)), tmp_path,
                    cfg=cfg, log=lambda *_: None)
    seeds = {s for s in seen if s is not None}
    assert seeds and not any(s >= EVAL_SEED0 for s in seeds)
    assert {VAL_SEED0, VAL_SEED0 + 1, VAL_SEED0 + 2} <= seeds
    assert card["evaluation"]["seeds"].startswith(str(VAL_SEED0))
    assert "validation seeds" in (tmp_path / "model_card.md").read_text()


def test_regression_train_bc_env_monitors_the_runs_spec(tmp_path, monkeypatch):
    """Thirteenth pass: ``train_bc(spec_path=X)`` trained, padded and sample-checked against ``X`` but made
    its env with ``gym.make(env_id)``, whose monitor counts the env's shipped spec: the card's
    ``evaluation.student.violation_rate`` counted another spec's violations (the ppo/head/sft trainers
    were fixed in an earlier pass)."""
    import gymnasium as gym

    from fearl.train.bc import train_bc

    spec = tmp_path / "custom.spec"
    spec.write_text(PLAYGROUND.read_text() + "\n(property custom_half_right\n  (when (in s_x 0.5 1))\n  (forbid Right))\n")
    seen = []
    real_make = gym.make

    class _Made(Exception):
        pass

    def make(env_id, **kw):
        seen.append(real_make(env_id, **kw).unwrapped.monitor.names)
        raise _Made

    monkeypatch.setattr(gym, "make", make)
    with pytest.raises(_Made):
        train_bc("fearl/Playground-v0", lambda env: (lambda e: 0), tmp_path / "out", cfg=BCConfig(),
                 spec_path=str(spec), log=lambda *_: None)
    assert "custom_half_right" in seen[0]
