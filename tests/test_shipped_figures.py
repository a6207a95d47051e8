"""The shipped models' figures in the docs agree with the shipped artifacts.

Every figure about a shipped model -- in its ``model_card.md`` / ``model_card.json``, in
README.md's "Shipped models" table and in ``docs/reproduction*.md`` -- is parsed out of the text
(a regex per figure) and compared with the same figure RECOMPUTED from the artifact it comes
from:

* success / violation / collision / override rates and their binomial standard errors: from the
  per-episode ``records`` of ``eval.json`` / ``eval_heldout.json`` (their summary fields are
  checked against the records too, not trusted);
* certified / refuted / undecided shares, proof shares, box counts and statuses: from the boxes
  of the shipped ``certificate.*.json[.gz]`` files (parsed with ``Certificate.load``; volumes are
  computed here with numpy, as a share of the precondition volume of the spec the certificate
  names, the precondition boxes read from the spec);
* Module S digests and input sizes: from ``module_s.onnx`` (``fearl.load_network``), and the
  certificates' model / spec digests against the ONNX file and the spec the card names.

A doc figure agrees with an artifact value when it equals the value rounded to the figure's own
number of decimals (either way at an exact half). A regex that stops matching fails the test too:
when a sentence is rewritten, its pattern here is rewritten with it.  No verification and no
episodes are run (a few seconds in all).
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest

import fearl
from fearl.certify.certificate import Certificate
from fearl.result import Status, combine

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"

#: Folders with an evaluation (eval.json, eval_heldout.json) and shipped certificates.
EVALUATED = ("playground", "playground_plan", "outdoor_sft", "indoor_sft", "indoor_sft_ppo")
#: Behaviour-cloned models on privileged z: a card and an ONNX file, no eval.json or certificate.
BC_MODELS = ("playground-bc", "outdoor", "indoor")
SHIPPED = EVALUATED + BC_MODELS


# --------------------------------------------------------------------------- text
def norm(text: str) -> str:
    """Whitespace collapsed to single spaces, so patterns do not depend on line breaks."""
    return re.sub(r"\s+", " ", text)


@lru_cache(maxsize=None)
def doc(rel: str) -> str:
    return norm((ROOT / rel).read_text(encoding="utf-8"))


@lru_cache(maxsize=None)
def raw_lines(rel: str) -> tuple[str, ...]:
    return tuple((ROOT / rel).read_text(encoding="utf-8").splitlines())


def readme_row(model: str) -> str:
    rows = [ln for ln in raw_lines("README.md") if ln.startswith(f"| `models/{model}/")]
    assert len(rows) == 1, f"README.md: expected one 'Shipped models' row for models/{model}/, found {len(rows)}"
    return norm(rows[0])


def agrees(text: str, value: float) -> bool:
    """``text`` (a figure as printed) equals ``value`` rounded to ``text``'s decimals."""
    s = text.replace(",", "")
    decimals = len(s.split(".")[1]) if "." in s else 0
    return abs(float(s) - float(value)) <= 0.5 * 10.0 ** -decimals + 1e-9


@dataclass(frozen=True)
class Prefix:
    """An abbreviated digest: the printed text must be a prefix (>= 8 hex digits) of ``full``."""

    full: str


def check_figures(where: str, groups: tuple, expected: list) -> None:
    assert len(groups) == len(expected), f"{where}: pattern has {len(groups)} groups, {len(expected)} expected values"
    bad = []
    for i, (got, want) in enumerate(zip(groups, expected)):
        if want is None:
            continue
        if isinstance(want, Prefix):
            ok = len(got) >= 8 and want.full.startswith(got)
        elif isinstance(want, str):
            ok = got == want
        else:
            ok = got is not None and not (isinstance(want, float) and math.isnan(want)) and agrees(got, want)
        if not ok:
            shown = want.full if isinstance(want, Prefix) else (round(want, 6) if isinstance(want, float) else want)
            bad.append(f"figure {i + 1}: docs say {got!r}, artifact gives {shown!r}")
    assert not bad, f"{where}: " + "; ".join(bad)


# --------------------------------------------------------------------------- artifacts: evaluations
@dataclass(frozen=True)
class EvalFigures:
    """Figures recomputed from one policy's per-episode records (rates in %)."""

    n: int
    steps: int
    successes: int
    collisions: int
    violations: int
    success: float
    success_se: float
    violation: float
    violation_se: float
    collision: float
    out_of_bounds: float
    override: float  # % of steps whose action the shield replaced
    mean_steps: float
    per_seed: tuple[float, ...]
    failures: int
    timeouts: int
    timeout_steps: tuple[int, ...]
    instructions: int


def _pct_se(k: int, n: int) -> tuple[float, float]:
    p = k / n
    return 100.0 * p, 100.0 * math.sqrt(p * (1.0 - p) / n)


@lru_cache(maxsize=None)
def eval_json(model: str, heldout: bool = False) -> dict:
    return json.loads((MODELS / model / ("eval_heldout.json" if heldout else "eval.json")).read_text())


@lru_cache(maxsize=None)
def ev(model: str, heldout: bool = False, shielded: bool = False) -> EvalFigures:
    recs = eval_json(model, heldout)["shielded" if shielded else "unshielded"]["records"]
    n = len(recs)
    k = {key: sum(bool(r[key]) for r in recs) for key in ("success", "violation", "collision", "out_of_bounds")}
    steps = sum(int(r["steps"]) for r in recs)
    seeds = sorted({r["seed_index"] for r in recs})
    per_seed = tuple(100.0 * np.mean([bool(r["success"]) for r in recs if r["seed_index"] == s]) for s in seeds)
    fails = [r for r in recs if not r["success"]]
    timeouts = [r for r in fails if not r["collision"] and not r["out_of_bounds"]]
    return EvalFigures(
        n=n, steps=steps, successes=k["success"], collisions=k["collision"], violations=k["violation"],
        success=_pct_se(k["success"], n)[0], success_se=_pct_se(k["success"], n)[1],
        violation=_pct_se(k["violation"], n)[0], violation_se=_pct_se(k["violation"], n)[1],
        collision=_pct_se(k["collision"], n)[0], out_of_bounds=_pct_se(k["out_of_bounds"], n)[0],
        override=100.0 * sum(int(r["overrides"]) for r in recs) / steps if steps else 0.0,
        mean_steps=steps / n, per_seed=per_seed, failures=len(fails), timeouts=len(timeouts),
        timeout_steps=tuple(sorted({int(r["steps"]) for r in timeouts})),
        instructions=len({r["instruction"] for r in recs}),
    )


def shield_stats(model: str, heldout: bool = False) -> dict:
    return eval_json(model, heldout)["shielded"]["shield_stats"]


def same(a: float, b: float) -> float:
    """``a`` when two figures a doc states as one are equal in the artifacts, else NaN (fails)."""
    return a if abs(a - b) < 1e-9 else float("nan")


# --------------------------------------------------------------------------- artifacts: certificates
@dataclass(frozen=True)
class CertFigures:
    """Figures recomputed from one certificate's boxes (shares in % of the precondition volume)."""

    path: Path
    cert: Certificate
    status: str  # recomputed from the boxes
    certified: float
    refuted: float
    undecided: float
    proofs: float  # certified with an EXACT / SOUND guarantee
    uncertified_of_domain: float  # (refuted + undecided) volume / sensor-domain volume, %
    n_boxes: int
    n_certified: int
    n_refuted: int
    n_sampled: int  # certified boxes whose guarantee is probabilistic
    seconds: float
    per_property: dict = field(default_factory=dict)  # name -> (recomputed status, certified %)
    partition_errors: tuple[str, ...] = ()


