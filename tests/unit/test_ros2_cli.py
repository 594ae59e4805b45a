"""platoon-ros2's hostile input: one line naming the flag or field, exit 2."""

from __future__ import annotations

import pytest

from agent.ros2.cli import main
from sim_bridge.paths import CONFIGS

STUDY_A = str(CONFIGS / "study_a.yaml")


@pytest.mark.parametrize(
    ("argv", "names"),
    [
        (["--config", STUDY_A, "--domain", "233"], "--domain"),
        (["--config", STUDY_A, "--convention", "dds"], "--convention"),
        (["--config", STUDY_A, "--connect", "nowhere"], "--connect"),
        (["--config", STUDY_A, "--scan-resolution-deg", "0"], "--scan-resolution-deg"),
        (["--config", STUDY_A, "--robot", "f-1"], "'f-1'"),
        (["--config", STUDY_A, "--robot", "a/b"], "--robot"),
        (["--config", STUDY_A, "--operator", "x y"], "operator"),
        (["--config", STUDY_A, "--set", "robot.fleet=1st"], "'1st'"),
        (["--config", "/nonexistent.yaml"], "nonexistent.yaml"),
    ],
)
def test_bad_flags_and_configs_are_one_line_and_exit_2(argv, names, capsys) -> None:
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and err[0].startswith("platoon-ros2: ") and names in err[0], err
