"""Hostile input to every CLI: one line on stderr naming the field or flag, exit 2,
never a traceback (issue 9, items 7, 8 and 11).

Most cases call the CLI's ``main(argv)`` in-process (the same code path as the
console script, much faster); ``test_real_cli_in_a_subprocess`` runs a few of
them as real processes to hold the console scripts to the same rule.
"""

from __future__ import annotations

import subprocess
import sys
import warnings
from collections.abc import Callable
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agent.core.config import load_robot_config
from agent.core.keys import validate_id
from agent.core.schema import ConfigError
from sim_bridge.paths import CONFIGS, SCENARIOS

REPO = Path(__file__).resolve().parents[2]
STUDY_A = CONFIGS / "study_a.yaml"
AMIGO = CONFIGS / "amigobot.yaml"
SHORT = SCENARIOS / "short.yaml"
BIG = "9" * 400


def _main(name: str) -> Callable[[list[str]], int]:
    import importlib

    module = {
        "agent": "agent.runtime.cli",
        "sim": "sim_bridge.cli",
        "bridge": "sim_bridge.backends.bridge_cli",
        "teleop": "agent.link.teleop",
        "router": "agent.link.router",
        "probe": "agent.runtime.probe",
    }[name]
    return importlib.import_module(module).main


def run_main(capsys, name: str, argv: list[str]) -> tuple[object, str, str]:
    try:
        rc: object = _main(name)(argv)
    except SystemExit as exc:
        rc = exc.code
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def scenario(tmp: Path, edit: Callable[[dict], None], name: str = "sc.yaml") -> Path:
    data = yaml.safe_load(SHORT.read_text())
    data["robot_config"] = str(STUDY_A)
    edit(data)
    p = tmp / name
    p.write_text(yaml.safe_dump(data))
    return p


def robot_file(tmp: Path, text: str | bytes, name: str = "robot.yaml") -> Path:
    p = tmp / name
    if isinstance(text, str):
        p.write_text(text)
    else:
        p.write_bytes(text)
    return p


def fake_pki(tmp: Path, root_ca: str) -> list[str]:
    """A secure follower config's files: a certificate, a key and a password that exist,
    and ``root_ca`` as given; returns the --set overrides."""
    (tmp / "ca.pem").write_text(root_ca)
    (tmp / "robot.pem").write_text("-----BEGIN CERTIFICATE-----\nAA==\n-----END CERTIFICATE-----\n")
    key = tmp / "robot.key"
    key.write_text("-----BEGIN PRIVATE KEY-----\nAA==\n-----END PRIVATE KEY-----\n")
    key.chmod(0o600)
    pw = tmp / "f2.password"
    pw.write_text("pw\n")
    pw.chmod(0o600)
    return [
        f"link.security.root_ca={tmp / 'ca.pem'}",
        f"link.security.certificate={tmp / 'robot.pem'}",
        f"link.security.private_key={key}",
        f"link.security.password_file={pw}",
        f"telemetry.path={tmp / 'tel.rrd'}",
    ]