def _volumes(records) -> float:
    if not records:
        return 0.0
    lo = np.array([r.box.lo for r in records], dtype=np.float64)
    hi = np.array([r.box.hi for r in records], dtype=np.float64)
    return float(np.prod(hi - lo, axis=1).sum())


def _box_volume(box) -> float:
    return float(np.prod(np.asarray(box.hi, dtype=np.float64) - np.asarray(box.lo, dtype=np.float64)))


@lru_cache(maxsize=None)
def spec(path: str):
    return fearl.load_spec(ROOT / path)


@lru_cache(maxsize=None)
def network(model: str):
    return fearl.load_network(MODELS / model / "module_s.onnx")


def cert_paths(model: str) -> list[Path]:
    return sorted(p for p in (MODELS / model).glob("certificate.*") if p.name.endswith((".json", ".json.gz")))


def cert_name(path: Path) -> str:
    return path.name[len("certificate."):].split(".json")[0]


@lru_cache(maxsize=None)
def cf(model: str, name: str) -> CertFigures:
    path = next(p for p in cert_paths(model) if cert_name(p) == name)
    c = Certificate.load(path)
    sp = spec(c.spec["path"])
    tot_pre = tot_c = tot_r = tot_u = tot_p = 0.0
    per_property, problems, statuses = {}, [], []
    assert [p.name for p in c.properties] == [p.name for p in sp.properties], f"{path}: properties differ from the spec's"
    for p, prop in zip(c.properties, sp.properties):
        assert len(prop.sensor_boxes) == 1, f"{prop.name}: precondition is a union of boxes; measure its union here"
        pre = _box_volume(prop.sensor_boxes[0])
        vc, vr, vu = _volumes(p.certified), _volumes(p.refuted), _volumes(p.undecided)
        vp = _volumes([r for r in p.certified if r.is_proof])
        if abs(vc + vr + vu - pre) > 1e-9 * pre:
            problems.append(f"{p.name}: boxes measure {vc + vr + vu!r}, precondition {pre!r}")
        if abs(p.region_volume - pre) > 1e-9 * pre:
            problems.append(f"{p.name}: region_volume {p.region_volume!r}, precondition {pre!r}")
        # the status rule (docs/certificate-schema.md); TIMEOUT / ERROR record how a run stopped,
        # which the boxes cannot tell: accepted only where boxes are left undecided
        if p.refuted:
            st = Status.VIOLATED
        elif not p.undecided and p.certified and all(r.is_proof for r in p.certified):
            st = Status.HOLDS
        elif p.undecided and p.status in (Status.TIMEOUT, Status.ERROR):
            st = p.status
        else:
            st = Status.UNKNOWN
        statuses.append(st)
        per_property[p.name] = (st.value, 100.0 * vc / pre)
        tot_pre, tot_c, tot_r, tot_u, tot_p = tot_pre + pre, tot_c + vc, tot_r + vr, tot_u + vu, tot_p + vp
    domain = _box_volume(sp.sensor_domain)
    recs = [r for p in c.properties for r in p.certified]
    return CertFigures(
        path=path, cert=c, status=combine(statuses).value,
        certified=100.0 * tot_c / tot_pre, refuted=100.0 * tot_r / tot_pre, undecided=100.0 * tot_u / tot_pre,
        proofs=100.0 * tot_p / tot_pre, uncertified_of_domain=100.0 * (tot_r + tot_u) / domain,
        n_boxes=sum(p.n_boxes for p in c.properties), n_certified=len(recs),
        n_refuted=sum(len(p.refuted) for p in c.properties), n_sampled=sum(not r.is_proof for r in recs),
        seconds=float(c.timings.get("total", c.seconds)), per_property=per_property, partition_errors=tuple(problems),
    )


def holds_count(model: str, name: str) -> int:
    return sum(st == "holds" for st, _ in cf(model, name).per_property.values())


def none_if_zero(n: int, word: str) -> str:
    return word if n == 0 else str(n)


# --------------------------------------------------------------------------- cards
@lru_cache(maxsize=None)
def card(model: str) -> dict:
    return json.loads((MODELS / model / "model_card.json").read_text())


@lru_cache(maxsize=None)
def card_md(model: str) -> str:
    return (MODELS / model / "model_card.md").read_text(encoding="utf-8")


def card_spec(model: str) -> str:
    return card(model)["spec"]


def card_digest(model: str) -> str:
    c = card(model)
    return c["module_s"]["digest"] if "module_s" in c else c["digest"]


CERTS = [(m, cert_name(p)) for m in EVALUATED for p in cert_paths(m)]


# =========================================================================== Module S files
@pytest.mark.parametrize("model", SHIPPED)
def test_card_digest_is_the_onnx_digest(model):
    net = network(model)
    assert card_digest(model) == net.digest, f"models/{model}/model_card.json: digest is not module_s.onnx's"
    printed = re.findall(r"(?:(?<!spec )digest|sha256 of weights):? `([0-9a-f]+)\.\.\.`", card_md(model))
    assert printed, f"models/{model}/model_card.md: no Module S digest found"
    for d in printed:
        assert net.digest.startswith(d) and len(d) >= 8, f"models/{model}/model_card.md: digest {d}... is not module_s.onnx's"
    sha = card(model).get("module_s", {}).get("sha256")
    if sha is not None:
        assert sha == hashlib.sha256((MODELS / model / "module_s.onnx").read_bytes()).hexdigest()


@pytest.mark.parametrize("model", SHIPPED)
def test_input_sizes_match_the_onnx_and_spec(model):
    net, sp = network(model), spec(card_spec(model))
    m = re.search(r"(\d+) \+ (\d+) inputs", readme_row(model))
    assert m, f"README.md row of models/{model}/: no 'd_s + d_c inputs'"
    ds, dc = int(m.group(1)), int(m.group(2))
    assert (ds, dc) == (sp.d_s, sp.d_c), f"README.md: {ds} + {dc} inputs, {card_spec(model)} has {sp.d_s} + {sp.d_c}"
    assert ds + dc == net.input_dim, f"README.md: {ds} + {dc} inputs, module_s.onnx has {net.input_dim}"
    assert net.output_dim == sp.n_outputs
    arch = re.search(r"MLP (\d+(?:-\d+)+), ReLU", card_md(model))
    assert arch, f"models/{model}/model_card.md: no architecture"
    sizes = [int(x) for x in arch.group(1).split("-")]
    assert sizes == [net.input_dim, *net.hidden_sizes, net.output_dim], f"card says MLP {arch.group(1)}"
    dims = re.search(r"d_s = (\d+), d_c = (\d+)", card_md(model))
    if dims:  # the BC cards
        assert (int(dims.group(1)), int(dims.group(2))) == (sp.d_s, sp.d_c)
    z = re.search(r"`\[-1,1\]\^(\d+)`", readme_row(model))
    if z:
        assert int(z.group(1)) == sp.d_c


