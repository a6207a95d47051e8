import numpy as np
import pytest

pytest.importorskip("gymnasium")
from PIL import Image  # noqa: E402
from typer.testing import CliRunner  # noqa: E402

from fearl.cli.main import app  # noqa: E402

runner = CliRunner()


def test_show_png_and_gif(tmp_path):
    png = tmp_path / "pg.png"
    r = runner.invoke(app, ["envs", "show", "playground", "--out", str(png), "--seed", "3"])
    assert r.exit_code == 0, r.output
    assert "success" in r.output
    img = np.asarray(Image.open(png).convert("RGB"))
    assert img.shape == (384, 384, 3)
    gif = tmp_path / "od.gif"
    r = runner.invoke(app, ["envs", "show", "outdoor", "--out", str(gif), "--steps", "5", "--policy", "random"])
    assert r.exit_code == 0, r.output
    assert Image.open(gif).n_frames == 6  # reset frame + 5 steps (random policy rarely ends in 5)


def test_show_errors_are_clean(tmp_path):
    r = runner.invoke(app, ["envs", "show", "mars", "--out", str(tmp_path / "x.png")])
    assert r.exit_code == 2 and "unknown environment 'mars'" in r.output
    r = runner.invoke(app, ["envs", "show", "playground", "--out", str(tmp_path / "x.jpg")])
    assert r.exit_code == 2 and ".jpg" in r.output
    r = runner.invoke(app, ["envs", "show", "playground", "--out", str(tmp_path / "x.png"), "--policy", "nn"])
    assert r.exit_code == 2 and "--policy" in r.output
    assert not (tmp_path / "x.png").exists()


def test_list():
    r = runner.invoke(app, ["envs", "list"])
    assert r.exit_code == 0 and "fearl/OutdoorNav-v0" in r.output and "T=40" in r.output