def _cases(tmp: Path) -> dict[str, tuple[str, list[str], str]]:
    """id -> (cli, argv, text the one stderr line must contain)."""
    a = ["--config", str(STUDY_A), "--check"]
    latin1 = robot_file(tmp, "robot:\n  id: caf\xe9\n".encode("latin-1"), "latin1.yaml")
    deep = robot_file(tmp, "[" * 5000 + "]" * 5000, "deep.yaml")
    deep_map = robot_file(
        tmp, "a:\n" + "".join("  " * i + " b:\n" for i in range(1, 60)), "dm.yaml"
    )
    (tmp / "list.yaml").write_text("- 1\n- 2\n")
    (tmp / "str.yaml").write_text("just a string\n")
    (tmp / "a_file").write_text("x")
    secure = str(CONFIGS / "secure" / "follower.yaml")
    (tmp / "pki").mkdir()
    return {
        "set-400-digit-float": (
            "agent",
            [*a, "--set", f"controller.d_des={BIG}"],
            "controller.d_des",
        ),
        "set-5000-digit": (
            "agent",
            [*a, "--set", f"controller.d_des={'9' * 5000}"],
            "controller.d_des",
        ),
        "set-400-digit-int": ("agent", [*a, "--set", f"loop.rate_hz={BIG}"], "loop.rate_hz"),
        "set-deep-value": (
            "agent",
            [*a, "--set", "controller.d_des=" + "[" * 5000],
            "controller.d_des",
        ),
        "set-no-path": ("agent", [*a, "--set", "=3"], "--set"),
        "set-no-equals": ("agent", [*a, "--set", "controller.d_des"], "--set"),
        "file-latin1": ("agent", ["--config", str(latin1), "--check"], "UTF-8"),
        "file-deep-list": ("agent", ["--config", str(deep), "--check"], "nested deeper"),
        "file-deep-map": ("agent", ["--config", str(deep_map), "--check"], "nested deeper"),
        "file-is-dir": ("agent", ["--config", str(tmp), "--check"], "cannot read"),
        "id-non-ascii": ("agent", [*a, "--set", "robot.id=f\u00e9"], "robot.id"),
        "id-tab": ("agent", [*a, "--set", "robot.id='a\tb'"], "robot.id"),
        "id-300-chars": ("agent", [*a, "--set", f"robot.id={'a' * 300}"], "robot.id"),
        "id-dot-dot": ("agent", [*a, "--set", "robot.id=.."], "robot.id"),
        "id-slash": ("agent", [*a, "--set", "robot.id=a/b"], "robot.id"),
        "fleet-wildcard": ("agent", [*a, "--set", "robot.fleet=a*"], "robot.fleet"),
        "predecessor-nul": (
            "agent",
            [*a, "--set", "robot.predecessor='a\\0b'"],
            "robot.predecessor",
        ),
        "follower-is-self": ("agent", [*a, "--set", "robot.follower=r0"], "robot.follower"),
        "follower-is-predecessor": (
            "agent",
            [*a, "--set", "robot.follower=leader"],
            "robot.follower",
        ),
        "calibration-missing": (
            "agent",
            [
                "--config",
                str(AMIGO),
                "--check",
                "--set",
                "drivers.camera.calibration_file=/nope.yaml",
            ],
            "drivers.camera.calibration_file",
        ),
        "calibration-not-yaml": (
            "agent",
            [
                "--config",
                str(AMIGO),
                "--check",
                "--set",
                f"drivers.camera.calibration_file={tmp / 'a_file'}",
            ],
            "drivers.camera.calibration_file",
        ),
        "root-ca-not-pem": (
            "agent",
            [
                "--config",
                secure,
                "--check",
                *[x for o in fake_pki(tmp / "pki", "garbage") for x in ("--set", o)],
            ],
            "link.security.root_ca",
        ),
        "telemetry-unwritable": (
            "agent",
            [
                "--config",
                str(AMIGO),
                "--check",
                "--set",
                f"telemetry.path={tmp / 'a_file' / 'x.rrd'}",
            ],
            "telemetry.path",
        ),
        "telemetry-is-dir": (
            "agent",
            ["--config", str(AMIGO), "--check", "--set", f"telemetry.path={tmp}"],
            "telemetry.path",
        ),
        "sim-duration-nan": ("sim", ["--scenario", str(SHORT), "--duration", "nan"], "--duration"),
        "sim-duration-inf": ("sim", ["--scenario", str(SHORT), "--duration", "inf"], "--duration"),
        "sim-duration-neg": ("sim", ["--scenario", str(SHORT), "--duration", "-1"], "--duration"),
        "sim-duration-zero": ("sim", ["--scenario", str(SHORT), "--duration", "0"], "--duration"),
        "sim-duration-1e300": (
            "sim",
            ["--scenario", str(SHORT), "--duration", "1e300"],
            "--duration",
        ),
        "sim-seed-neg": ("sim", ["--scenario", str(SHORT), "--seed", "-1"], "--seed"),
        "sim-seed-huge": ("sim", ["--scenario", str(SHORT), "--seed", BIG], "--seed"),
        "sim-step-timeout-neg": (
            "sim",
            ["--scenario", str(SHORT), "--step-timeout", "-1"],
            "--step-timeout",
        ),
        "sim-set-robot-id": ("sim", ["--scenario", str(SHORT), "--set", "robot.id=x"], "robot.id"),
        "sim-set-400-digits": (
            "sim",
            ["--scenario", str(SHORT), "--set", f"controller.d_des={BIG}"],
            "controller.d_des",
        ),
        "sim-robot-config-list": (
            "sim",
            [
                "--scenario",
                str(
                    scenario(tmp, lambda d: d.update(robot_config=str(tmp / "list.yaml")), "l.yaml")
                ),
            ],
            "robot_config",
        ),
        "sim-robot-config-str": (
            "sim",
            [
                "--scenario",
                str(
                    scenario(tmp, lambda d: d.update(robot_config=str(tmp / "str.yaml")), "s.yaml")
                ),
            ],
            "robot_config",
        ),
        "sim-robot-config-missing": (
            "sim",
            [
                "--scenario",
                str(scenario(tmp, lambda d: d.update(robot_config="nope.yaml"), "m.yaml")),
            ],
            "robot_config",
        ),
        "sim-robot-id-non-ascii": (
            "sim",
            [
                "--scenario",
                str(scenario(tmp, lambda d: d["robots"][1].update(id="f\u00e9"), "i1.yaml")),
            ],
            "robots[1].id",
        ),
        "sim-robot-id-300": (
            "sim",
            [
                "--scenario",
                str(scenario(tmp, lambda d: d["robots"][2].update(id="a" * 300), "i2.yaml")),
            ],
            "robots[2].id",
        ),
        "sim-world-huge": (
            "sim",
            [
                "--scenario",
                str(
                    scenario(
                        tmp, lambda d: d["world"].update(bounds=[-1e308, -3, 1e308, 3]), "h1.yaml"
                    )
                ),
            ],
            "world.bounds[0]",
        ),
        "sim-pose-huge": (
            "sim",
            [
                "--scenario",
                str(scenario(tmp, lambda d: d["robots"][0].update(pose=[1e200, 0, 0]), "h2.yaml")),
            ],
            "robots[0].pose",
        ),
        "sim-waypoint-outside": (
            "sim",
            [
                "--scenario",
                str(
                    scenario(
                        tmp, lambda d: d["leader"].update(waypoints=[[6, 0], [20, 0]]), "w1.yaml"
                    )
                ),
            ],
            "leader.waypoints[1]",
        ),
        "sim-waypoint-in-obstacle": (
            "sim",
            [
                "--scenario",
                str(scenario(tmp, lambda d: d["leader"].update(waypoints=[[3.0, 0.9]]), "w2.yaml")),
            ],
            "leader.waypoints[0]",
        ),
        "sim-waypoint-override-outside": (
            "sim",
            ["--scenario", str(SHORT), "--set", "leader.waypoints=[[2, 0], [6, 50]]"],
            "overrides.leader.waypoints[1]",
        ),
        "sim-out-is-a-file": (
            "sim",
            ["--scenario", str(SHORT), "--backend", "inprocess", "--out", str(tmp / "a_file")],
            "--out",
        ),
        "sim-out-under-a-file": (
            "sim",
            [
                "--scenario",
                str(SHORT),
                "--backend",
                "inprocess",
                "--out",
                str(tmp / "a_file" / "o"),
            ],
            "--out",
        ),
        "agent-stats-out-unwritable": (
            "agent",
            [*a, "--stats-out", str(tmp / "a_file" / "stats.json")],
            "--stats-out",
        ),
        "bridge-summary-unwritable": (
            "bridge",
            ["--scenario", str(SHORT), "--summary", str(tmp / "a_file" / "s.json")],
            "--summary",
        ),
        "bridge-listen-garbage": (
            "bridge",
            ["--scenario", str(SHORT), "--listen", "garbage"],
            "--listen",
        ),
        "bridge-duration-nan": (
            "bridge",
            ["--scenario", str(SHORT), "--duration", "nan"],
            "--duration",
        ),
        "teleop-rate-zero": ("teleop", ["--config", str(STUDY_A), "--rate", "0"], "--rate"),
        "teleop-rate-nan": ("teleop", ["--config", str(STUDY_A), "--rate", "nan"], "--rate"),
        "teleop-connect-garbage": (
            "teleop",
            ["--config", str(STUDY_A), "--connect", "garbage"],
            "--connect",
        ),
        "teleop-connect-bad-port": (
            "teleop",
            ["--config", str(STUDY_A), "--connect", "tcp/1.2.3.4:70000"],
            "--connect",
        ),
        "router-listen-garbage": (
            "router",
            ["--config", str(REPO / "deploy" / "zenoh" / "router.json5"), "--listen", "garbage"],
            "--listen",
        ),
        "probe-set-400-digits": (
            "probe",
            ["motor", "--config", str(AMIGO), "--set", f"drivers.motor.baud={BIG}"],
            "drivers.motor.baud",
        ),
    }