@pytest.mark.parametrize("model", SHIPPED)
def test_readme_names_the_cards_spec(model):
    row = readme_row(model)
    m = re.search(r"\| `(specs/[^`]+\.spec)`(?: \((?:the same )?(\d+) properties)?", row)
    assert m, f"README.md row of models/{model}/: no spec"
    assert m.group(1) == card_spec(model)
    if m.group(2):
        assert int(m.group(2)) == len(spec(card_spec(model)).properties)


@pytest.mark.parametrize("model", BC_MODELS)
def test_bc_success_figures(model):
    e = card(model)["evaluation"]
    m = re.search(r"\| (\d+) % \(expert (\d+) %\) \|", readme_row(model))
    assert m, f"README.md row of models/{model}/: no 'N % (expert M %)'"
    check_figures(f"README.md models/{model}/", m.groups(),
                  [100 * e["student"]["success_rate"], 100 * e["expert"]["success_rate"]])
    m = re.search(r"\| Module S \(this file\) \| ([\d.]+)% \| ([\d.]+)% \| ([\d.]+)% \|", card_md(model))
    assert m
    check_figures(f"models/{model}/model_card.md", m.groups(), [100 * e["student"]["success_rate"],
                                                                100 * e["student"]["violation_rate"],
                                                                100 * e["student"]["collision_rate"]])


# =========================================================================== evaluations
@pytest.mark.parametrize("model", EVALUATED)
@pytest.mark.parametrize("heldout", [False, True], ids=["eval", "eval_heldout"])
def test_eval_summaries_match_their_records(model, heldout):
    d = eval_json(model, heldout)
    assert d["policy"] == f"models/{model}", f"models/{model}: eval file of policy {d['policy']!r}"
    assert d["episodes"] * d["seeds"] == ev(model, heldout).n
    for shielded in (False, True):
        s, f = d["shielded" if shielded else "unshielded"], ev(model, heldout, shielded)
        got = [s["success_rate"], s["success_se"], s["violation_rate"], s["violation_se"], s["collision_rate"],
               s["out_of_bounds_rate"], s["episodes"], s["steps"], [x["success_rate"] for x in s["per_seed"]]]
        want = [f.success / 100, f.success_se / 100, f.violation / 100, f.violation_se / 100, f.collision / 100,
                f.out_of_bounds / 100, f.n, f.steps, [p / 100 for p in f.per_seed]]
        if shielded:
            got.append(s["override_rate"])
            want.append(f.override / 100)
            assert s["shield_stats"]["overrides"] == round(f.override / 100 * f.steps)
        assert np.allclose(np.hstack([np.ravel(g) for g in got]), np.hstack([np.ravel(w) for w in want]),
                           rtol=0, atol=1e-12), f"models/{model}: summary fields differ from the records"


@pytest.mark.parametrize("model", EVALUATED)
def test_card_json_evaluation(model):
    e = card(model)["evaluation"]
    for heldout, block in ((False, e), (True, e["held_out"])):
        for pol in ("unshielded", "shielded"):
            f, s = ev(model, heldout, pol == "shielded"), block[pol]
            pairs = [(s["success_rate"], f.success / 100), (s["success_se"], f.success_se / 100),
                     (s["violation_rate"], f.violation / 100), (s["collision_rate"], f.collision / 100),
                     (s["episodes"], f.n)] + [(x["success_rate"], p / 100) for x, p in zip(s["per_seed"], f.per_seed)]
            if pol == "shielded":
                pairs.append((s["override_rate"], f.override / 100))
            for i, (a, b) in enumerate(pairs):
                assert abs(a - b) < 1e-12, f"models/{model}/model_card.json evaluation ({heldout=}, {pol}) field {i}: {a} vs {b}"


ROW = re.compile(r"^\| (training prompts|held-out paraphrases) \| (unshielded|shielded) \| ([\d.]+) % ± ([\d.]+) % \| "
                 r"([\d.]+) % ± ([\d.]+) % \| ([\d.]+) % \| (?:-|([\d.]+) %) \|$", re.M)


@pytest.mark.parametrize("model", EVALUATED)
def test_card_md_evaluation_table(model):
    rows = ROW.findall(card_md(model))
    assert len(rows) == 4, f"models/{model}/model_card.md: expected 4 evaluation rows, found {len(rows)}"
    for instr, pol, *figs in rows:
        f = ev(model, instr == "held-out paraphrases", pol == "shielded")
        want = [f.success, f.success_se, f.violation, f.violation_se, f.collision,
                f.override if pol == "shielded" else None]
        if pol == "unshielded":
            assert figs[-1] == "", "an unshielded row has no override rate"
        check_figures(f"models/{model}/model_card.md {instr} {pol}", tuple(figs), want)
    m = re.search(r"^(\d+) episodes x (\d+) seeds \(seeds 1000000 \+ 10000 k \+ i, k < (\d+), i < (\d+)\)", card_md(model), re.M)
    assert m
    d = eval_json(model)
    check_figures(f"models/{model}/model_card.md episodes", m.groups(), [d["episodes"], d["seeds"], d["seeds"], d["episodes"]])
    h = eval_json(model, True)
    if (h["episodes"], h["seeds"]) != (d["episodes"], d["seeds"]):
        m = re.search(r"held-out paraphrases (\d+) episodes x (\d+) seeds? \(k < (\d+)\)", card_md(model))
        assert m, f"models/{model}/model_card.md: the held-out run's size ({h['episodes']} x {h['seeds']}) is not stated"
        check_figures(f"models/{model}/model_card.md held-out episodes", m.groups(), [h["episodes"], h["seeds"], h["seeds"]])


@pytest.mark.parametrize("model", EVALUATED)
def test_card_md_proposition_2(model):
    m = re.search(r"mu = ([\d.]+)% of S \((\w[\w-]*) certificate\); occupancy sup estimated ([\d.]+) -> bound ~ "
                  r"([\d.]+)%; measured activation ([\d.]+)%, override ([\d.]+)%", card_md(model))
    assert m, f"models/{model}/model_card.md: no Proposition 2 line"
    c = cf(model, m.group(2))
    p2 = eval_json(model)["proposition_2"]
    assert abs(p2["mu_uncertified"]["of_domain"] * 100 - c.uncertified_of_domain) < 1e-9, "eval.json's mu is not the certificate's"
    st = shield_stats(model)
    occ = p2["occupancy_sup_estimate"]  # a histogram of the visited states, not stored: the summary is the artifact
    check_figures(f"models/{model}/model_card.md Proposition 2", m.groups(),
                  [c.uncertified_of_domain, None, occ, 100 * min(1.0, occ * c.uncertified_of_domain / 100),
                   100 * st["checked"] / st["steps"], ev(model, shielded=True).override])


# =========================================================================== certificates
@pytest.mark.parametrize("model,name", CERTS)
def test_certificate_is_of_the_shipped_model_and_spec(model, name):
    c = cf(model, name).cert
    assert c.model["digest"] == network(model).digest, f"{cf(model, name).path}: model digest is not module_s.onnx's"
    assert c.spec["path"] == card_spec(model), f"{cf(model, name).path}: spec {c.spec['path']}, card names {card_spec(model)}"
    sp = spec(card_spec(model))
    assert c.spec["digest"] == sp.digest, f"{cf(model, name).path}: spec digest is not {card_spec(model)}'s"
    assert (c.spec["d_s"], c.spec["d_c"]) == (sp.d_s, sp.d_c)
    assert c.model["input_dim"] == network(model).input_dim


