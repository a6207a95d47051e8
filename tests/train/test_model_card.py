"""Model card: TOML round trip, measured sections added by `fearl train card`."""

import json
import subprocess
import sys
from pathlib import Path

from typer.testing import CliRunner

from fearl.spec import load_spec

ROOT = Path(__file__).resolve().parents[2]


def _card(tmp_path, spec="specs/playground.spec"):
    from fearl.train.model_card import write

    card = {"env_id": "fearl/Playground-v0", "spec": spec,
            "module_s": {"file": "module_s.onnx", "architecture": "MLP 66-32-32-4, ReLU", "digest": "ab" * 32},
            "module_c": {"folder": "module_c", "text_backbone": "t", "vision_backbone": "v", "lora": None, "d_c": 64,
                         "parameters": 1, "weights_sha256": "0"},
            "config": {}, "training": {"procedure": "ppo", "warm_start": None, "seconds": {"total": 1.0}},
            "evaluation": None, "certificates": None}
    write(card, tmp_path)
    return tmp_path


def test_card_command_records_eval_and_certificate(tmp_path):
    from fearl.cli.main import app

    folder = _card(tmp_path / "pol", spec="tests/data/tiny.spec")  # the spec c.json is about (relative to the checkout)
    (folder / "module_s.onnx").write_bytes((ROOT / "tests/data/tiny_safe.onnx").read_bytes())  # what c.json is about
    cert = tmp_path / "c.json"
    r = subprocess.run([sys.executable, "-m", "fearl.cli.main", "verify", str(ROOT / "tests/data/tiny_safe.onnx"),
                        str(ROOT / "tests/data/tiny.spec"), "--backend", "enumerate", "--out", str(cert), "-q"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-500:]
    rates = {"success_rate": 0.9, "success_se": 0.01, "violation_rate": 0.0, "violation_se": 0.0,
             "collision_rate": 0.05}
    ev = {"episodes": 100, "seeds": 3, "seed_range": "x", "unshielded": rates,
          "shielded": {**rates, "override_rate": 0.001}}
    (tmp_path / "e.json").write_text(json.dumps(ev))
    res = CliRunner().invoke(app, ["train", "card", str(folder), "--eval", str(tmp_path / "e.json"),
                                   "--cert", f"enumerate={cert}"])
    assert res.exit_code == 0, res.output
    card = json.loads((folder / "model_card.json").read_text())
    assert card["evaluation"]["shielded"]["override_rate"] == 0.001
    assert card["certificates"]["enumerate"]["certified_share"] == 1.0
    assert card["certificates"]["enumerate"]["spec_digest"] == load_spec(ROOT / "tests/data/tiny.spec").digest
    md = (folder / "model_card.md").read_text()
    assert "90.0 %" in md and "100.0000 %" in md and "enumerate" in md
    # a certificate outside the policy folder is recorded as not shipped; one inside by its file name
    assert card["certificates"]["enumerate"]["file"].startswith("not shipped")
    (folder / "c.json").write_bytes(cert.read_bytes())
    res = CliRunner().invoke(app, ["train", "card", str(folder), "--cert", f"enumerate={folder / 'c.json'}"])
    assert res.exit_code == 0, res.output
    assert json.loads((folder / "model_card.json").read_text())["certificates"]["enumerate"]["file"] == "c.json"
    bad = CliRunner().invoke(app, ["train", "card", str(folder), "--cert", "nofile"])
    assert bad.exit_code != 0


def test_card_command_heldout_alone_adds_to_the_recorded_evaluation(tmp_path):
    """``--eval-heldout`` without ``--eval`` was silently ignored (exit 0, nothing recorded)."""
    from fearl.cli.main import app

    folder = _card(tmp_path / "pol")
    rates = {"success_rate": 0.9, "success_se": 0.01, "violation_rate": 0.0, "violation_se": 0.0}
    ev = {"episodes": 100, "seeds": 3, "seed_range": "x", "unshielded": rates}
    ho = {"episodes": 50, "seeds": 1, "seed_range": "y", "unshielded": {**rates, "success_rate": 0.8}}
    (tmp_path / "e.json").write_text(json.dumps(ev))
    (tmp_path / "h.json").write_text(json.dumps(ho))
    bad = CliRunner().invoke(app, ["train", "card", str(folder), "--eval-heldout", str(tmp_path / "h.json")])
    assert bad.exit_code != 0  # no evaluation recorded yet to add it to
    assert CliRunner().invoke(app, ["train", "card", str(folder), "--eval", str(tmp_path / "e.json")]).exit_code == 0
    res = CliRunner().invoke(app, ["train", "card", str(folder), "--eval-heldout", str(tmp_path / "h.json")])
    assert res.exit_code == 0, res.output
    card = json.loads((folder / "model_card.json").read_text())
    assert card["evaluation"]["unshielded"]["success_rate"] == 0.9
    assert card["evaluation"]["held_out"]["unshielded"]["success_rate"] == 0.8
    md = (folder / "model_card.md").read_text()
    assert "80.0 %" in md and "held-out paraphrases 50 episodes x 1 seed (k < 1)" in md


def _copy_policy(tmp_path, name: str):
    """A copy of ``models/NAME``'s card and Module S (never modify the shipped folders)."""
    folder = tmp_path / name
    folder.mkdir()
    for f in ("model_card.json", "module_s.onnx"):
        (folder / f).write_bytes((ROOT / "models" / name / f).read_bytes())
    return folder


def test_regression_card_refuses_a_certificate_of_another_module_s(tmp_path):
    """Thirteenth pass: ``--cert`` recorded any certificate's status and share as the folder's own, so the
    Indoor SFT card could be made to say "holds, 100 % certified" with the Playground network's certificate."""
    from fearl.cli.main import app

    folder = _copy_policy(tmp_path, "indoor_sft")
    before = (folder / "model_card.json").read_text()
    other = ROOT / "models/playground/certificate.enumerate.json"
    res = CliRunner().invoke(app, ["train", "card", str(folder), "--cert", f"enumerate={other}"])
    assert res.exit_code == 2, res.output
    assert "model digest" in res.output
    assert (folder / "model_card.json").read_text() == before  # nothing recorded
    # a policy's own certificate is still recorded
    pg = _copy_policy(tmp_path, "playground")
    ok = CliRunner().invoke(app, ["train", "card", str(pg), "--cert", f"enumerate={other}"])
    assert ok.exit_code == 0, ok.output
    assert json.loads((pg / "model_card.json").read_text())["certificates"]["enumerate"]["status"] == "holds"


def test_regression_card_refuses_the_evaluation_of_another_module_s(tmp_path, monkeypatch):
    """Thirteenth pass: ``--eval`` recorded any ``fearl eval`` JSON as the folder's figures (the Indoor SFT card
    took the Playground policy's success and violation rates).  A file from ``fearl eval`` now names the
    evaluated Module S's digest; an older one is bound through the policy folder it names."""
    from fearl.cli.main import app

    monkeypatch.chdir(ROOT)  # the shipped eval.json files name their policy folder relative to the repository
    folder = _copy_policy(tmp_path, "indoor_sft")
    before = (folder / "model_card.json").read_text()
    legacy = ROOT / "models/playground/eval.json"
    assert "module_s_digest" not in json.loads(legacy.read_text())
    res = CliRunner().invoke(app, ["train", "card", str(folder), "--eval", str(legacy)])
    assert res.exit_code == 2 and "digest" in res.output, res.output
    ev = {"episodes": 1, "seeds": 1, "seed_range": "x", "policy": "elsewhere", "module_s_digest": "cd" * 32,
          "unshielded": {"success_rate": 1.0, "violation_rate": 0.0}}
    (tmp_path / "e.json").write_text(json.dumps(ev))
    res = CliRunner().invoke(app, ["train", "card", str(folder), "--eval-heldout", str(tmp_path / "e.json")])
    assert res.exit_code == 2 and "digest" in res.output, res.output
    assert (folder / "model_card.json").read_text() == before
    # the policy's own figures are recorded
    pg = _copy_policy(tmp_path, "playground")
    assert CliRunner().invoke(app, ["train", "card", str(pg), "--eval", str(legacy)]).exit_code == 0



def _copy(tmp_path, model, files=("model_card.json", "model_card.md", "module_s.onnx")):
    """A temporary copy of a shipped policy folder (tests never write under models/)."""
    folder = tmp_path / model
    folder.mkdir(parents=True)
    for f in files:
        (folder / f).write_bytes((ROOT / "models" / model / f).read_bytes())
    return folder


def test_regression_card_refuses_a_certificate_of_another_spec(tmp_path):
    """Thirteenth-pass follow-up: ``--cert`` checked the certificate's model digest but not its spec, so a
    certificate of the SAME network against a weaker spec (here: the Playground spec with one of its four
    properties) went into the card as the policy's "holds, 100 %", under the card's own spec name."""
    from fearl.cli.main import app

    pg = _copy(tmp_path, "playground")
    before = {f: (pg / f).read_bytes() for f in ("model_card.json", "model_card.md")}
    text = (ROOT / "specs/playground.spec").read_text()
    weak = text[: text.index("; s_x in [0, 0.1]")]  # p1 only: a weaker spec, same d_s, d_c and actions
    (tmp_path / "weak.spec").write_text(weak)
    assert [p.name for p in load_spec(tmp_path / "weak.spec").properties] == ["p1_right_boundary"]
    r = subprocess.run([sys.executable, "-m", "fearl.cli.main", "verify", str(pg / "module_s.onnx"),
                        str(tmp_path / "weak.spec"), "--backend", "enumerate", "--out", str(tmp_path / "weak.json"),
                        "-q"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-500:]  # holds: a genuine certificate of this very Module S
    res = CliRunner().invoke(app, ["train", "card", str(pg), "--cert", f"enumerate={tmp_path / 'weak.json'}"])
    assert res.exit_code == 2, res.output
    assert "spec digest" in res.output
    assert {f: (pg / f).read_bytes() for f in before} == before  # nothing written
    # the policy's own certificate (same Module S, the card's spec) is recorded, with the spec's digest
    own = ROOT / "models/playground/certificate.enumerate.json"
    ok = CliRunner().invoke(app, ["train", "card", str(pg), "--cert", f"enumerate={own}"])
    assert ok.exit_code == 0, ok.output
    entry = json.loads((pg / "model_card.json").read_text())["certificates"]["enumerate"]
    assert entry["spec_digest"] == load_spec(ROOT / "specs/playground.spec").digest
    assert "`enumerate` is of this Module S and of the spec `specs/playground.spec`" in (pg / "model_card.md").read_text()


def test_card_refuses_a_certificate_when_the_card_names_no_spec(tmp_path):
    """A card whose spec is missing or cannot be found binds no certificate (nothing written)."""
    from fearl.cli.main import app

    own = ROOT / "models/playground/certificate.enumerate.json"
    for spec in (None, "specs/no_such.spec"):
        pg = _copy(tmp_path / str(spec).replace("/", "_"), "playground")
        card = json.loads((pg / "model_card.json").read_text())
        card["spec"] = spec
        (pg / "model_card.json").write_text(json.dumps(card))
        before = (pg / "model_card.json").read_text()
        res = CliRunner().invoke(app, ["train", "card", str(pg), "--cert", f"enumerate={own}"])
        assert res.exit_code == 2 and "spec" in res.output, res.output
        assert (pg / "model_card.json").read_text() == before


def test_regression_card_of_a_bc_policy_renders_and_stays_in_step(tmp_path):
    """BC cards (``fearl train bc``: Module S alone, no ``module_c`` entry) crashed rendering the markdown with
    ``KeyError: 'module_c'`` after the new .json had been written (exit 1, .json and .md out of step)."""
    from fearl.cli.main import app

    folder = _copy(tmp_path, "indoor")
    shipped = json.loads((folder / "model_card.json").read_text())
    rates = {"success_rate": 0.42, "success_se": 0.01, "violation_rate": 0.0, "violation_se": 0.0,
             "collision_rate": 0.05}
    net_digest = shipped["digest"]
    ev = {"episodes": 100, "seeds": 3, "seed_range": "x", "module_s_digest": net_digest, "unshielded": rates}
    (tmp_path / "e.json").write_text(json.dumps(ev))
    res = CliRunner().invoke(app, ["train", "card", str(folder), "--eval", str(tmp_path / "e.json")])
    assert res.exit_code == 0, res.output
    card = json.loads((folder / "model_card.json").read_text())
    md = (folder / "model_card.md").read_text()
    assert card["evaluation"]["unshielded"]["success_rate"] == 0.42
    assert card["bc_evaluation"] == shipped["evaluation"]  # train_bc's own validation figures are kept
    assert "# Module S model card: fearl/IndoorNav-v0" in md and "42.0 %" in md
    assert "36.00%" in md  # train_bc's validation table, still there
    # a certificate of this Module S and the card's spec goes into a BC card too (and into its markdown)
    pbc = _copy(tmp_path, "playground-bc")
    r = subprocess.run([sys.executable, "-m", "fearl.cli.main", "verify", str(pbc / "module_s.onnx"),
                        str(ROOT / "specs/playground.spec"), "--backend", "enumerate", "--out",
                        str(tmp_path / "c.json"), "-q"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-500:]
    res = CliRunner().invoke(app, ["train", "card", str(pbc), "--cert", f"enumerate={tmp_path / 'c.json'}"])
    assert res.exit_code == 0, res.output
    card = json.loads((pbc / "model_card.json").read_text())
    md = (pbc / "model_card.md").read_text()
    assert card["certificates"]["enumerate"]["status"] == "holds" and "## Certificates (`fearl verify`)" in md
    assert card["evaluation"] == json.loads((ROOT / "models/playground-bc/model_card.json").read_text())["evaluation"]
    # --eval-heldout alone has no `fearl eval` evaluation to add to on a fresh BC card
    fresh = _copy(tmp_path / "fresh", "outdoor")
    bad = CliRunner().invoke(app, ["train", "card", str(fresh), "--eval-heldout", str(tmp_path / "e.json")])
    assert bad.exit_code == 2, bad.output


def test_card_update_is_atomic_when_rendering_fails(tmp_path, monkeypatch):
    """The .md is rendered before either file is written: a renderer that fails leaves the old pair."""
    import pytest

    from fearl.train import model_card

    folder = _card(tmp_path / "pol")
    before = {f: (folder / f).read_text() for f in ("model_card.json", "model_card.md")}

    def boom(card):
        raise KeyError("module_c")

    monkeypatch.setattr(model_card, "render", boom)
    with pytest.raises(KeyError):
        model_card.update(folder, certificates={"x": {"status": "holds"}})
    assert {f: (folder / f).read_text() for f in before} == before
    assert sorted(p.name for p in folder.iterdir()) == ["model_card.json", "model_card.md"]  # no temporary left
