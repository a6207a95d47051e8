import numpy as np
import pytest

pytest.importorskip("PIL")
from PIL import Image  # noqa: E402

from fearl.envs.render import save_frames, save_gif, save_png  # noqa: E402
from fearl.errors import EnvError  # noqa: E402


def frames(n=3):
    out = []
    for k in range(n):
        f = np.zeros((8, 10, 3), dtype=np.uint8)
        f[k, k] = (255, 0, 0)
        out.append(f)
    return out


def test_png_roundtrip(tmp_path):
    f = frames()[1]
    p = save_png(f, tmp_path / "a" / "x.png")
    np.testing.assert_array_equal(np.asarray(Image.open(p).convert("RGB")), f)


def test_gif_has_all_frames(tmp_path):
    p = save_gif(frames(4), tmp_path / "x.gif", fps=5)
    im = Image.open(p)
    assert im.n_frames == 4 and im.size == (10, 8)
    assert im.info["duration"] == 200
    im.seek(2)
    assert np.asarray(im.convert("RGB"))[2, 2].tolist() == [255, 0, 0]


def test_save_frames_dispatch_and_errors(tmp_path):
    p = save_frames(frames(), tmp_path / "last.png")
    np.testing.assert_array_equal(np.asarray(Image.open(p).convert("RGB")), frames()[-1])
    with pytest.raises(EnvError):
        save_frames(frames(), tmp_path / "x.jpg")
    with pytest.raises(EnvError):
        save_frames([], tmp_path / "x.gif")
    with pytest.raises(EnvError):
        save_png(np.zeros((4, 4), dtype=np.uint8), tmp_path / "bad.png")
    with pytest.raises(EnvError):
        save_gif([np.zeros((4, 4, 3), np.uint8), np.zeros((5, 4, 3), np.uint8)], tmp_path / "y.gif")
