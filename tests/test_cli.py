"""The tdcr command line: the main job runs and bad input exits 2 with a named error."""

import pytest

from app.cli import main


def test_track_prints_a_table_row(capsys):
    assert main(["track", "--period", "6", "--cycles", "1", "--controllers", "AFSMC"]) == 0
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if line.startswith("AFSMC"))
    rmse_mm, min_tension = float(row.split()[1]), float(row.split()[5])
    assert 0.0 < rmse_mm < 3.0 and min_tension >= 0.0


@pytest.mark.parametrize("argv, message", [
    (["track", "--robot", "nosuch"], "no robot set named 'nosuch'"),
    (["track", "--period", "-3"], "period"),
    (["track", "--cycles", "0"], "cycles"),
])
def test_bad_input_exits_2_naming_the_problem(capsys, argv, message):
    assert main(argv) == 2
    assert message in capsys.readouterr().err


def test_circle_given_by_path_still_gets_its_shape_error(capsys):
    from control_core.config import assets_dir
    circle = str(assets_dir() / "trajectories" / "circle.toml")
    assert main(["track", "--trajectory", circle, "--period", "6", "--cycles", "1",
                 "--controllers", "SMC"]) == 0
    row = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("SMC"))
    assert float(row.split()[4]) > 0.0  # SE (Eq. 22) column, not "-"


@pytest.mark.parametrize("argv, message", [
    (["track", "--plant", "nosuch"], "no plant set named 'nosuch'"),
    (["track", "--robot", "/tmp/own-robot.toml"], "--controller-set is required"),
])
def test_more_bad_options(capsys, argv, message):
    assert main(argv) == 2
    assert message in capsys.readouterr().err
