import json
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "shield"))
from shield_synth import make_certificate, make_spec, playground_spec  # noqa: E402

from fearl.certify.plot import plot_certificate, structure_dims  # noqa: E402
from fearl.cli.main import app  # noqa: E402
from fearl.errors import CertificateError  # noqa: E402


def _png_size(path: Path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n"
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")


def _pixels(path):
    """RGB pixels above the legend (the bottom 8 % holds the colour legend)."""
    import matplotlib.image as mpimg

    img = mpimg.imread(path)[..., :3]
    return img[: int(img.shape[0] * 0.92)]


def test_plot_2d_has_one_panel_per_property_and_verdict_colours(tmp_path):
    spec = playground_spec()
    cert = make_certificate(spec, k=6, certified_share=0.5, seed=1)
    paths = plot_certificate(cert, tmp_path / "r.png", spec=spec)
    assert paths == [tmp_path / "r.png"]
    w, h = _png_size(paths[0])
    assert w > 3 * h  # 4 panels side by side
    px = _pixels(paths[0]).reshape(-1, 3)
    green = np.all(np.abs(px - np.array([0x2C, 0xA2, 0x5F]) / 255) < 0.06, axis=1).sum()
    red = np.all(np.abs(px - np.array([0xDE, 0x2D, 0x26]) / 255) < 0.06, axis=1).sum()
    assert green > 1000 and red > 100


def test_all_certified_draws_no_red(tmp_path):
    spec = playground_spec()
    cert = make_certificate(spec, k=3, certified_share=1.0)
    p = plot_certificate(cert, tmp_path / "g.png", spec=spec)[0]
    px = _pixels(p).reshape(-1, 3)
    red = np.all(np.abs(px - np.array([0xDE, 0x2D, 0x26]) / 255) < 0.06, axis=1).sum()
    assert red == 0


def test_high_dim_projection_slice_and_dims(tmp_path):
    d = 4
    spec = make_spec([("a", [(np.zeros(d), np.r_[0.5, np.ones(d - 1)])], [0])], d_s=d)
    cert = make_certificate(spec, k=3, certified_share=0.6)
    assert plot_certificate(cert, tmp_path / "p.png", spec=spec)[0].exists()
    assert plot_certificate(cert, tmp_path / "d.png", spec=spec, dims="s1,s3")[0].exists()
    assert plot_certificate(cert, tmp_path / "s.png", dims=(0, 2), slice_at=[0.1, 0.2, 0.3, 0.4])[0].exists()
    with pytest.raises(CertificateError, match="distinct sensor indices"):
        plot_certificate(cert, tmp_path / "x.png", dims=(1, 1))
    with pytest.raises(CertificateError, match="unknown sensor"):
        plot_certificate(cert, tmp_path / "x.png", spec=spec, dims="s1,nope")
    with pytest.raises(CertificateError, match="slice_at needs 4"):
        plot_certificate(cert, tmp_path / "x.png", slice_at=[0.1])


def test_structure_dims_prefers_split_dimensions():
    spec = make_spec([("a", [(np.zeros(3), np.ones(3))], [0])], d_s=3)
    cert = make_certificate(spec, k=1)
    recs = cert.properties[0].records
    assert structure_dims(recs, 3) == (0, 1)  # no structure: first two
    from fearl.box import Box
    from fearl.certify.certificate import BoxRecord
    from fearl.result import EXACT

    recs = [BoxRecord(Box([0, 0, z0], [1, y1, z0 + 0.25]), "certified", EXACT) for z0 in (0, 0.25, 0.5, 0.75) for y1 in (0.5, 1)]
    assert structure_dims(recs, 3) == (1, 2)


def test_many_properties_spill_into_more_files(tmp_path, monkeypatch):
    import fearl.certify.plot as plot_mod

    monkeypatch.setattr(plot_mod, "PANELS_PER_FILE", 2)
    props = [(f"p{i}", [([0.0, 0.0], [0.5, 0.5])], [0]) for i in range(3)]
    spec = make_spec(props)
    cert = make_certificate(spec, k=2)
    paths = plot_certificate(cert, tmp_path / "m.png", spec=spec)
    assert [p.name for p in paths] == ["m.png", "m_2.png"]


def test_cli_plot(tmp_path):
    spec = playground_spec()
    cert = make_certificate(spec, k=4)
    cp = cert.save(tmp_path / "c.json")
    runner = CliRunner()
    r = runner.invoke(app, ["plot", str(cp), "--out", str(tmp_path / "o.png"), "--dims", "0,1"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "o.png").exists() and "wrote" in r.output
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"schema_version": "nope"}))
    r = runner.invoke(app, ["plot", str(bad), "--out", str(tmp_path / "b.png")])
    assert r.exit_code == 2 and not (tmp_path / "b.png").exists()
    r = runner.invoke(app, ["plot", str(cp), "--out", str(tmp_path / "b.png"), "--dims", "0,0"])
    assert r.exit_code == 2
