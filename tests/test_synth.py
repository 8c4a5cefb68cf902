"""``acvstereo synth``: layout, exact disparity on disk, readable as folder/list datasets, no overwrite."""
from __future__ import annotations

import numpy as np
import pytest

from acvstereo.cli import main
from acvstereo.commands.synth import pair_paths, parse_size
from acvstereo.data import SyntheticStereo, create_dataset
from acvstereo.errors import InputError
from acvstereo.io import read_mask, read_pfm


def test_parse_size():
    assert parse_size("48x96") == (48, 96) and parse_size(" 32 X 64 ") == (32, 64)
    with pytest.raises(InputError, match="HxW"):
        parse_size("48by96")


def test_pair_paths(tmp_path):
    paths = pair_paths(tmp_path, 12)
    assert paths["left"] == tmp_path / "left" / "000012.png"
    assert paths["disp"] == tmp_path / "disp" / "000012.pfm" and paths["occ"].parent.name == "occ"


def test_synth_writes_a_readable_layout(tmp_path, capsys):
    out = tmp_path / "synth"
    assert main(["synth", "--out", str(out), "--n", "2", "--size", "32x64", "--seed", "3", "--max-disp", "24"]) == 0
    expected = SyntheticStereo(2, (32, 64), seed=3, max_disp=24).pair(1)
    np.testing.assert_array_equal(read_pfm(out / "disp" / "000001.pfm"), expected["disparity"])
    np.testing.assert_array_equal(read_mask(out / "occ" / "000001.png"), expected["occlusion"])
    lines = (out / "list.txt").read_text().splitlines()
    assert lines[1] == "left/000001.png right/000001.png disp/000001.pfm"
    for dataset in (create_dataset("folder", out), create_dataset("list", out / "list.txt")):
        left, _, disparity, valid = dataset[1]
        assert len(dataset) == 2 and left.shape == (3, 32, 64) and valid.all()
        np.testing.assert_array_equal(disparity.numpy(), expected["disparity"])
        # PNG quantisation only: within half a grey level of the generated image.
        assert np.abs(left.permute(1, 2, 0).numpy() - expected["left"]).max() <= 0.5 / 255 + 1e-6
    assert "wrote 2 pairs" in capsys.readouterr().out


def test_synth_refuses_to_overwrite(tmp_path, capsys):
    args = ["synth", "--out", str(tmp_path), "--n", "1", "--size", "16x32"]
    assert main(args) == 0
    before = (tmp_path / "disp" / "000000.pfm").read_bytes()
    assert main(args[:-2] + ["--size", "16x32", "--seed", "9"]) == 2
    assert "already exist" in capsys.readouterr().err
    assert (tmp_path / "disp" / "000000.pfm").read_bytes() == before
    assert main(args + ["--seed", "9", "--overwrite"]) == 0
    assert (tmp_path / "disp" / "000000.pfm").read_bytes() != before


@pytest.mark.parametrize("bad", [["--n", "0"], ["--size", "4x4"], ["--max-disp", "-1"], ["--see-through", "0.5"],
                                 ["--layout", "driving", "--see-through", "2"], ["--reflections", "0.5"],
                                 ["--layout", "driving", "--reflections", "-1"], ["--furniture", "0.5"],
                                 ["--layout", "driving", "--furniture", "1.5"], ["--photos", "0.5"],
                                 ["--layout", "driving", "--photos", "2"]])
def test_synth_rejects_bad_options(tmp_path, capsys, bad):
    assert main(["synth", "--out", str(tmp_path / "x"), *bad]) == 2
    assert capsys.readouterr().err.count("\n") == 1
