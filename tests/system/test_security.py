"""A secure fleet on loopback: the router's TLS, user/password and access control.

One fleet per module (lab = leader -> f1 -> f2, plus an operator): certificates
from deploy/make-fleet-certs.sh, a second CA that signs an impostor "f1", the
router config from agent.link.router_config with temporary paths and a free port.
Every refusal test also shows the authorised path working, so it can fail.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
import zenoh

from agent.core.config import load_robot_config
from agent.core.keys import FleetKeys
from agent.core.schema import ConfigError, load_dataclass
from agent.link.link import Link, LinkConfig, make_zenoh_config
from agent.link.router_config import FleetSpec, RouterFiles, access_control, render_json5
from agent.link.security import SecurityConfig, apply_security
from agent.link.wire import EstopMsg, QMsg, StatusMsg, decode_status
from tests.support import free_port, wait_until

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "deploy" / "make-fleet-certs.sh"
ROBOTS = ["leader", "f1", "f2"]
NAMES = [*ROBOTS, "operator"]
K = FleetKeys("lab")


class Fleet:
    def __init__(self, root: Path) -> None:
        self.dir = root / "fleet"
        self.rogue = root / "rogue"
        run = [str(SCRIPT), str(self.dir), *ROBOTS, "--operator", "operator"]
        subprocess.run(run, check=True, capture_output=True, timeout=60)
        subprocess.run([str(SCRIPT), str(self.rogue), "f1"], check=True, capture_output=True)
        for n in NAMES:
            self.password(n).write_text(f"{n}-secret\n")
            self.password(n).chmod(0o600)
        users = self.dir / "users.txt"
        users.write_text("".join(f"{n}:{n}-secret\n" for n in NAMES))
        users.chmod(0o600)
        self.port = free_port()
        d = self.dir
        self.spec = FleetSpec(
            "lab",
            list(ROBOTS),
            listen=[f"tls/127.0.0.1:{self.port}"],
            files=RouterFiles(
                str(d / "ca.pem"), str(d / "router.pem"), str(d / "router.key"), str(users)
            ),
        )
        self.config = d / "router.json5"
        self.config.write_text(render_json5(self.spec))
        self.endpoint = f"tls/127.0.0.1:{self.port}"

    def password(self, name: str) -> Path:
        return self.dir / f"{name}.password"

    def security(self, cert: str, user: str | None = None, certs: Path | None = None):
        c = certs or self.dir
        user = cert if user is None else user
        return SecurityConfig(
            root_ca=str(self.dir / "ca.pem"),
            certificate=str(c / f"{cert}.pem"),
            private_key=str(c / f"{cert}.key"),
            username=user,
            password_file=str(self.password(user)) if user else "",
        )

    def link_cfg(self, name: str, **kw) -> LinkConfig:
        return LinkConfig(
            mode="client", connect=[self.endpoint], security=self.security(name), **kw
        )

    def session(self, cert: str, user: str | None = None, certs: Path | None = None):
        cfg = LinkConfig(
            mode="client", connect=[self.endpoint], security=self.security(cert, user, certs)
        )
        return zenoh.open(make_zenoh_config(cfg))


@pytest.fixture(scope="module")
def fleet(tmp_path_factory) -> Fleet:
    return Fleet(tmp_path_factory.mktemp("secure"))


def start_router(config: Path, *extra: str) -> subprocess.Popen:
    """The real ``platoon-router`` in its own process; returns once it listens."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "agent.link.router", "--config", str(config), *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    first = proc.stdout.readline()
    if "listening on" not in first:
        proc.kill()
        raise AssertionError(f"platoon-router did not start: {first!r} {proc.stderr.read()}")
    return proc


def stop_router(proc: subprocess.Popen) -> str:
    proc.send_signal(signal.SIGTERM)
    try:
        out, _ = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return out


@pytest.fixture(scope="module")
def router(fleet):
    proc = start_router(fleet.config)
    yield proc
    stop_router(proc)


