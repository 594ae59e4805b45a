"""Command-line pieces every platoon CLI shares: ``--config``/``--set``, checked numbers,
Zenoh endpoints, and a parser whose errors are one line.

Why one module: the ``--config`` / ``--set PATH=VALUE`` block was written out in
four CLIs, and each bad flag value (``--duration nan``, ``--rate 0``,
``--connect garbage``) reached a traceback or a hang in some of them. Here a bad
value is refused by argparse itself, as one line naming the flag, exit 2.
"""

from __future__ import annotations

import argparse
import logging
import math
import re
import sys
from collections.abc import Callable
from typing import Any, NoReturn

EXIT_BAD_CONFIG = 2

_ENDPOINT = re.compile(r"^(?P<proto>[a-z][a-z0-9-]*)/(?P<addr>[^\s?#]+)(?:\?[^\s#]*)?(?:#\S*)?$")
_HOST_PORT = re.compile(r"^(?:\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):(?P<port>[0-9]{1,5})$")
_PORTED = frozenset(("tcp", "udp", "tls", "quic", "ws"))


LOG_LEVELS = ("debug", "info", "warning", "error")


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line on stderr, exit 2.

    Every platoon command gets ``--version`` and ``--log-level`` here: parsing
    sets up :mod:`logging` (level, logger name and level in each line, on stderr)
    and starts Zenoh's own log: at ``debug`` routed through :mod:`logging`
    (:mod:`agent.core.zenoh_log`), else its warnings only (``RUST_LOG`` wins)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
        self.add_argument(
            "--log-level",
            choices=LOG_LEVELS,
            default="warning",
            help="messages at this level and above on stderr, as 'LEVEL logger: text' "
            "(default warning; info adds e.g. 'ARCOS connected', 'ODrive axes armed'); "
            "debug also shows Zenoh's own log the same way ('DEBUG zenoh.net.runtime: ...'); "
            "at the other levels Zenoh prints only its warnings, on stdout, in its own format",
        )

    def error(self, message: str) -> NoReturn:
        print(f"{self.prog}: {message} (see --help)", file=sys.stderr)
        raise SystemExit(EXIT_BAD_CONFIG)

    def parse_args(self, args: Any = None, namespace: Any = None) -> Any:
        ns = super().parse_args(args, namespace)
        setup_logging(ns.log_level)
        return ns


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("platoon")
    except PackageNotFoundError:  # a source tree that was never installed
        return "unknown (not installed)"


class _StderrHandler(logging.StreamHandler):
    """Writes to whatever ``sys.stderr`` is at each message (a test's capture, a
    redirected stream), never to a stream closed since the handler was made."""

    @property
    def stream(self) -> Any:
        return sys.stderr

    @stream.setter
    def stream(self, _value: Any) -> None:
        pass


def setup_logging(level: str) -> None:
    """Root logger at ``level`` on stderr ("INFO agent.runtime: ..."), and Zenoh's
    Rust log: at ``debug`` at debug, routed through :mod:`logging`; else at warn
    (info maps to warn: Zenoh's info is per-link chatter), written by Zenoh itself
    (silent in a healthy run; platoon-router's refused handshakes show there).
    ``RUST_LOG``, when set, chooses Zenoh's level instead."""

    root = logging.getLogger()
    ours = [h for h in root.handlers if isinstance(h, _StderrHandler)]
    if ours or not root.handlers:  # else the embedding program (or pytest) configured logging
        if not ours:
            handler = _StderrHandler()
            handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
            root.addHandler(handler)
        root.setLevel(getattr(logging, level.upper()))
    try:
        import zenoh
    except ImportError:
        return
    zenoh_level = {"info": "warn", "warning": "warn"}.get(level, level)
    init = getattr(zenoh, "init_log_from_env_or", None)
    if init is not None:
        if level == "debug":
            from agent.core import zenoh_log

            zenoh_log.route()
        try:
            init(zenoh_level)
        except Exception as exc:  # already initialised in this process: keep the first
            logging.getLogger(__name__).debug("zenoh log not re-initialised: %s", exc)


def add_config_args(
    parser: argparse.ArgumentParser,
    *,
    config_help: str = "the robot's YAML file, or a shipped config's name (e.g. amigobot)",
    set_help: str = "override a config field, e.g. robot.id=f2 (repeatable; YAML values)",
    config_required: bool = True,
    with_config: bool = True,
) -> None:
    """``--config FILE`` (unless ``with_config`` is false) and ``--set PATH=VALUE``
    (repeatable, into ``args.overrides``)."""
    if with_config:
        parser.add_argument("--config", required=config_required, help=config_help)
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="PATH=VALUE",
        type=_override,
        help=set_help,
    )


def _override(text: str) -> str:
    key, eq, _ = text.partition("=")
    if not eq or not key.strip() or any(k.strip() == "" for k in key.split(".")):
        shown = repr(text) if len(text) <= 40 else f"{text[:30]!r}..."
        raise argparse.ArgumentTypeError(f"{shown} is not PATH=VALUE (e.g. controller.d_des=1.2)")
    return text


def _number(
    test: Callable[[float], bool], what: str, cast: Callable[[str], float] = float
) -> Callable[[str], float]:
    def parse(text: str) -> float:
        shown = repr(text) if len(text) <= 40 else f"{text[:30]!r}... ({len(text)} characters)"
        try:
            value = cast(text)
            ok = math.isfinite(value) and test(value)
        except (ValueError, OverflowError):
            ok = False
        if not ok:
            raise argparse.ArgumentTypeError(f"{shown} is not {what}")
        return value

    parse.__name__ = what  # argparse names the type in some messages
    return parse


positive_float = _number(lambda v: v > 0, "a finite number > 0")
nonneg_float = _number(lambda v: v >= 0, "a finite number >= 0")
positive_int = _number(lambda v: 0 < v < 2**31, "an integer in [1, 2**31)", int)
seed_int = _number(lambda v: 0 <= v < 2**63, "an integer in [0, 2**63)", int)


def endpoint(text: str) -> str:
    """A Zenoh endpoint ``<proto>/<address>`` (``tcp/127.0.0.1:7447``); ports are checked."""
    m = _ENDPOINT.match(text) if len(text) <= 512 else None
    if m is None:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a Zenoh endpoint <proto>/<address>, e.g. tcp/127.0.0.1:7447"
        )
    if m["proto"] in _PORTED:
        hp = _HOST_PORT.match(m["addr"])
        if hp is None or not 0 <= int(hp["port"]) <= 65535:
            raise argparse.ArgumentTypeError(
                f"{text!r}: {m['proto']}/ needs <host>:<port> with a port in [0, 65535]"
            )
    return text


def add_endpoint_arg(ap: argparse.ArgumentParser, flag: str, help: str) -> None:
    """A repeatable Zenoh endpoint option (``--connect``, ``--listen``), empty by default."""
    ap.add_argument(flag, type=endpoint, action="append", default=[], metavar="ENDPOINT", help=help)