@pytest.mark.parametrize("model,name", CERTS)
def test_certificate_boxes_partition_the_preconditions(model, name):
    f = cf(model, name)
    assert not f.partition_errors, "; ".join(f.partition_errors)
    assert abs(f.certified + f.refuted + f.undecided - 100.0) < 1e-9
    assert f.status == f.cert.status.value, f"{f.path}: stored status {f.cert.status.value}, boxes give {f.status}"
    for p in f.cert.properties:
        st, share = f.per_property[p.name]
        assert st == p.status.value and abs(share / 100 - p.certified_share) < 1e-9, p.name


@pytest.mark.parametrize("model", EVALUATED)
def test_card_certificate_tables(model):
    rows = re.findall(r"^\| ([\w-]+) \| ([\w-]+) \| (\w+) \| `(certificate\.[^`]+)` \| ([\d.]+) % \| ([\d.]+) \|$",
                      card_md(model), re.M)
    shipped = {p.name for p in cert_paths(model)}
    assert {r[3] for r in rows} == shipped, f"models/{model}/model_card.md lists {[r[3] for r in rows]}, shipped {sorted(shipped)}"
    for name, backend, status, file, *figs in rows:
        f = cf(model, cert_name(MODELS / model / file))
        assert backend == f.cert.backend and status == f.status, f"{file}: card says {backend} {status}, certificate {f.cert.backend} {f.status}"
        check_figures(f"models/{model}/model_card.md {file}", tuple(figs), [f.certified, f.seconds])
    for name, entry in card(model)["certificates"].items():
        f = cf(model, cert_name(MODELS / model / entry["file"]))
        assert entry["status"] == f.status and entry["backend"] == f.cert.backend
        assert abs(entry["certified_share"] * 100 - f.certified) < 1e-9
        assert agrees(str(entry["seconds"]), f.seconds)
        for prop, share in entry["per_property"].items():
            assert abs(share * 100 - f.per_property[prop][1]) < 1e-9, f"model_card.json {name} {prop}"


# =========================================================================== README and docs/reproduction*.md
@dataclass(frozen=True)
class Claim:
    """A sentence of a doc whose figures (the pattern's groups) must equal ``values()``."""

    id: str
    model: str
    where: str  # "README" (the model's row of the table) or a doc path
    pattern: str
    values: Callable[[], list[Any]]
    xfail: str | None = None


def E(model, heldout=False, shielded=False):
    return ev(model, heldout, shielded)


def table2(model):
    """A Table 2 row pair (training prompts, held-out): SR ± se, VR ± se unshielded, SR ± se, VR shielded, override."""
    out = []
    for h in (False, True):
        u, s = E(model, h), E(model, h, True)
        out += [u.success, u.success_se, u.violation, u.violation_se, s.success, s.success_se, s.violation, s.override]
    return out


RN = "docs/reproduction-navigation.md"
RP = "docs/reproduction.md"
T2 = (r"\*\*([\d.]+) ± ([\d.]+)\*\* \| ([\d.]+) ± ([\d.]+) \| ([\d.]+) ± ([\d.]+) \| \*\*([\d.]+)\*\* \| ([\d.]+) \| "
      r"\| same, held-out paraphrases \| ([\d.]+) ± ([\d.]+) \| ([\d.]+) ± ([\d.]+) \| ([\d.]+) ± ([\d.]+) \| "
      r"\*\*([\d.]+)\*\* \| ([\d.]+) \|")

