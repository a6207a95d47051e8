"""Every shipped certificate passes the independent re-check (``fearl certificate check``).

The Indoor one guards a real regression: its Module S has one weight of 2.26e-8, below the
MILP's ``trust_small``, and the re-check used to leave it INCOMPLETE after 660 s.
"""

import json
from pathlib import Path

import pytest

from fearl.certify.api import load_net, load_spec_arg
from fearl.certify.certificate import Certificate
from fearl.certify.recheck import ACCEPTED, recheck

MODELS = Path(__file__).resolve().parents[2] / "models"

FAST = [("playground", "certificate.enumerate.json"), ("playground", "certificate.eprove.json"),
        ("playground", "certificate.eprove-joint-z.json"), ("indoor_sft", "certificate.enumerate.json.gz")]
SLOW = [("outdoor_sft", "certificate.enumerate.json.gz"), ("outdoor_sft", "certificate.eprove.json.gz"),
        ("indoor_sft", "certificate.eprove.json.gz")]  # 166 s


def _check(folder: str, name: str):
    root = MODELS / folder
    card = json.loads((root / "model_card.json").read_text())
    spec = root.parents[1] / card["spec"] if card.get("spec") else None
    net, _ = load_net(root / "module_s.onnx", None)
    # no overall limit: the verdict must not depend on the machine's speed (per box 2 s, as the CLI)
    return recheck(Certificate.load(root / name), net, load_spec_arg(spec), timeout=None)


@pytest.mark.parametrize("folder,name", FAST)
def test_shipped_certificate_is_accepted(folder, name):
    rep = _check(folder, name)
    assert rep.verdict == ACCEPTED, (rep.reasons, rep.unchecked[:5])
    assert rep.counts["proved_rechecked"] == rep.counts["proved_boxes"]


@pytest.mark.slow
@pytest.mark.parametrize("folder,name", SLOW)
def test_shipped_certificate_is_accepted_slow(folder, name):
    rep = _check(folder, name)
    assert rep.verdict == ACCEPTED, (rep.reasons, rep.unchecked[:5])
