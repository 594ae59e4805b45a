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
        (["--config", STUDY_A, "--sense", "lidar"], "--sense"),
        (["--config", STUDY_A, "--set", "link.odom_hz=-1"], "link.odom_hz"),
        (["--config", STUDY_A, "--set", "link.scan_hz=101"], "link.scan_hz"),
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


def test_odom_and_scan_come_from_the_agent_on_robots_and_the_sim_in_simulation(
    tmp_path,
) -> None:
    """--sense defaults: a config with sim drivers reads the sim bridge's sense keys, a
    robot's (serial drivers) the agent's own odom/scan keys."""
    import yaml

    from agent.core.config import load_robot_config
    from agent.ros2.cli import _ids, _options, build_parser

    data = yaml.safe_load((CONFIGS / "study_a.yaml").read_text())
    data["drivers"] = {k: {"type": "sim"} for k in ("motor", "lidar", "camera")}
    sim_cfg = tmp_path / "sim.yaml"
    sim_cfg.write_text(yaml.safe_dump(data))
    for config, sim, agent in (
        (str(sim_cfg), "sim", False),
        (str(CONFIGS / "amigobot.yaml"), None, True),
    ):
        args = build_parser().parse_args(["--config", config])
        cfg = load_robot_config(args.config, args.overrides)
        opts = _options(args, cfg, *_ids(args, cfg))
        assert (opts.sim_prefix, opts.agent_data) == (sim, agent)
        args = build_parser().parse_args(["--config", config, "--sense", "none"])
        opts = _options(args, cfg, *_ids(args, cfg))
        assert (opts.sim_prefix, opts.agent_data) == (None, False)