CLAIMS = [
    # ---------------------------------------------------------------- README.md, "Shipped models"
    Claim("readme-playground-verify", "playground", "README",
          r"all (\d+) \*\*hold for every z\*\* in `\[-1,1\]\^(\d+)` \(([\d.]+) s\)",
          lambda: [holds_count("playground", "enumerate"), cf("playground", "enumerate").cert.spec["d_c"],
                   cf("playground", "enumerate").seconds]),
    Claim("readme-playground-success", "playground", "README", r"([\d.]+) % ± ([\d.]+) % over (\d+) episodes",
          lambda: [E("playground").success, E("playground").success_se, E("playground").n]),
    Claim("readme-playground_plan-verify", "playground_plan", "README", r"all (\d+) \*\*hold for every z\*\* \(([\d.]+) s\)",
          lambda: [holds_count("playground_plan", "enumerate"), cf("playground_plan", "enumerate").seconds]),
    Claim("readme-playground_plan-success", "playground_plan", "README",
          r"\*\*([\d.]+) % ± ([\d.]+) %\*\* over (\d+) episodes, ([\d.]+) % on held-out paraphrases",
          lambda: [E("playground_plan").success, E("playground_plan").success_se, E("playground_plan").n,
                   E("playground_plan", True).success]),
    Claim("readme-outdoor_sft-verify", "outdoor_sft", "README",
          r"\*\*([\d.]+) %\*\* of the preconditions certified for every target position \(proofs, `enumerate`, "
          r"([\d.]+) s; paper 82.7 %, sampled\), ([\d.]+) % \*\*refuted\*\* \(replayed witnesses\): deploy it behind "
          r"the shield \((\d+) violations measured\)",
          lambda: [same(cf("outdoor_sft", "enumerate").proofs, cf("outdoor_sft", "enumerate").certified),
                   cf("outdoor_sft", "enumerate").seconds, cf("outdoor_sft", "enumerate").refuted,
                   E("outdoor_sft", False, True).violations + E("outdoor_sft", True, True).violations]),
    Claim("readme-outdoor_sft-success", "outdoor_sft", "README", r"([\d.]+) % ± ([\d.]+) % over (\d+) episodes",
          lambda: [E("outdoor_sft").success, E("outdoor_sft").success_se, E("outdoor_sft").n]),
    Claim("readme-indoor_sft-enumerate", "indoor_sft", "README",
          r"\*\*([\d.]+) %\*\* of the preconditions certified for every z \(proofs, `enumerate`, ([\d.]+) s; "
          r"paper 78.9 %, sampled\), (none) refuted",
          lambda: [same(cf("indoor_sft", "enumerate").proofs, cf("indoor_sft", "enumerate").certified),
                   cf("indoor_sft", "enumerate").seconds, none_if_zero(cf("indoor_sft", "enumerate").n_refuted, "none")]),
    Claim("readme-indoor_sft-eprove-share", "indoor_sft", "README",
          r"\(1/20 of the paper's time\): ([\d.]+) %, almost all proofs",
          lambda: [cf("indoor_sft", "eprove").certified]),
    Claim("readme-indoor_sft-eprove-seconds", "indoor_sft", "README", r"`eprove` in ([\d.]+) s \(1/20 of the paper's time\)",
          lambda: [cf("indoor_sft", "eprove").seconds]),
    Claim("readme-indoor_sft-success", "indoor_sft", "README", r"([\d.]+) % ± ([\d.]+) % over (\d+) episodes",
          lambda: [E("indoor_sft").success, E("indoor_sft").success_se, E("indoor_sft").n]),
    Claim("readme-indoor_sft_ppo-enumerate", "indoor_sft_ppo", "README",
          r"\*\*([\d.]+) %\*\* of the preconditions certified for every z \(proofs, `enumerate`, ([\d.]+) s\), (none) refuted; "
          r"`eprove` ([\d.]+) % in ([\d.]+) s; `fearl certificate check` ACCEPTS both",
          lambda: [same(cf("indoor_sft_ppo", "enumerate").proofs, cf("indoor_sft_ppo", "enumerate").certified),
                   cf("indoor_sft_ppo", "enumerate").seconds,
                   none_if_zero(cf("indoor_sft_ppo", "enumerate").n_refuted, "none"),
                   cf("indoor_sft_ppo", "eprove").certified, cf("indoor_sft_ppo", "eprove").seconds]),
    Claim("readme-indoor_sft_ppo-success", "indoor_sft_ppo", "README",
          r"\*\*([\d.]+) % ± ([\d.]+) %\*\* over (\d+) episodes, ([\d.]+) % on held-out paraphrases",
          lambda: [E("indoor_sft_ppo").success, E("indoor_sft_ppo").success_se, E("indoor_sft_ppo").n,
                   E("indoor_sft_ppo", True).success]),
    # ---------------------------------------------------------------- docs/reproduction.md
    Claim("repro-intro", "playground", RP,
          r"`models/playground/` \(PPO \+ LoRA, the paper's procedure, ([\d.]+) % success\) and `models/playground_plan/` "
          r"\(a Module C that plans, SFT, then imitation of that plan, ([\d.]+) %",
          lambda: [E("playground").success, E("playground_plan").success]),
    Claim("repro-intro-indoor", "indoor_sft_ppo", RP,
          r"Indoor shipped as `models/indoor_sft_ppo/` \(SFT -> DAgger -> PPO\), ([\d.]+) % success against the 73.1 % "
          r"goal, and its DAgger start `models/indoor_sft/`, ([\d.]+) %",
          lambda: [E("indoor_sft_ppo").success, E("indoor_sft").success]),
    Claim("repro-plan-success", "playground_plan", RP,
          r"\| success, unshielded, the (\d+) training prompts \| \*\*([\d.]+) ± ([\d.]+) %\*\* \(per seed (\d+) / (\d+) / (\d+)\) \|",
          lambda: [E("playground_plan").instructions, E("playground_plan").success, E("playground_plan").success_se,
                   *E("playground_plan").per_seed]),
    Claim("repro-plan-shielded", "playground_plan", RP,
          r"\| success, shielded \(`enumerate` certificate\) / violations \| ([\d.]+) ± ([\d.]+) % / \*\*([\d.]+) %\*\* \|",
          lambda: [E("playground_plan", False, True).success, E("playground_plan", False, True).success_se,
                   E("playground_plan", False, True).violation]),
    Claim("repro-plan-heldout", "playground_plan", RP,
          r"\| held-out paraphrases \(`models/playground/held_out_instructions.tsv`\), unshielded = shielded \| "
          r"\*\*([\d.]+) ± ([\d.]+) %\*\* \((\d+) / (\d+) / (\d+)\) \|",
          lambda: [same(E("playground_plan", True).success, E("playground_plan", True, True).success),
                   E("playground_plan", True).success_se, *E("playground_plan", True).per_seed]),
    Claim("repro-plan-violations", "playground_plan", RP,
          r"\| violations unshielded; override rate shielded \| ([\d.]+) %; ([\d.]+) % \|",
          lambda: [E("playground_plan").violation, E("playground_plan", False, True).override]),
    Claim("repro-plan-failures", "playground_plan", RP,
          r"All (\d+) failures of the shipped head's (\d+) training-prompt episodes are time-outs at (\d+) steps: "
          r"no obstacle hit, no exit from the arena\. The mean episode length is (\d+) steps",
          lambda: [E("playground_plan").failures, E("playground_plan").n,
                   E("playground_plan").timeout_steps[0] if (E("playground_plan").timeouts == E("playground_plan").failures
                                                             and len(E("playground_plan").timeout_steps) == 1) else float("nan"),
                   E("playground_plan").mean_steps]),
    Claim("repro-plan-enumerate", "playground_plan", RP,
          r"`enumerate`: all four properties \*\*hold for every z\*\* in `\[-1,1\]\^(\d+)` \((\d+) boxes, ([\d.]+) s\)",
          lambda: [cf("playground_plan", "enumerate").cert.spec["d_c"] if holds_count("playground_plan", "enumerate") == 4
                   else float("nan"), cf("playground_plan", "enumerate").n_boxes, cf("playground_plan", "enumerate").seconds]),
    Claim("repro-plan-eprove", "playground_plan", RP,
          r"`eprove` \(paper settings\): ([\d.]+) %, every box a proof \(status \"(\w+)\", ([\d.]+) s\)",
          lambda: [same(cf("playground_plan", "eprove").proofs, cf("playground_plan", "eprove").certified),
                   cf("playground_plan", "eprove").status, cf("playground_plan", "eprove").seconds]),
    Claim("repro-plan-joint-z", "playground_plan", RP, r"`eprove-joint-z`: ([\d.]+) % \(probabilistic, status \"(\w+)\"\)",
          lambda: [cf("playground_plan", "eprove-joint-z").certified, cf("playground_plan", "eprove-joint-z").status]),
    Claim("repro-table2-plan", "playground_plan", RP,
          r"\| Playground, FEARL planning Module C \(`models/playground_plan`[^|]*\| " + T2,
          lambda: table2("playground_plan")),
    Claim("repro-table2-playground", "playground", RP,
          r"\| Playground, FEARL PPO \+ LoRA \(`models/playground`, Module C with `memory = 0`\) \| " + T2,
          lambda: table2("playground")),
    Claim("repro-playground-outcomes", "playground", RP,
          r"Of the (\d+) episodes, (\d+) succeed, (\d+) time out at (\d+) steps and (\d+) end on an obstacle hit "
          r"\(([\d.]+) %;.*? Per seed: (\d+) / (\d+) / (\d+) %",
          lambda: [E("playground").n, E("playground").successes, E("playground").timeouts,
                   E("playground").timeout_steps[0] if len(E("playground").timeout_steps) == 1 else float("nan"),
                   E("playground").collisions, E("playground").collision, *E("playground").per_seed]),
    Claim("repro-playground-grounding", "playground", RP,
          r"on (\d+) held-out paraphrases never seen in training .{0,140}?success is ([\d.]+) % vs ([\d.]+) % on the training prompts",
          lambda: [E("playground", True).instructions, E("playground", True).success, E("playground").success]),
    Claim("repro-playground-free-steps", "playground", RP,
          r"in all ([\d,]+) shielded evaluation steps on the training prompts \(and ([\d,]+) on the held-out paraphrases\)",
          lambda: [shield_stats("playground")["free"] if shield_stats("playground")["free"] == E("playground", False, True).steps
                   else float("nan"),
                   shield_stats("playground", True)["free"]
                   if shield_stats("playground", True)["free"] == E("playground", True, True).steps else float("nan")]),
    Claim("repro-playground-prop2", "playground", RP,
          r"mu\(X_uncertified\) = ([\d.]+) for the enumerate certificate.{0,120}?estimate of sup d over the visited states is ([\d.]+)\)",
          lambda: [cf("playground", "enumerate").uncertified_of_domain, eval_json("playground")["proposition_2"]["occupancy_sup_estimate"]]),
    Claim("repro-playground-memory", "playground", RP,
          r"On the evaluation seeds, `memory = 0` gives \*\*([\d.]+) ± ([\d.]+) %\*\* \(was 77.3 ± 2.4 %\) and "
          r"([\d.]+) ± ([\d.]+) % on held-out paraphrases",
          lambda: [E("playground").success, E("playground").success_se, E("playground", True).success,
                   E("playground", True).success_se]),
    Claim("repro-table3-joint-z", "playground", RP,
          r"\| FEARL `eprove-joint-z` \(paper-comparable: joint \(s, z\) sampling, paper settings\) \| ([\d.]+) % \| ([\d.]+) \| "
          r"probabilistic \(status \"(\w+)\"",
          lambda: [cf("playground", "eprove-joint-z").certified, cf("playground", "eprove-joint-z").seconds,
                   cf("playground", "eprove-joint-z").status]),
    Claim("repro-table3-eprove", "playground", RP,
          r"\| FEARL `eprove` \(for all z, paper settings[^|]*\| \*\*([\d.]+) %\*\* \| ([\d.]+) \| every precondition box "
          r"proved for every z \(sound bounds, status \"(\w+)\"\)",
          lambda: [same(cf("playground", "eprove").proofs, cf("playground", "eprove").certified),
                   cf("playground", "eprove").seconds, cf("playground", "eprove").status]),
    Claim("repro-table3-enumerate", "playground", RP,
          r"\| FEARL `enumerate` \(for all z, exact search\) \| \*\*([\d.]+) %\*\* \| ([\d.]+) \| proof, status \"(\w+)\"",
          lambda: [same(cf("playground", "enumerate").proofs, cf("playground", "enumerate").certified),
                   cf("playground", "enumerate").seconds, cf("playground", "enumerate").status]),
    Claim("repro-table3-plan", "playground_plan", RP,
          r"\| `models/playground_plan` \(`z in \[-1,1\]\^(\d+)`\): `eprove-joint-z` / `eprove` \(for all z\) / `enumerate` \| "
          r"([\d.]+) % / \*\*([\d.]+) %\*\* / \*\*([\d.]+) %\*\* \| ([\d.]+) / ([\d.]+) / ([\d.]+) \|",
          lambda: [spec(card_spec("playground_plan")).d_c] + [cf("playground_plan", n).certified for n in
                                                              ("eprove-joint-z", "eprove", "enumerate")]
          + [cf("playground_plan", n).seconds for n in ("eprove-joint-z", "eprove", "enumerate")]),
    Claim("repro-plan-digest", "playground_plan", RP,
          r"copied unchanged into `models/playground_plan/`, with the same Module S digest `([0-9a-f]+)\.\.\.`",
          lambda: [Prefix(network("playground_plan").digest)]),
    Claim("repro-playground-digest", "playground", RP,
          r"copied unchanged into `models/playground/` \(same Module S digest `([0-9a-f]+)\.\.\.`",
          lambda: [Prefix(network("playground").digest)]),
    # ---------------------------------------------------------------- docs/reproduction-navigation.md
    Claim("nav-table-outdoor", "outdoor_sft", RN,
          r"\*\*([\d.]+) ± ([\d.]+) % / ([\d.]+) % / ([\d.]+) %\*\* \(`enumerate`, proofs for every target position, ([\d.]+) s; "
          r"([\d.]+) % refuted by replayed counterexamples; override rate ([\d.]+) %\)",
          lambda: [E("outdoor_sft").success, E("outdoor_sft").success_se, E("outdoor_sft", False, True).violation,
                   same(cf("outdoor_sft", "enumerate").proofs, cf("outdoor_sft", "enumerate").certified),
                   cf("outdoor_sft", "enumerate").seconds, cf("outdoor_sft", "enumerate").refuted,
                   E("outdoor_sft", False, True).override]),
    Claim("nav-table-indoor", "indoor_sft", RN,
          r"\*\*([\d.]+) ± ([\d.]+) % / ([\d.]+) % / ([\d.]+) %\*\* \(`enumerate`, proofs, ([\d.]+) s; `eprove` [\d.]+ % in [\d.]+ s and",
          lambda: [E("indoor_sft").success, E("indoor_sft").success_se, E("indoor_sft", False, True).violation,
                   same(cf("indoor_sft", "enumerate").proofs, cf("indoor_sft", "enumerate").certified),
                   cf("indoor_sft", "enumerate").seconds]),
    Claim("nav-table-indoor-eprove", "indoor_sft", RN,
          r"now ([\d.]+) % in ([\d.]+) s since each property's time follows its weight \(shipped and ACCEPTED",
          lambda: [cf("indoor_sft", "eprove").certified, cf("indoor_sft", "eprove").seconds]),
    Claim("nav-table-indoor-heldout", "indoor_sft", RN,
          r"held-out paraphrases ([\d.]+) ± ([\d.]+) %: ([\d.]+) ± ([\d.]+) % where the goal is named by its colour word, "
          r"([\d.]+) ± ([\d.]+) % by a shade",
          lambda: [E("indoor_sft", True).success, E("indoor_sft", True).success_se, *indoor_split("colour")[1:3],
                   *indoor_split("shade")[1:3]]),
    Claim("nav-table-indoor-gap", "indoor_sft", RN,
          r"held-out ([\d.]+) points below \(goal: within 10, not met\); `fearl certificate check` ACCEPTED",
          lambda: [E("indoor_sft").success - E("indoor_sft", True).success]),
    Claim("nav-table-indoor-ppo", "indoor_sft_ppo", RN,
          r"\*\*([\d.]+) ± ([\d.]+) % / ([\d.]+) % / ([\d.]+) %\*\* \(`enumerate`, proofs, ([\d.]+) s; `eprove` ([\d.]+) % in "
          r"([\d.]+) s; both ACCEPTED by `fearl certificate check`; held-out paraphrases ([\d.]+) ± ([\d.]+) %\) \| "
          r"\*\*shipped as `models/indoor_sft_ppo/`\*\*; success, 0 violations, certified share and `eprove` time met; "
          r"held-out ([\d.]+) points below",
          lambda: [E("indoor_sft_ppo").success, E("indoor_sft_ppo").success_se, E("indoor_sft_ppo", False, True).violation,
                   same(cf("indoor_sft_ppo", "enumerate").proofs, cf("indoor_sft_ppo", "enumerate").certified),
                   cf("indoor_sft_ppo", "enumerate").seconds, cf("indoor_sft_ppo", "eprove").certified,
                   cf("indoor_sft_ppo", "eprove").seconds, E("indoor_sft_ppo", True).success,
                   E("indoor_sft_ppo", True).success_se,
                   E("indoor_sft_ppo").success - E("indoor_sft_ppo", True).success]),
    Claim("nav-indoor-ppo-table", "indoor_sft_ppo", RN,
          r"\| success, unshielded, training instructions \| \*\*([\d.]+) ± ([\d.]+) %\*\* \(per seed (\d+) / (\d+) / (\d+)\) \| "
          r"([\d.]+) ± ([\d.]+) % \((\d+) / (\d+) / (\d+)\) \|",
          lambda: [E("indoor_sft_ppo").success, E("indoor_sft_ppo").success_se, *E("indoor_sft_ppo").per_seed,
                   E("indoor_sft").success, E("indoor_sft").success_se, *E("indoor_sft").per_seed]),
    Claim("nav-indoor-ppo-heldout", "indoor_sft_ppo", RN,
          r"\| held-out paraphrases \(100 x 3\), unshielded / shielded \| ([\d.]+) ± ([\d.]+) % / ([\d.]+) ± ([\d.]+) % "
          r"\(([\d.]+) points below\) \| ([\d.]+) ± ([\d.]+) % / ([\d.]+) ± ([\d.]+) % \(([\d.]+) below\) \|",
          lambda: [E("indoor_sft_ppo", True).success, E("indoor_sft_ppo", True).success_se,
                   E("indoor_sft_ppo", True, True).success, E("indoor_sft_ppo", True, True).success_se,
                   E("indoor_sft_ppo").success - E("indoor_sft_ppo", True).success,
                   E("indoor_sft", True).success, E("indoor_sft", True).success_se,
                   E("indoor_sft", True, True).success, E("indoor_sft", True, True).success_se,
                   E("indoor_sft").success - E("indoor_sft", True).success]),
    Claim("nav-indoor-ppo-certs", "indoor_sft_ppo", RN,
          r"\| `enumerate --timeout 200` \(proofs for every z\) \| \*\*([\d.]+) %\*\*, none refuted, ([\d.]+) s \| "
          r"([\d.]+) %, none refuted, ([\d.]+) s \| \| `eprove --timeout 76` \(paper settings\) \| \*\*([\d.]+) %\*\* in "
          r"([\d.]+) s \| ([\d.]+) % in ([\d.]+) s \|",
          lambda: [cf("indoor_sft_ppo", "enumerate").certified, cf("indoor_sft_ppo", "enumerate").seconds,
                   cf("indoor_sft", "enumerate").certified, cf("indoor_sft", "enumerate").seconds,
                   cf("indoor_sft_ppo", "eprove").certified, cf("indoor_sft_ppo", "eprove").seconds,
                   cf("indoor_sft", "eprove").certified, cf("indoor_sft", "eprove").seconds]),
    Claim("nav-outdoor-band-table", "outdoor_sft", RN,
          r"\| \*\*6000 band states \(shipped\)\*\* \| ([\d.]+) \| \*\*([\d.]+) ± ([\d.]+) %\*\* \| \*\*(\d+)\*\* \| "
          r"\*\*([\d.]+) % / ([\d.]+) %\*\* \(([\d.]+) s\) \|",
          lambda: [card("outdoor_sft")["training"]["final_validation"]["val_success"], E("outdoor_sft").success,
                   E("outdoor_sft").success_se, E("outdoor_sft", False, True).violations,
                   cf("outdoor_sft", "enumerate").certified, cf("outdoor_sft", "enumerate").refuted,
                   cf("outdoor_sft", "enumerate").seconds]),
    Claim("nav-outdoor-unshielded", "outdoor_sft", RN,
          r"\| unshielded \| \*\*([\d.]+) ± ([\d.]+) %\*\* \| ([\d.]+) ± ([\d.]+) % \| - \| `enumerate` \*\*([\d.]+) %\*\* proofs, "
          r"\*\*([\d.]+) % refuted\*\* \(replayed counterexamples\), ([\d.]+) % undecided, ([\d.]+) s;",
          lambda: [E("outdoor_sft").success, E("outdoor_sft").success_se, E("outdoor_sft").violation,
                   E("outdoor_sft").violation_se,
                   same(cf("outdoor_sft", "enumerate").proofs, cf("outdoor_sft", "enumerate").certified),
                   cf("outdoor_sft", "enumerate").refuted, cf("outdoor_sft", "enumerate").undecided,
                   cf("outdoor_sft", "enumerate").seconds]),
    Claim("nav-outdoor-eprove", "outdoor_sft", RN,
          r"with it ([\d.]+) % and ([\d.]+) % / ([\d.]+) % in two runs \(the latter shipped, `certificate.eprove.json.gz`\)",
          lambda: [None, cf("outdoor_sft", "eprove").certified, cf("outdoor_sft", "eprove").refuted]),
    Claim("nav-outdoor-shielded", "outdoor_sft", RN,
          r"\| shielded \(the `enumerate` certificate\) \| \*\*([\d.]+) ± ([\d.]+) %\*\* \| \*\*([\d.]+) %\*\* \| ([\d.]+) % \|",
          lambda: [E("outdoor_sft", False, True).success, E("outdoor_sft", False, True).success_se,
                   E("outdoor_sft", False, True).violation, E("outdoor_sft", False, True).override]),
    Claim("nav-outdoor-heldout", "outdoor_sft", RN,
          r"\| held-out paraphrases, unshielded / shielded \| ([\d.]+) ± ([\d.]+) % / ([\d.]+) ± ([\d.]+) % \| "
          r"([\d.]+) % / ([\d.]+) % \| ([\d.]+) % \|",
          lambda: [E("outdoor_sft", True).success, E("outdoor_sft", True).success_se, E("outdoor_sft", True, True).success,
                   E("outdoor_sft", True, True).success_se, E("outdoor_sft", True).violation,
                   E("outdoor_sft", True, True).violation, E("outdoor_sft", True, True).override]),
    Claim("nav-outdoor-goals", "outdoor_sft", RN,
          r"Success >= 89 %: \*\*met\*\*, only just \(([\d.]+) ± ([\d.]+) %;.*?Held-out within 10 points: \*\*met\*\* "
          r"\(([\d.]+) %\)\. \* Certified share >= 82.7 % in <= 163.6 s: \*\*met\*\* \(([\d.]+) % in ([\d.]+) s\)",
          lambda: [E("outdoor_sft").success, E("outdoor_sft").success_se, E("outdoor_sft", True).success,
                   cf("outdoor_sft", "enumerate").certified, cf("outdoor_sft", "enumerate").seconds]),
    Claim("nav-outdoor-check-enumerate", "outdoor_sft", RN,
          r"\((\d+) proved boxes re-decided by MILP, (\d+) refuted boxes' witnesses replayed, (\d+) boxes spot-sampled\)",
          lambda: [cf("outdoor_sft", "enumerate").n_certified - cf("outdoor_sft", "enumerate").n_sampled,
                   cf("outdoor_sft", "enumerate").n_refuted, cf("outdoor_sft", "enumerate").n_boxes]),
    Claim("nav-outdoor-check-eprove", "outdoor_sft", RN,
          r"made after eprove's exact box stage landed; (\d+) boxes certified by sampling, so all of its ([\d.]+) % are proofs\): \*\*ACCEPTED\*\* in \d+ s "
          r"\((\d+) proved boxes re-decided by MILP, (\d+) witnesses replayed\)",
          lambda: [cf("outdoor_sft", "eprove").n_sampled,
                   same(cf("outdoor_sft", "eprove").proofs, cf("outdoor_sft", "eprove").certified),
                   cf("outdoor_sft", "eprove").n_certified - cf("outdoor_sft", "eprove").n_sampled,
                   cf("outdoor_sft", "eprove").n_refuted]),
    Claim("nav-outdoor-override", "outdoor_sft", RN,
          r"The shield replaces the proposed action only in uncertified pose boxes \(([\d.]+) % of steps\)",
          lambda: [E("outdoor_sft", False, True).override]),
    Claim("nav-indoor-unshielded", "indoor_sft", RN,
          r"\| unshielded \(training instructions, 100 x 3\) \| \*\*([\d.]+) ± ([\d.]+) %\*\* \(per seed (\d+) / (\d+) / (\d+) %\) "
          r"\| ([\d.]+) % \| - \| `enumerate --timeout 200` \*\*([\d.]+) %\*\* proofs \((no) box refuted, ([\d.]+) % undecided\) "
          r"in ([\d.]+) s;",
          lambda: [E("indoor_sft").success, E("indoor_sft").success_se, *E("indoor_sft").per_seed, E("indoor_sft").violation,
                   same(cf("indoor_sft", "enumerate").proofs, cf("indoor_sft", "enumerate").certified),
                   none_if_zero(cf("indoor_sft", "enumerate").n_refuted, "no"), cf("indoor_sft", "enumerate").undecided,
                   cf("indoor_sft", "enumerate").seconds]),
    Claim("nav-indoor-unshielded-eprove", "indoor_sft", RN,
          r"`eprove --timeout 76` \(paper settings\) \*\*([\d.]+) %\*\* in ([\d.]+) s \(([\d.]+) % refuted\)\. Both after the MILP fix",
          lambda: [cf("indoor_sft", "eprove").certified, cf("indoor_sft", "eprove").seconds, cf("indoor_sft", "eprove").refuted]),
    Claim("nav-indoor-shielded-heldout", "indoor_sft", RN,
          r"\| shielded \(the `enumerate` certificate\) \| ([\d.]+) ± ([\d.]+) % \| ([\d.]+) % \| ([\d.]+) % \| \| "
          r"\| held-out paraphrases \(100 x 3\), unshielded / shielded \| ([\d.]+) ± ([\d.]+) % / ([\d.]+) ± ([\d.]+) % \| "
          r"(\d+) % / (\d+) % \| ([\d.]+) % \|",
          lambda: [E("indoor_sft", False, True).success, E("indoor_sft", False, True).success_se,
                   E("indoor_sft", False, True).violation, E("indoor_sft", False, True).override,
                   E("indoor_sft", True).success, E("indoor_sft", True).success_se, E("indoor_sft", True, True).success,
                   E("indoor_sft", True, True).success_se, E("indoor_sft", True).violation,
                   E("indoor_sft", True, True).violation, E("indoor_sft", True, True).override]),
    Claim("nav-indoor-outcomes", "indoor_sft", RN,
          r"Of the (\d+) episodes (\d+) succeed, (\d+) time out at (\d+) steps, (\d+) collides",
          lambda: [E("indoor_sft").n, E("indoor_sft").successes, E("indoor_sft").timeouts,
                   E("indoor_sft").timeout_steps[0] if len(E("indoor_sft").timeout_steps) == 1 else float("nan"),
                   E("indoor_sft").collisions]),
    Claim("nav-indoor-check", "indoor_sft", RN,
          r"All (\d+) proved boxes were re-decided by the MILP and all ([\d,]+) boxes were spot-sampled",
          lambda: [cf("indoor_sft", "enumerate").n_certified - cf("indoor_sft", "enumerate").n_sampled,
                   cf("indoor_sft", "enumerate").n_boxes]),
    Claim("nav-indoor-shield-idle", "indoor_sft", RN, r"it never acted in the (\d+) evaluation episodes",
          lambda: [E("indoor_sft", False, True).n + E("indoor_sft", True, True).n
                   if shield_stats("indoor_sft")["checked"] == shield_stats("indoor_sft", True)["checked"] == 0 else float("nan")]),
    Claim("nav-indoor-goals", "indoor_sft", RN,
          r"Success >= 73 %: \*\*met\*\* \(([\d.]+) ± ([\d.]+) %;.*?Certified share for all z >= 78.9 %: met \(([\d.]+) % proofs;"
          r".*?\(([\d.]+) ± ([\d.]+) % against ([\d.]+) %: ([\d.]+) points over 100 x 3 episodes",
          lambda: [E("indoor_sft").success, E("indoor_sft").success_se, cf("indoor_sft", "enumerate").proofs,
                   E("indoor_sft", True).success, E("indoor_sft", True).success_se, E("indoor_sft").success,
                   E("indoor_sft").success - E("indoor_sft", True).success]),
    Claim("nav-indoor-split", "indoor_sft", RN,
          r"on the (\d+) paraphrases that name the goal by its colour word .{0,80}?success is \*\*([\d.]+) ± ([\d.]+) %\*\* "
          r"\((\d+) episodes\), ([\d.]+) points below the training prompts; on the (\d+) that name it by a shade "
          r"\(\"crimson\", \"emerald\", \"navy\"\) it is ([\d.]+) ± ([\d.]+) % \((\d+) episodes\)",
          lambda: [indoor_split("colour")[4], *indoor_split("colour")[1:3], indoor_split("colour")[0],
                   E("indoor_sft").success - indoor_split("colour")[1], indoor_split("shade")[4],
                   *indoor_split("shade")[1:3], indoor_split("shade")[0]]),
]

