"""``python -m octovox_jax.scenes``: list, show (a PNG of one layout), errors."""

import numpy as np
from PIL import Image

from octovox_jax.scenes.__main__ import main


def test_list(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 8
    assert out[5].startswith("island-large") and "160 x 160 x 20 m" in out[5]


def test_show_writes_a_png(tmp_path):
    out = tmp_path / "map.png"
    assert (
        main(["show", "island-small", "--num-layouts", "2", "--layout", "1", "--out", str(out)])
        == 0
    )
    img = np.asarray(Image.open(out))
    assert img.shape[0] > 400 and img.shape[1] > 400
    assert len(np.unique(img.reshape(-1, img.shape[-1]), axis=0)) > 20  # not a blank canvas


def test_show_errors(tmp_path, capsys):
    assert main(["show", "atlantis", "--out", str(tmp_path / "x.png")]) == 2
    assert "unknown scene" in capsys.readouterr().err
    assert main(["show", "island-small", "--num-layouts", "2", "--layout", "5"]) == 2
    assert "layout 5" in capsys.readouterr().err