def _raw_client(endpoint: str, tls: dict | None, usrpwd: dict | None, mode: str = "client"):
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    c.insert_json5("scouting/multicast/enabled", "false")
    if tls:
        c.insert_json5("transport/link/tls", json.dumps(tls))
    if usrpwd:
        c.insert_json5("transport/auth/usrpwd", json.dumps(usrpwd))
    return c


def _matched(session: zenoh.Session, key: str, **kw) -> zenoh.Publisher:
    """A publisher on ``key``, once Zenoh knows a subscriber for it through the
    router (what a fixed sleep stood in for: a put before that is not routed).
    The caller undeclares it, or closes the session."""
    pub = session.declare_publisher(key, **kw)
    wait_until(lambda: pub.matching_status.matching, 5)
    return pub


def _q(sender: str, seq: int, q: float) -> bytes:
    return QMsg(sender, seq, float(seq), q).encode()


# -- the script ---------------------------------------------------------------


def test_certificates_name_the_robots_and_keys_are_private(fleet):
    for n in NAMES:
        assert os.stat(fleet.dir / f"{n}.key").st_mode & 0o777 == 0o600
        subject = subprocess.run(
            ["openssl", "x509", "-in", str(fleet.dir / f"{n}.pem"), "-noout", "-subject"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
        assert subject.strip().endswith(f"CN = {n}") or subject.strip().endswith(f"CN={n}")
    text = subprocess.run(
        [
            "openssl",
            "x509",
            "-in",
            str(fleet.dir / "router.pem"),
            "-noout",
            "-ext",
            "subjectAltName",
        ],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "IP Address:127.0.0.1" in text and "DNS:localhost" in text
    ok = subprocess.run(
        ["openssl", "verify", "-CAfile", str(fleet.dir / "ca.pem"), str(fleet.rogue / "f1.pem")],
        capture_output=True,
    )
    assert ok.returncode != 0  # the impostor's certificate is not of this fleet


# -- (a) (c) (d): who may connect ------------------------------------------------------


def test_authorised_robot_connects_and_its_q_arrives(fleet, router):
    with (
        Link(fleet.link_cfg("leader"), "lab", "leader", "f1") as lead,
        Link(fleet.link_cfg("f1"), "lab", "f1", "f2") as f1,
    ):
        wait_until(f1.q_has_subscriber, 5)
        f1.publish_q(0.5)
        wait_until(lambda: lead.latest_q() is not None, 5)
        assert lead.latest_q().msg.q == 0.5
        wait_until(lambda: lead.follower_alive() is True, 5)


@pytest.mark.parametrize(
    "case",
    ["no-client-certificate", "plain-tcp", "no-tls-config", "no-user-password", "rogue-ca-cert"],
)
def test_session_without_valid_credentials_cannot_open(fleet, router, case):
    d, up = fleet.dir, {"user": "f1", "password": "f1-secret"}
    ca = {"root_ca_certificate": str(d / "ca.pem")}
    mtls = ca | {
        "enable_mtls": True,
        "connect_certificate": str(d / "f1.pem"),
        "connect_private_key": str(d / "f1.key"),
    }
    rogue = mtls | {
        "connect_certificate": str(fleet.rogue / "f1.pem"),
        "connect_private_key": str(fleet.rogue / "f1.key"),
    }
    endpoint, tls, usrpwd = {
        "no-client-certificate": (fleet.endpoint, ca, up),
        "plain-tcp": (f"tcp/127.0.0.1:{fleet.port}", None, up),
        "no-tls-config": (fleet.endpoint, None, up),
        "no-user-password": (fleet.endpoint, mtls, None),
        "rogue-ca-cert": (fleet.endpoint, rogue, up),
    }[case]
    with pytest.raises(zenoh.ZError):
        zenoh.open(_raw_client(endpoint, tls, usrpwd)).close()
    # the same session with the fleet's certificate and password opens
    zenoh.open(_raw_client(fleet.endpoint, mtls, up)).close()


def test_router_certificate_of_another_ca_is_refused_by_the_robot(fleet, router):
    sec = fleet.security("f1")
    sec.root_ca = str(fleet.rogue / "ca.pem")  # the robot trusts another CA than the router's
    cfg = LinkConfig(mode="client", connect=[fleet.endpoint], security=sec)
    with pytest.raises(zenoh.ZError):
        zenoh.open(make_zenoh_config(cfg)).close()


def test_unauthorised_peer_opens_but_nothing_it_sends_arrives(fleet, router):
    """A peer-mode session opens even when every connect fails (it retries), so
    the refusal must show as silence: its q never arrives, the real f1's does."""
    with Link(fleet.link_cfg("leader"), "lab", "leader", "f1") as lead:
        intruder = zenoh.open(
            _raw_client(
                fleet.endpoint, {"root_ca_certificate": str(fleet.dir / "ca.pem")}, None, "peer"
            )
        )
        try:
            for seq in range(1, 21):
                intruder.put(K.q("f1"), _q("f1", seq, 0.9))
            with fleet.session("f1") as f1:
                _matched(f1, K.q("f1")).put(_q("f1", 1000, 0.25))
                wait_until(lambda: lead.latest_q() is not None, 5)
            time.sleep(0.1)
            assert lead.latest_q().msg.q == 0.25
            assert lead.counters()[K.q("f1")]["received"] == 1
        finally:
            intruder.close()


@pytest.mark.parametrize("password, opens", [("wrong", False), ("f2-secret", True)])
def test_user_password(fleet, router, password, opens):
    tls = {
        "root_ca_certificate": str(fleet.dir / "ca.pem"),
        "enable_mtls": True,
        "connect_certificate": str(fleet.dir / "f2.pem"),
        "connect_private_key": str(fleet.dir / "f2.key"),
    }
    conf = _raw_client(fleet.endpoint, tls, {"user": "f2", "password": password})
    if opens:
        s = zenoh.open(conf)
        assert len(list(s.info.routers_zid())) == 1
        s.close()
    else:
        with pytest.raises(zenoh.ZError):
            zenoh.open(conf).close()


# -- (b): what an authenticated robot may publish -------------------------------------


def test_robot_cannot_publish_another_robots_q_or_status(fleet, router):
    statuses: list[str] = []
    with (
        Link(fleet.link_cfg("leader"), "lab", "leader", "f1") as lead,
        fleet.session("operator") as op,
        fleet.session("f2") as f2,
        fleet.session("f1") as f1,
    ):
        sub = op.declare_subscriber(
            K.all_status(), lambda s: statuses.append(decode_status(s.payload.to_bytes()).robot)
        )
        block = zenoh.CongestionControl.BLOCK
        f1_q = _matched(f1, K.q("f1"), congestion_control=block)
        status = StatusMsg("f1", 1, 0.0, "follow", 1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0)
        for seq in range(1, 21):
            f2.put(K.q("f1"), _q("f1", 10_000 + seq, 0.9))  # f2 forges f1's q ...
            f2.put(K.status("f1"), status.encode())  # ... and f1's status
        for seq in range(1, 6):  # BLOCK: every one of the five is counted below
            f1_q.put(_q("f1", seq, 0.25))
        # f1's own status, until the operator has one (its subscription's routing
        # through the router is not visible to f1: no matching status there)
        wait_until(lambda: statuses or f1.put(K.status("f1"), status.encode()), 5)
        wait_until(lambda: lead.counters()[K.q("f1")]["received"] >= 5, 5)
        time.sleep(0.2)
        assert lead.counters()[K.q("f1")]["received"] == 5
        assert lead.latest_q().msg.q == 0.25 and lead.latest_q().msg.seq == 5
        assert set(statuses) == {"f1"}, statuses
        sub.undeclare()


def test_only_an_operator_moves_the_estop(fleet, router):
    with (
        Link(fleet.link_cfg("leader"), "lab", "leader", "f1") as lead,
        Link(fleet.link_cfg("operator"), "lab", "operator", None) as op,
        fleet.session("f1") as f1,
        fleet.session("f1", user="operator") as mixed,  # f1's certificate, operator's password
    ):
        # routed: the leader's estop subscriber is known through the router
        wait_until(lambda: op._pub_estop.matching_status.matching, 5)
        for who, s in (("f1", f1), ("mixed", mixed)):
            s.put(K.estop(), EstopMsg(True, 1, 0.0, f"robot-{who}").encode())
        op.publish_estop(True, operator="operator")
        wait_until(lead.estop_engaged, 5)
        f1.put(K.estop(), EstopMsg(False, 10**9, 0.0, "operator").encode())  # forged release
        time.sleep(0.3)
        assert lead.estop_holders() == ["operator"]
        op.publish_estop(False, operator="operator")
        wait_until(lambda: not lead.estop_engaged(), 5)


def test_late_robot_learns_the_latched_estop_through_the_router(fleet, router):
    with (
        Link(fleet.link_cfg("leader"), "lab", "leader", "f1") as lead,
        Link(fleet.link_cfg("operator"), "lab", "operator", None) as op,
    ):
        wait_until(lambda: op._pub_estop.matching_status.matching, 5)
        op.publish_estop(True, operator="operator")
        wait_until(lead.estop_engaged, 5)
        with Link(fleet.link_cfg("f1"), "lab", "f1", "f2") as f1:
            assert f1.estop_engaged()  # from the leader's answer to its start-up query
        op.publish_estop(False, operator="operator")
        wait_until(lambda: not lead.estop_engaged(), 5)


REPLIES = f"{K.estop()} (replies)"


def test_robot_cannot_answer_estop_queries_with_a_forged_engage(fleet, router):
    """Before the fix: a robot with valid credentials answered a starting robot's
    e-stop query with an engage of seq 2**64-1 in the operator's name; it was
    latched, no release could carry a higher seq, and healthy robots repeated it
    to robots that started later, even after the bad robot had left."""
    forged = EstopMsg(True, 2**64 - 1, 0.0, "operator").encode()
    asked = []

    def rogue_answer(query: zenoh.Query) -> None:
        asked.append(1)
        query.reply(K.estop(), forged)

    with (
        Link(fleet.link_cfg("operator"), "lab", "operator", None) as op,
        Link(fleet.link_cfg("leader"), "lab", "leader", "f1") as lead,
    ):
        with fleet.session("f1") as rogue:
            rogue.declare_queryable(K.estop(), rogue_answer)
            time.sleep(0.3)
            # a robot that starts now asks; only the router's register may answer
            with Link(fleet.link_cfg("f2"), "lab", "f2", None) as f2:
                assert not f2.estop_engaged(), f2.estop_holders()
                assert f2.counters()[REPLIES]["received"] == 0
                # the operator's engage and release still work, whatever any robot said
                op.publish_estop(True, operator="operator")
                wait_until(lambda: f2.estop_engaged() and lead.estop_engaged(), 5)
                op.publish_estop(False, operator="operator")
                wait_until(lambda: not f2.estop_engaged() and not lead.estop_engaged(), 5)
        # the rogue has left: a robot starting now is not stopped by anything it said
        with Link(fleet.link_cfg("f1"), "lab", "f1", "f2") as f1:
            assert not f1.estop_engaged(), f1.estop_holders()
        assert asked == []  # the router never even routed a query to the rogue


def test_operator_with_a_clock_an_hour_fast_cannot_block_another_operators_release(fleet, router):
    """Before the fix the seq of platoon-teleop's messages was the operator's wall
    clock in microseconds and a release had to carry a higher seq than the
    engage: a laptop an hour fast engaged, every other laptop's release was
    dropped as out of order for an hour. Now the order is arrival order."""
    now_us = time.time_ns() // 1000
    hour_fast = EstopMsg(True, now_us + 3_600_000_000, time.time() + 3600, "operator")
    release = EstopMsg(False, now_us, time.time(), "operator")
    with (
        Link(fleet.link_cfg("leader"), "lab", "leader", "f1") as lead,
        fleet.session("operator") as laptop_fast,
        fleet.session("operator") as laptop_ok,
    ):
        fast = laptop_fast.declare_publisher(K.estop())
        ok = laptop_ok.declare_publisher(K.estop())
        wait_until(lambda: fast.matching_status.matching and ok.matching_status.matching, 5)
        fast.put(hour_fast.encode())
        wait_until(lead.estop_engaged, 5)
        # a robot starting now learns the engage from the router's register
        with Link(fleet.link_cfg("f1"), "lab", "f1", "f2") as f1:
            assert f1.estop_engaged()
            ok.put(release.encode())
            wait_until(lambda: not lead.estop_engaged() and not f1.estop_engaged(), 5)
        # and the register forgot it too: the next robot to start is free
        with Link(fleet.link_cfg("f2"), "lab", "f2", None) as f2:
            assert not f2.estop_engaged()
        fast.undeclare()
        ok.undeclare()


def test_router_register_keeps_the_latched_estop_across_a_restart(fleet, tmp_path):
    """With --estop-state a robot that starts after the router restarted still
    comes up stopped (robots no longer answer each other in a secure fleet)."""
    port = free_port()
    config = tmp_path / "router.json5"
    spec = FleetSpec("lab", list(ROBOTS), listen=[f"tls/127.0.0.1:{port}"], files=fleet.spec.files)
    config.write_text(render_json5(spec))
    state = tmp_path / "estop.json"
    ep = [f"tls/127.0.0.1:{port}"]

    def cfg(name: str) -> LinkConfig:
        return LinkConfig(mode="client", connect=ep, security=fleet.security(name))

    proc = start_router(config, "--estop-state", str(state))
    try:
        with Link(cfg("operator"), "lab", "operator", None) as op:
            with Link(cfg("leader"), "lab", "leader", "f1") as lead:
                op.publish_estop(True, operator="operator")
                wait_until(lead.estop_engaged, 5)
                wait_until(state.exists, 5)
            stop_router(proc)
            proc = start_router(config, "--estop-state", str(state))
            with Link(cfg("f1"), "lab", "f1", "f2") as f1:
                assert f1.estop_holders() == ["operator"]
                op2 = Link(cfg("operator"), "lab", "operator", None)
                with op2:
                    op2.publish_estop(False, operator="operator")
                    wait_until(lambda: not f1.estop_engaged(), 5)
    finally:
        stop_router(proc)


def test_access_control_is_default_deny_with_one_subject_per_name(fleet):
    acl = access_control(fleet.spec)
    assert acl["enabled"] and acl["default_permission"] == "deny"
    assert all(r["permission"] == "allow" for r in acl["rules"])
    subjects = {s["id"]: s for s in acl["subjects"]}
    assert sorted(subjects) == sorted(NAMES)
    assert subjects["f1"]["cert_common_names"] == ["f1"] == subjects["f1"]["usernames"]
    puts = {
        r["id"]: r["key_exprs"]
        for r in acl["rules"]
        if r["messages"] == ["put"] and r["flows"] == ["ingress"]
    }
    assert puts["f1-publish"] == [K.q("f1"), K.status("f1")]
    assert K.estop() in puts["operator-command"]
    robots_put = [k for rid, keys in puts.items() if not rid.startswith("operator") for k in keys]
    assert K.estop() not in robots_put


# -- (e) the CLI and a Link through it ------------------------------------------------------


def test_platoon_router_cli_carries_q_between_two_links(fleet):
    port = free_port()
    proc = subprocess.Popen(
        [
            *(sys.executable, "-m", "agent.link.router", "--config", str(fleet.config)),
            *("--listen", f"tls/127.0.0.1:{port}"),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    try:
        first = proc.stdout.readline()
        assert f"listening on tls/127.0.0.1:{port}" in first
        assert "client certificates" in first and "default deny" in first
        ep = [f"tls/127.0.0.1:{port}"]
        lead_cfg = LinkConfig(mode="client", connect=ep, security=fleet.security("leader"))
        f1_cfg = LinkConfig(mode="client", connect=ep, security=fleet.security("f1"))
        with (
            Link(lead_cfg, "lab", "leader", "f1") as lead,
            Link(f1_cfg, "lab", "f1", "f2") as f1,
        ):
            wait_until(f1.q_has_subscriber, 5)
            n = 100
            for i in range(n):
                f1.publish_q((i % 10) / 10)  # the robots' DROP congestion control
                time.sleep(0.01)
            # the newest q arrives (re-sent if DROP took it): waited for, not slept.
            # How many of the burst DROP let through is load's choice, not the
            # router's: what the router owes is that what it carries is whole.
            wait_until(lambda: lead.latest_q().msg.seq == n, 5)
            c = lead.counters()[K.q("f1")]
            assert c["accepted"] >= 1 and c["malformed"] == 0 and c["errors"] == 0
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=10)
        assert proc.returncode == 0, err
        assert "identity f1" in out and "identity leader" in out
        assert out.rstrip().endswith("platoon-router: closed")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _router_main(args: list[str], capsys) -> tuple[int, str]:
    from agent.link.router import main

    rc = main(args)
    return rc, capsys.readouterr().err


def test_platoon_router_bad_config_exits_2_with_one_line(fleet, tmp_path, capsys):
    rc, err = _router_main(["--config", str(tmp_path / "missing.json5")], capsys)
    assert rc == 2 and err.count("\n") == 1 and "missing.json5: no such file" in err
    bad = tmp_path / "bad.json5"
    bad.write_text("{mode: router,, }")
    rc, err = _router_main(["--config", str(bad)], capsys)
    assert rc == 2 and err.count("\n") == 1 and "bad.json5" in err
    nocert = tmp_path / "nocert.json5"
    nocert.write_text(fleet.config.read_text().replace("router.pem", "gone.pem"))
    rc, err = _router_main(["--config", str(nocert)], capsys)
    assert rc == 2 and err.count("\n") == 1
    assert "transport/link/tls/listen_certificate" in err and "gone.pem" in err
    peer = tmp_path / "peer.json5"
    peer.write_text('{mode: "peer"}')
    rc, err = _router_main(["--config", str(peer)], capsys)
    assert rc == 2 and "mode" in err


# -- the robot side's config -----------------------------------------------------------


def test_security_config_refuses_unsafe_or_incomplete_files(fleet, tmp_path):
    good = fleet.security("f1")
    good.validate()
    loose = tmp_path / "loose.password"
    loose.write_text("pw\n")
    loose.chmod(0o644)
    empty = tmp_path / "empty.password"
    empty.write_text("\n")
    empty.chmod(0o600)
    cases = {
        "password_file": dict(password_file=str(loose)),
        "password_file:": dict(password_file=str(empty)),
        "root_ca": dict(root_ca=str(tmp_path / "nope.pem")),
        "private_key": dict(private_key=""),
        "username": dict(username="", password_file=str(fleet.password("f1"))),
    }
    for expect, change in cases.items():
        sec = SecurityConfig(**{**good.__dict__, **change})
        with pytest.raises(ValueError) as exc:
            sec.validate()
        assert str(exc.value).startswith(expect.rstrip(":")), str(exc.value)
    assert "world-readable" in _err(
        SecurityConfig(**{**good.__dict__, "password_file": str(loose)})
    )


def _err(sec: SecurityConfig) -> str:
    try:
        sec.validate()
    except ValueError as exc:
        return str(exc)
    return ""


def test_link_config_with_security_is_a_tls_client(fleet):
    sec = {
        "root_ca": str(fleet.dir / "ca.pem"),
        "certificate": str(fleet.dir / "f1.pem"),
        "private_key": str(fleet.dir / "f1.key"),
        "username": "f1",
        "password_file": str(fleet.password("f1")),
    }
    base = {"mode": "client", "connect": [fleet.endpoint], "security": sec}
    cfg = load_dataclass(LinkConfig, base, "link")
    assert isinstance(cfg.security, SecurityConfig) and cfg.security.username == "f1"
    for change, path in [
        ({"mode": "peer", "listen": ["tls/127.0.0.1:1"]}, "link.mode"),
        ({"connect": ["tcp/127.0.0.1:7447"]}, "link.connect[0]"),
        ({"security": {**sec, "password": "inline"}}, "link.security.password"),
        ({"security": {**sec, "private_key": "/nonexistent.key"}}, "link.security.private_key"),
    ]:
        with pytest.raises(ConfigError) as exc:
            load_dataclass(LinkConfig, {**base, **change}, "link")
        assert exc.value.path == path, exc.value.one_line()
    c = zenoh.Config()
    apply_security(c, cfg.security)
    tls = json.loads(c.get_json("transport/link/tls"))
    assert tls["enable_mtls"] and tls["verify_name_on_connect"]
    assert tls["connect_certificate"].endswith("f1.pem")
    assert json.loads(c.get_json("transport/link/protocols")) == ["tls"]
    assert json.loads(c.get_json("transport/auth/usrpwd/password")) == "f1-secret"
    plain = zenoh.Config()
    apply_security(plain, SecurityConfig())  # off by default: nothing inserted
    assert json.loads(plain.get_json("transport/auth/usrpwd/user")) is None


@pytest.mark.parametrize("name, robot", [("leader", "leader"), ("follower", "f1")])
def test_secure_robot_configs_load(fleet, name, robot):
    d = fleet.dir
    cfg = load_robot_config(
        ROOT / "configs" / "secure" / f"{name}.yaml",
        [
            f"link.security.root_ca={d / 'ca.pem'}",
            f"link.security.certificate={d / robot}.pem",
            f"link.security.private_key={d / robot}.key",
            f"link.security.password_file={fleet.password(robot)}",
        ],
    )
    assert cfg.robot.id == robot == cfg.link["security"]["username"]
    assert cfg.link["mode"] == "client"
    with pytest.raises(ConfigError) as exc:  # as shipped: the deployed paths, absent here
        load_robot_config(ROOT / "configs" / "secure" / f"{name}.yaml")
    assert exc.value.path.startswith("link.security.")


def test_shipped_router_config_is_the_generators_output_and_parses():
    shipped = ROOT / "deploy" / "zenoh" / "router.json5"
    assert shipped.read_text() == render_json5(FleetSpec("lab", list(ROBOTS)))
    conf = zenoh.Config.from_file(str(shipped))
    assert json.loads(conf.get_json("access_control/default_permission")) == "deny"
    assert json.loads(conf.get_json("transport/link/tls/enable_mtls")) is True


def test_cert_script_help_and_bad_id(tmp_path):
    out = subprocess.run([str(SCRIPT), "--help"], capture_output=True, text=True, check=True)
    assert "CN = the robot id" in out.stdout
    bad = subprocess.run([str(SCRIPT), str(tmp_path), "f1/q"], capture_output=True, text=True)
    assert bad.returncode == 2 and "bad id" in bad.stderr
    assert not (tmp_path / "ca.key").exists()


def test_platoon_teleop_sends_the_estop_through_the_secure_router(fleet, router, tmp_path):
    """The operator's tool keeps ``mode: client`` when its config has security,
    so an operator's engage and release reach a robot through the router."""
    from agent.link.teleop import main as teleop_main

    data = yaml.safe_load((ROOT / "configs" / "secure" / "leader.yaml").read_text())
    sec = fleet.security("operator")
    data["link"]["connect"] = [fleet.endpoint]
    data["link"]["security"] = {
        "root_ca": sec.root_ca,
        "certificate": sec.certificate,
        "private_key": sec.private_key,
        "username": sec.username,
        "password_file": sec.password_file,
    }
    op_cfg = tmp_path / "operator.yaml"
    op_cfg.write_text(yaml.safe_dump(data))
    with Link(fleet.link_cfg("leader"), "lab", "leader", "f1") as lead:
        # (no sleep for routing: the tool waits --wait s for a matching subscriber)
        args = ["--config", str(op_cfg), "--operator", "operator", "--wait", "3"]
        assert teleop_main([*args, "--estop", "engage"]) == 0
        assert wait_until(lead.estop_engaged, 5)
        assert lead.estop_holders() == ["operator"]
        assert teleop_main([*args, "--estop", "release"]) == 0
        assert wait_until(lambda: not lead.estop_engaged(), 5)