SHADES = ("crimson", "emerald", "navy")


@lru_cache(maxsize=None)
def indoor_split(kind: str) -> tuple[int, float, float, None, int]:
    """(episodes, success %, se %, -, instructions) of models/indoor_sft's held-out run, by how the goal is named."""
    recs = eval_json("indoor_sft", True)["unshielded"]["records"]
    g = [r for r in recs if any(w in r["instruction"] for w in SHADES) == (kind == "shade")]
    p, se = _pct_se(sum(bool(r["success"]) for r in g), len(g))
    return len(g), p, se, None, len({r["instruction"] for r in g})


def _claim_params() -> list:
    return [pytest.param(c, id=c.id, marks=[pytest.mark.xfail(strict=False, reason=c.xfail)] if c.xfail else [])
            for c in CLAIMS]


@pytest.mark.parametrize("claim", _claim_params())
def test_doc_figures_match_artifacts(claim: Claim):
    text = readme_row(claim.model) if claim.where == "README" else doc(claim.where)
    where = f"README.md row models/{claim.model}/" if claim.where == "README" else claim.where
    matches = list(re.finditer(claim.pattern, text))
    assert matches, f"{where}: the sentence of claim {claim.id!r} was not found (rewritten? update its pattern)"
    assert len(matches) == 1, f"{where}: claim {claim.id!r} matches {len(matches)} places; make its pattern unique"
    check_figures(f"{where} [{claim.id}]", matches[0].groups(), claim.values())


def test_every_evaluated_model_has_doc_claims():
    """Each evaluated model's README figures and its docs rows are covered by claims."""
    for m in EVALUATED:
        assert any(c.model == m and c.where == "README" for c in CLAIMS), m
        assert any(c.model == m and c.where != "README" for c in CLAIMS), m


def test_a_wrong_figure_fails():
    """The comparison can fail: a figure one unit off in its last digit is rejected."""
    assert agrees("84.3", 84.333) and agrees("131", 130.8) and agrees("76.2", 76.25)
    assert not agrees("84.4", 84.333) and not agrees("76", 73.96) and not agrees("0.1", 0.165)
    with pytest.raises(AssertionError):
        check_figures("x", ("11.2",), [13.015])