def _case_names() -> list[str]:
    # built once with a throwaway directory only to read the names
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        return list(_cases(Path(d)))


@pytest.mark.parametrize("case", _case_names())
def test_hostile_input_is_one_line_exit_2(capsys, tmp_path, case: str) -> None:
    cli, argv, needle = _cases(tmp_path)[case]
    rc, out, err = run_main(capsys, cli, argv)
    lines = err.splitlines()
    assert rc == 2, (rc, out, err)
    assert len(lines) == 1, err
    assert needle in lines[0], lines[0]
    assert "Traceback" not in err and len(lines[0]) < 400, lines[0]


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["agent.runtime.cli", "--config", "LATIN1", "--check"], "UTF-8"),
        (
            [
                "agent.runtime.cli",
                "--config",
                str(STUDY_A),
                "--check",
                "--set",
                f"controller.d_des={BIG}",
            ],
            "controller.d_des",
        ),
        (["sim_bridge.cli", "--scenario", str(SHORT), "--duration", "nan"], "--duration"),
        (["agent.link.teleop", "--config", str(STUDY_A), "--connect", "garbage"], "--connect"),
    ],
)
def test_real_cli_in_a_subprocess(tmp_path, argv: list[str], needle: str) -> None:
    latin1 = robot_file(tmp_path, "robot:\n  id: caf\xe9\n".encode("latin-1"))
    argv = [str(latin1) if a == "LATIN1" else a for a in argv]
    r = subprocess.run(
        [sys.executable, "-m", *argv], capture_output=True, text=True, cwd=REPO, timeout=60
    )
    assert r.returncode == 2, r.stderr
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in r.stderr, r.stderr


