"""`uw3hil calibrate import` and the board options, in-process."""

from __future__ import annotations

import tomllib

import pytest

from backend.calibration import CalibrationError
from backend.calibration.output import camera_info_yaml
from protocol.cameras import Cameras
from rig.calibrate.cli import board_from_args
from rig.cli import build_parser, main


def test_import_prints_a_section_the_rig_loads(tmp_path, capsys):
    cameras = Cameras()
    for name in ("left", "right"):
        (tmp_path / f"{name}.yaml").write_text(camera_info_yaml(getattr(cameras, name), name))
    code = main(["calibrate", "import", str(tmp_path / "left.yaml"), str(tmp_path / "right.yaml")])
    assert code == 0
    loaded = Cameras.model_validate(tomllib.loads(capsys.readouterr().out)["cameras"])
    assert loaded.left.fx == cameras.left.fx and loaded.right.distortion == cameras.right.distortion


def test_import_of_a_bad_file_says_what_is_wrong(tmp_path, capsys):
    (tmp_path / "left.yaml").write_text("image_width: 640\n")
    (tmp_path / "right.yaml").write_text("image_width: 640\n")
    code = main(["calibrate", "import", str(tmp_path / "left.yaml"), str(tmp_path / "right.yaml")])
    assert code == 3
    assert "camera_matrix must be a mapping" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["--squares", "7by5"], "expected XxY"),
        (["--square-mm", "50", "--marker-mm", "60"], "must be smaller than square_m"),
        (["--dictionary", "DICT_NONE"], "unknown dictionary"),
        (["--squares", "12x12"], "needs 72 markers; DICT_4X4_50 has 50"),
    ],
)
def test_a_bad_board_is_refused_with_what_is_allowed(options, message):
    args = build_parser("calibrate").parse_args(["calibrate", "run", *options])
    with pytest.raises((CalibrationError, ValueError), match=message):
        board_from_args(args)
