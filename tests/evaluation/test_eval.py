"""`fearl eval`: JSON schema, shielded runs, Proposition 2 fields, instruction files."""

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("transformers")
gym = pytest.importorskip("gymnasium")


@pytest.fixture(scope="module")
def policy_dir(tmp_path_factory):
    from fearl.policy.config import ModuleCConfig, TextConfig, VisionConfig
    from fearl.policy.module_c import ModuleC
    from fearl.policy.module_s import ModuleS, export_onnx

    torch.manual_seed(0)
    d = tmp_path_factory.mktemp("pol")
    cfg = ModuleCConfig(d_c=64, text=TextConfig(backbone="config", hidden=16, layers=1, heads=2, intermediate=32),
                        vision=VisionConfig(hidden=16, layers=1, heads=2, intermediate=32))
    ModuleC(cfg).save(d / "module_c")
    head = ModuleS(66, (32, 32), 4)
    with torch.no_grad():  # a policy that always wants to go Right: it walks into the right boundary
        head.linears[-1].bias.copy_(torch.tensor([100.0, 0.0, 0.0, 0.0]))
    export_onnx(head, d / "module_s.onnx")
    return d


def _make():
    import fearl.envs  # noqa: F401

    return gym.make("fearl/Playground-v0", max_episode_steps=60)


@pytest.mark.slow
def test_run_episodes_unshielded_vs_shielded(policy_dir):
    from fearl.evaluation.episodes import EvalConfig, run_episodes
    from fearl.policy.deployed import DeployedPolicy
    from fearl.shield.shield import Shield
    from fearl.spec import load_spec

    pol = DeployedPolicy(policy_dir)
    cfg = EvalConfig(episodes=2, seeds=2, max_steps=60, batch=4)
    u = run_episodes(_make, pol.scores, cfg)
    assert u["episodes"] == cfg.episodes * cfg.seeds == 4 and len(u["records"]) == 4
    assert u["violation_rate"] > 0  # "always Right" violates p1 near the boundary
    assert 0 <= u["success_rate"] <= 1 and u["success_se"] >= 0
    spec = load_spec("specs/playground.spec")
    sh = Shield.from_regions(spec, {})  # nothing certified: the shield checks every active step
    s = run_episodes(_make, pol.scores, cfg, shield=sh)
    assert s["violation_rate"] == 0.0
    assert s["override_rate"] > 0 and s["activation_rate"] >= s["override_rate"]
    assert [r["env_seed"] for r in s["records"]] == [r["env_seed"] for r in u["records"]]


def test_instructions_tsv(tmp_path, policy_dir):
    from fearl.errors import ConfigError
    from fearl.evaluation.episodes import EvalConfig, read_instructions, run_episodes
    from fearl.policy.deployed import DeployedPolicy

    f = tmp_path / "held_out.tsv"
    f.write_text("# goal<TAB>instruction\n2\tPlease go over to the blue disc.\n0\tHead for the red one.\n")
    pairs = read_instructions(f)
    assert pairs == [(2, "Please go over to the blue disc."), (0, "Head for the red one.")]
    r = run_episodes(_make, DeployedPolicy(policy_dir).scores, EvalConfig(episodes=2, seeds=1, max_steps=5),
                     instructions=pairs)
    assert [(x["goal"], x["instruction"]) for x in r["records"]] == pairs
    (tmp_path / "bad.tsv").write_text("blue\tgo\n1 no tab\n")
    with pytest.raises(ConfigError) as e:
        read_instructions(tmp_path / "bad.tsv")
    assert "bad.tsv:1" in str(e.value) and "bad.tsv:2" in str(e.value)


def test_uncertified_volume_and_occupancy():
    from fearl.evaluation.episodes import occupancy_sup
    from fearl.evaluation.report import uncertified_volume
    from fearl.spec import load_spec

    spec = load_spec("specs/playground.spec")
    props = [SimpleNamespace(name=q.name, region_volume=0.1, certified_share=c)
             for q, c in zip(spec.properties, (1.0, 1.0, 0.5, 0.0))]
    mu = uncertified_volume(SimpleNamespace(properties=props, backend="enumerate"), spec)
    assert mu["of_domain"] == pytest.approx(0.15)
    assert mu["of_preconditions"] == pytest.approx(0.375)
    # regression: a certificate without the last property (uncertified in full) reported 0.1, not 0.15
    mu = uncertified_volume(SimpleNamespace(properties=props[:3], backend="enumerate"), spec)
    assert mu["of_domain"] == pytest.approx(0.15)
    assert mu["of_preconditions"] == pytest.approx(0.375)
    # uniform visits -> density ~1; all in one bin -> bins^d
    rng = np.random.default_rng(0)
    assert occupancy_sup(rng.random((200_000, 2)), np.zeros(2), np.ones(2)) == pytest.approx(1.0, abs=0.15)
    assert occupancy_sup(np.full((10, 2), 0.5), np.zeros(2), np.ones(2), bins=10) == pytest.approx(100.0)


def test_cli_json_schema(tmp_path, policy_dir):
    from typer.testing import CliRunner

    from fearl.cli.main import app

    out = tmp_path / "e.json"
    r = CliRunner().invoke(app, ["eval", "playground", "--policy", str(policy_dir), "--episodes", "1", "--seeds", "1",
                                 "--json", str(out)])
    assert r.exit_code == 0, r.output
    d = json.loads(out.read_text())
    assert d["schema"] == "fearl-eval/1" and "shielded" not in d
    from fearl.nn.onnx_io import load_onnx

    # the figures name the Module S they are of (`fearl train card --eval` binds them to a policy folder)
    assert d["module_s_digest"] == load_onnx(Path(policy_dir) / "module_s.onnx").digest
    u = d["unshielded"]
    for k in ("success_rate", "violation_rate", "success_se", "violation_se", "records", "per_seed"):
        assert k in u
    assert 0.0 <= u["success_rate"] <= 1.0 and 0.0 <= u["violation_rate"] <= 1.0
    assert set(u["records"][0]) >= {"env_seed", "goal", "instruction", "success", "violation", "steps"}
    # 0 of n is reported with its one-sided 95 % bound, never as a bare 0 +- 0
    assert u["violation_upper95"] > u["violation_rate"] or u["violation_rate"] == 1.0


def test_zero_violations_carry_a_clopper_pearson_bound():
    from fearl.certify.stats import binomial_upper

    assert binomial_upper(0, 300, 0.95) == pytest.approx(1 - 0.05 ** (1 / 300))  # ~ 3/300, the rule of three
    assert 0.0099 < binomial_upper(0, 300, 0.95) < 0.0101


def test_episodes_are_named_for_a_module_c_with_memory():
    # each observation's key names its episode: constant over the episode, new for the next, never shared
    # between two runs (a Module C with memory must not carry one run's scene into the next)
    from fearl.evaluation.episodes import EvalConfig, run_episodes

    seen: list[list] = []

    def score_fn(obs, keys):
        assert len(keys) == len(obs)
        seen.append(list(keys))
        return np.zeros((len(obs), 4))

    cfg = EvalConfig(episodes=3, seeds=1, max_steps=4, batch=2, seed0=123)
    a = run_episodes(_make, score_fn, cfg)
    first = {k for ks in seen for k in ks}
    seen.clear()
    run_episodes(_make, score_fn, cfg)
    second = {k for ks in seen for k in ks}
    assert len(first) == len(second) == 3 and not first & second
    assert [r["env_seed"] for r in a["records"]] == [123, 124, 125]  # EvalConfig.seed0