# ------------------------------------------------------------ what is accepted


@pytest.mark.parametrize(
    ("override", "field", "value"),
    [
        ("controller.d_con=4e0", "d_con", 4.0),
        ("controller.f_max=1e3", "f_max", 1000.0),
        ("controller.f_max=+1E2", "f_max", 100.0),
        ("controller.lam=.5e0", "lam", 0.5),
    ],
)
def test_yaml_12_floats_are_numbers(override: str, field: str, value: float) -> None:
    """``1e3`` is a float in YAML 1.2 (PyYAML's 1.1 reads a string; it was refused
    as "must be a number")."""
    cfg = load_robot_config(STUDY_A, [override])
    assert getattr(cfg.controller, field) == value


def test_config_error_is_one_line_whatever_it_carries() -> None:
    line = ConfigError("a.b", "x" * 5000 + "\n", "first\nsecond", "f.yaml").one_line()
    assert "\n" not in line and len(line) < 200 and line.endswith("first second"), line


def test_utf16_with_bom_and_utf8_with_bom_load(tmp_path: Path) -> None:
    text = STUDY_A.read_text()
    for name, data in (("u16.yaml", text.encode("utf-16")), ("u8.yaml", text.encode("utf-8-sig"))):
        assert load_robot_config(robot_file(tmp_path, data, name)).controller.d_des == 1.0


@pytest.mark.parametrize("good", ["leader", "f1", "amigo_2", "op@lab-pc", "a.b", "x" * 64, "A:1_2"])
def test_valid_ids(good: str) -> None:
    assert validate_id(good) == good


@pytest.mark.parametrize(
    "bad",
    [
        "",
        "a b",
        "a\tb",
        "f\u00e9",
        "x" * 65,
        "a/b",
        "a*",
        "$x",
        "a#b",
        "a?b",
        ".x",
        "-x",
        "..",
        "a\\b",
        "a\0b",
        "a+b",
        "a=b",
    ],
)
def test_invalid_ids(bad: str) -> None:
    with pytest.raises(ValueError, match=r"^id: "):
        validate_id(bad)


@pytest.mark.parametrize("bad", [".x", "a+b", "a=b", "a/b", "x" * 65])
def test_the_certificate_script_refuses_what_the_id_rule_refuses(tmp_path, bad: str) -> None:
    with pytest.raises(ValueError):
        validate_id(bad)
    script = REPO / "deploy" / "make-fleet-certs.sh"
    r = subprocess.run([str(script), str(tmp_path), bad], capture_output=True, text=True)
    assert r.returncode == 2 and "bad id" in r.stderr, r.stderr
    assert not (tmp_path / "ca.key").exists()


