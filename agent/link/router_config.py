"""The Zenoh router configuration of a secure fleet, generated from the robot ids.

Why generated: the access-control rules name every robot's keys one by one
(exact keys match fastest and cannot over-match, see Zenoh's ACL guidelines), so
a fleet of N robots has 9 N + 3 rules. Writing them by hand invites exactly the
typo that silently opens or closes a key. ``deploy/zenoh/router.json5`` is this
module's output for the fleet ``lab`` = leader, f1, f2 plus one operator.

What the rules say (all under ``<prefix>/<fleet>/``, keys from :mod:`agent.core.keys`;
``default_permission: deny``, so anything not listed is dropped by the router):

- robot R (subject: certificate CN = R AND username = R) may publish ``R/q`` and
  ``R/status`` and declare the liveliness token ``R/alive``; it may subscribe
  to its follower F's ``F/q``, to ``estop``, to its own ``R/teleop``,
  ``R/pose_ext`` and ``R/detach``, and watch every robot's token (``*/alive``:
  its follower's, and the fleet's, on which :class:`agent.link.link.Link` re-asks for
  the latched e-stop). The router forwards (egress) to R only those keys, plus
  the subscriber declarations on R's own q/status (so R's publisher knows
  whether its predecessor listens).
- e-stop sync: a robot queries ``estop`` at start and when a fleet token appears
  (agent/link/link.py ``_declare_estop_sync``); only the router's own e-stop
  register answers (agent/link/estop_register.py, the router's session, which no
  rule restricts). Robots may ``query`` ``estop`` (ingress) and receive the
  register's ``reply`` (egress), but may neither declare a queryable nor reply on
  it: a robot's answer could carry any engage, e.g. one in the operator's name
  with seq 2**64-1 (tests/system/test_security.py).
- an operator (subject: CN = name AND username = name) may publish ``estop``
  (engage and release), every robot's ``teleop``, ``pose_ext`` and ``detach``,
  and may subscribe to and query everything of the fleet.
- nobody else may publish anything: a robot's put on another robot's key, or on
  ``estop``, is dropped at the router (measured, tests/system/test_security.py).

The e-stop: engage and release share the key ``estop`` and the payload's
``operator`` field is chosen by the sender, so the router cannot tell a release
from an engage or an operator's name from a forged one. So only operators may
PUT on ``estop`` and only the router's register may answer on it: authority is
the session's authenticated identity (subject ``operator``), never a field of
the message, and robots order e-stop messages by arrival, never by a seq an
operator's clock chose (agent/link/estop.py, docs/safety.md).

Authentication: every session holds a client certificate of the fleet CA
(mutual TLS) AND a user/password (Zenoh's usrpwd: once the router has a
dictionary it refuses any session without valid credentials, measured with
eclipse-zenoh 1.10.2). The subject needs both, so a stolen password alone or a
copied certificate alone is not enough, and a robot's credentials never make
an operator.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field

from agent.core.keys import DEFAULT_PREFIX, FleetKeys, validate_id

_SUB_LIVELINESS = ["declare_liveliness_subscriber", "liveliness_query"]
_ASK = ["query"]
"""A robot may ASK for the latched e-stop (ingress) ..."""
_HEAR = ["declare_queryable", "reply"]
"""... and hear the router's register answer (egress); it may never declare a
queryable or reply on the e-stop key itself (agent/link/estop_register.py)."""


@dataclass
class RouterFiles:
    """Paths the router reads (relative paths resolve against its working directory)."""

    root_ca: str = "/etc/platoon/certs/ca.pem"
    certificate: str = "/etc/platoon/certs/router.pem"
    private_key: str = "/etc/platoon/certs/router.key"
    dictionary: str = "/etc/platoon/router-users.txt"


@dataclass
class FleetSpec:
    """A fleet: robots in chain order (robots[i+1] follows robots[i]) and operators."""

    fleet: str
    robots: list[str]
    operators: list[str] = field(default_factory=lambda: ["operator"])
    prefix: str = DEFAULT_PREFIX
    listen: list[str] = field(default_factory=lambda: ["tls/0.0.0.0:7447"])
    files: RouterFiles = field(default_factory=RouterFiles)
    lease_ms: int = 1000

    def validate(self) -> None:
        FleetKeys(self.fleet, self.prefix)  # raises on a bad fleet or prefix
        if not self.robots:
            raise ValueError("robots: a fleet needs at least one robot")
        names = [validate_id(r, "robots") for r in self.robots]
        names += [validate_id(o, "operators") for o in self.operators]
        if len(set(names)) != len(names):
            raise ValueError("robots: robot and operator names must be distinct")
        if not self.listen or not all(ep.startswith("tls/") for ep in self.listen):
            raise ValueError("listen: a secure router listens on tls/ endpoints only")


def _rule(rid: str, messages: list[str], flow: str, keys: list[str]) -> dict:
    return {
        "id": rid,
        "messages": messages,
        "flows": [flow],
        "permission": "allow",
        "key_exprs": keys,
    }


def access_control(spec: FleetSpec) -> dict:
    """The ``access_control`` section: default deny, one subject and policy per name."""
    spec.validate()
    k = FleetKeys(spec.fleet, spec.prefix)
    rules: list[dict] = []
    subjects: list[dict] = []
    policies: list[dict] = []
    fleet_alive = [k.all_alive()]
    sync = [k.estop()]
    for i, r in enumerate(spec.robots):
        follower = spec.robots[i + 1] if i + 1 < len(spec.robots) else None
        inbox = [k.estop(), k.teleop(r), k.pose_ext(r)]
        if follower is not None:
            inbox = [k.q(follower), *inbox, k.detach(r)]
        mine = [k.q(r), k.status(r)]
        own = [
            _rule(f"{r}-publish", ["put"], "ingress", mine),
            _rule(f"{r}-token", ["liveliness_token"], "ingress", [k.alive(r)]),
            _rule(f"{r}-subscribe", ["declare_subscriber"], "ingress", inbox),
            _rule(f"{r}-receive", ["put"], "egress", inbox),
            _rule(f"{r}-matching", ["declare_subscriber"], "egress", mine),
            _rule(f"{r}-watch", _SUB_LIVELINESS, "ingress", fleet_alive),
            _rule(f"{r}-see", ["liveliness_token", "reply"], "egress", fleet_alive),
            _rule(f"{r}-estop-ask", _ASK, "ingress", sync),
            _rule(f"{r}-estop-hear", _HEAR, "egress", sync),
        ]
        rules += own
        subjects.append({"id": r, "cert_common_names": [r], "usernames": [r]})
        policies.append({"id": f"{r}-policy", "subjects": [r], "rules": [x["id"] for x in own]})
    everything = [f"{k.root}/**"]
    commands = [k.estop()]
    for r in spec.robots:
        commands += [k.teleop(r), k.pose_ext(r), k.detach(r)]
    op_rules = [
        _rule("operator-command", ["put"], "ingress", commands),
        _rule(
            "operator-monitor",
            ["declare_subscriber", *_SUB_LIVELINESS, "query"],
            "ingress",
            everything,
        ),
        _rule(
            "operator-receive",
            ["put", "liveliness_token", "reply", "declare_subscriber", "declare_queryable"],
            "egress",
            everything,
        ),
    ]
    rules += op_rules
    for o in spec.operators:
        subjects.append({"id": o, "cert_common_names": [o], "usernames": [o]})
    if spec.operators:
        policies.append(
            {
                "id": "operators-policy",
                "subjects": list(spec.operators),
                "rules": [x["id"] for x in op_rules],
            }
        )
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def router_config(spec: FleetSpec) -> dict:
    """The whole router config as a mapping (what ``zenoh.Config.from_json5`` takes)."""
    acl = access_control(spec)
    f = spec.files
    return {
        "mode": "router",
        "listen": {"endpoints": list(spec.listen)},
        "connect": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {
            "link": {
                "protocols": ["tls"],
                "tx": {"lease": spec.lease_ms, "keep_alive": 4},
                "tls": {
                    "root_ca_certificate": f.root_ca,
                    "listen_certificate": f.certificate,
                    "listen_private_key": f.private_key,
                    "enable_mtls": True,
                    "close_link_on_expiration": True,
                },
            },
            "auth": {"usrpwd": {"dictionary_file": f.dictionary}},
        },
        "adminspace": {"enabled": False},
        # read by platoon-router, not by Zenoh: the keys its e-stop register serves
        "metadata": {"platoon": {"estop_keys": [FleetKeys(spec.fleet, spec.prefix).estop()]}},
        "access_control": acl,
    }


_HEADER = """\
// Zenoh router of a secure platoon fleet: platoon-router --config deploy/zenoh/router.json5
//
// GENERATED by deploy/make_router_config.py (agent/link/router_config.py documents every rule);
// regenerate rather than edit by hand:
//   python deploy/make_router_config.py --fleet {fleet} --robots {robots} \\
//       --operators {operators} > deploy/zenoh/router.json5
//
// To add a robot (say f3, following {last}):
//   1. deploy/make-fleet-certs.sh /etc/platoon/certs f3       (reuses the CA; CN = f3)
//   2. add "f3:<password>" to the dictionary file ({dictionary}, chmod 600)
//   3. regenerate this file with --robots {robots},f3, restart the router
//   4. give f3 a configs/secure/ overlay (robot.id f3, predecessor {last}), and set
//      robot.follower: f3 on {last}
// The rules are positional: robots[i+1] follows robots[i]; each robot may publish only its
// own q and status and its own liveliness token, and hears only its follower's q and
// token, the e-stop and its own teleop/pose_ext. Only operators may publish the e-stop, and
// only platoon-router's own e-stop register (metadata.platoon.estop_keys) answers queries on it.
//
// Every session (robot or operator) needs a certificate of the fleet CA (mutual TLS) and a
// user/password from the dictionary; its subject is matched on both (CN = username = id).
// Paths are absolute as deployed (docs/deploy.md); test fleets generate their own.
"""


def render_json5(spec: FleetSpec) -> str:
    """The router config as commented JSON5 text (JSON is valid JSON5)."""
    head = _HEADER.format(
        fleet=spec.fleet,
        robots=",".join(spec.robots),
        operators=",".join(spec.operators),
        last=spec.robots[-1],
        dictionary=spec.files.dictionary,
    )
    return head + _dump(router_config(spec)) + "\n"


def _dump(obj: object, indent: int = 0, width: int = 100) -> str:
    """JSON, one line per item that fits in ``width`` (a rule per line reads as a table)."""
    flat = json.dumps(obj)
    if len(flat) + indent <= width or not isinstance(obj, dict | list) or not obj:
        return flat
    pad = " " * (indent + 2)
    if isinstance(obj, dict):
        items = [f"{pad}{json.dumps(k)}: {_dump(v, indent + 2, width)}" for k, v in obj.items()]
        return "{\n" + ",\n".join(items) + "\n" + " " * indent + "}"
    items = [pad + _dump(v, indent + 2, width) for v in obj]
    return "[\n" + ",\n".join(items) + "\n" + " " * indent + "]"


def main(argv: Sequence[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(
        prog="make_router_config",
        description="Print the JSON5 config of a secure fleet's Zenoh router "
        "(TLS with client certificates, user/password, access control: each robot "
        "publishes only its own keys, only operators the e-stop).",
    )
    ap.add_argument("--fleet", required=True, help="fleet id (robot.fleet in the robot configs)")
    ap.add_argument(
        "--robots", required=True, help="robot ids in chain order, leader first: leader,f1,f2"
    )
    ap.add_argument("--operators", default="operator", help="operator names (default: operator)")
    ap.add_argument("--prefix", default=DEFAULT_PREFIX)
    ap.add_argument("--listen", action="append", help="tls endpoint (default tls/0.0.0.0:7447)")
    ap.add_argument("--certs", default="/etc/platoon/certs", help="dir of ca/router .pem/.key")
    ap.add_argument("--dictionary", default="/etc/platoon/router-users.txt")
    args = ap.parse_args(argv)
    d = args.certs.rstrip("/")
    spec = FleetSpec(
        fleet=args.fleet,
        robots=[r for r in args.robots.split(",") if r],
        operators=[o for o in args.operators.split(",") if o],
        prefix=args.prefix,
        listen=args.listen or ["tls/0.0.0.0:7447"],
        files=RouterFiles(f"{d}/ca.pem", f"{d}/router.pem", f"{d}/router.key", args.dictionary),
    )
    try:
        text = render_json5(spec)
    except ValueError as exc:
        ap.exit(2, f"make_router_config: {exc}\n")
    print(text, end="")
    return 0