def test_default_operator_is_a_valid_id(monkeypatch) -> None:
    from agent.link import teleop

    monkeypatch.setattr(teleop.getpass, "getuser", lambda: "-r\u00f6ot+x")
    monkeypatch.setattr(teleop.socket, "gethostname", lambda: "lab pc=1" + "h" * 80)
    op = teleop.default_operator()
    assert validate_id(op) == op


def test_one_id_rule_for_config_link_and_sim_keys() -> None:
    """The robot config, the link's keys and the sim drivers' keys share one function."""
    import agent.core.config as config
    import drivers.sim.driver as sim_driver
    import drivers.sim.wire as sim_wire
    import sim_bridge.scenario as scenario_mod
    from drivers.ids import id_problem
    from drivers.ids import validate_id as the_rule

    assert validate_id is the_rule
    assert sim_wire.validate_id is the_rule and sim_driver.validate_id is the_rule
    assert config.id_problem is id_problem and scenario_mod.id_problem is id_problem
    assert not hasattr(sim_wire, "validate_sim_id")


# ------------------------------------------------------------ fuzz


def _leaf_paths() -> list[str]:
    from agent.core.schema import to_dict

    def walk(prefix: str, node: object) -> list[str]:
        if isinstance(node, dict) and node:
            return [p for k, v in node.items() for p in walk(f"{prefix}{k}.", v)]
        return [prefix[:-1]]

    d = to_dict(load_robot_config(STUDY_A))
    return [p for p in walk("", d) if p not in ("drivers", "link", "telemetry", "sim_faults")]


_VALUES = st.one_of(
    st.text(max_size=40),
    st.integers().map(str),
    st.integers(min_value=10**18, max_value=10**500).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from(
        [
            "1e3",
            "4e0",
            "-1e-3",
            ".inf",
            "-.nan",
            "[1, 2]",
            "{a: 1}",
            "[[[[",
            "null",
            "~",
            "''",
            "'\t'",
            "\u00e9",
        ]
    ),
)


@settings(
    max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(path=st.sampled_from(_leaf_paths()), value=_VALUES)
def test_fuzz_set_values_give_a_config_or_one_line(path: str, value: str) -> None:
    try:
        load_robot_config(STUDY_A, [f"{path}={value}"])
    except ConfigError as exc:
        line = exc.one_line()
        assert "\n" not in line and len(line) < 400, line


@settings(max_examples=150, deadline=None)
@given(raw=st.binary(max_size=200) | st.text(max_size=200).map(lambda t: t.encode("utf-8")))
def test_fuzz_config_files_give_a_config_or_one_line(tmp_path_factory, raw: bytes) -> None:
    p = tmp_path_factory.mktemp("fz") / "robot.yaml"
    p.write_bytes(raw)
    try:
        load_robot_config(p)
    except ConfigError as exc:
        line = exc.one_line()
        assert "\n" not in line and len(line) < 400, line


def _scenario_paths() -> list[tuple[str | int, ...]]:
    base = yaml.safe_load(SHORT.read_text())

    def walk(node: object, pre: tuple[str | int, ...]) -> list[tuple[str | int, ...]]:
        out = [pre] if pre else []
        if isinstance(node, dict):
            out += [p for k, v in node.items() for p in walk(v, (*pre, k))]
        elif isinstance(node, list):
            out += [p for i, v in enumerate(node) for p in walk(v, (*pre, i))]
        return out

    return walk(base, ())


_HOSTILE = st.sampled_from(
    [None, 0, -1, 1e308, -1e308, float("nan"), float("inf"), 10**400, "x", "", [], {}, [1],
     [[1, 2]], [[1, 2, 3]], {"a": 1}, True, "\u00e9" * 100, [None], [[1e308, 1e308]], [["a", "b"]]]
)  # fmt: skip


@settings(max_examples=200, deadline=None)
@given(path=st.sampled_from(_scenario_paths()), value=_HOSTILE)
def test_fuzz_scenario_fields_give_a_run_or_one_line(tmp_path_factory, path, value) -> None:
    """Any scenario field replaced by a hostile value: loads, or one ConfigError line."""
    from sim_bridge.scenario import load_scenario

    data = yaml.safe_load(SHORT.read_text())
    data["robot_config"] = str(STUDY_A)
    node = data
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    p = tmp_path_factory.mktemp("sc") / "sc.yaml"
    p.write_text(yaml.safe_dump(data))
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # numpy overflow would spill on stderr
        try:
            load_scenario(p)
        except ConfigError as exc:
            line = exc.one_line()
            assert "\n" not in line and len(line) < 400, line
