"""The robot's Zenoh link: q to the predecessor, q from the follower, liveliness, e-stop.

Why this shape: Zenoh callbacks run on Zenoh's own threads, so each callback
only decodes, checks order and latches the newest value under a lock; it never
blocks and never raises (a malformed payload is counted per key and dropped,
see :mod:`agent.link.wire`). The control loop reads the latched values with the
receive time from the injected clock (sim time in simulation, monotonic on
hardware) and decides staleness itself.

Who publishes where (keys in :mod:`agent.core.keys`): a robot publishes its q on
its OWN q key; its predecessor subscribes to that key. So a robot subscribes to
its follower's q key and to its follower's liveliness token. The last robot
has no follower (``follower_id=None``) and uses q = 1 (control-law.md).

Liveliness (Zenoh lease): a robot's token disappears (a DELETE sample at the
subscriber) when its session closes (measured: ~1 ms on loopback), when its
transport drops (TCP reset when the process dies), or, when the peer goes
silent without closing (power loss, cable pulled, frozen process), once the
link lease expires: the peer hears nothing for ``lease_ms``. Keep-alives are
sent ``keep_alive`` times per lease. Each side announces its own lease in the
Zenoh handshake and the OTHER side enforces it (measured: a frozen follower
with lease 1000 ms is seen dead after ~0.95 s by a predecessor configured with
10000 ms, and after ~9.7 s the other way round), so the lease a robot
configures bounds how soon the others notice its silence: give every session
of a fleet the same value. Measured numbers are in docs/link.md.

E-stop for late joiners: a publication reaches only the sessions up at that
moment, so every Link also answers queries on the e-stop key with its latched
per-operator state, asks that question itself before its constructor returns
(at most ``ESTOP_QUERY_TIMEOUT_S``), and asks again when a fleet robot's token
appears that it had not seen (it has just connected, or a partition healed). A
robot that starts alone and connects later is therefore not e-stopped until the
connection is up; being engaged-by-default until some peer answered would keep
a lone robot (bring-up, a one-robot test) stopped for good.

Follower removed: an operator's detach message (``<robot>/detach``) for a dead
follower makes the robot run as the last one (q_in = 1) until the follower's
liveliness token returns (:meth:`Link.follower_removed`).

The session must be closed on every exit path: a callback subscriber left
declared keeps the interpreter alive (measured with eclipse-zenoh 1.10.2:
zenoh-python runs callbacks on non-daemon ``pyo3-closure`` threads, and the
interpreter joins those before ``atexit`` handlers run, so an ``atexit`` close
never gets called). :meth:`Link.close` is idempotent and the Link is a context
manager. As a safety net only, every open Link is also closed by a
``threading._register_atexit`` hook, which runs before that join.
"""

from __future__ import annotations

import contextlib
import ipaddress
import json
import math
import re
import secrets
import sys
import threading
import time
import weakref
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Generic, Literal, TypeVar

import zenoh

from agent.core.keys import DEFAULT_PREFIX, FleetKeys, validate_id, validate_prefix
from agent.link.estop import MAX_OPERATORS, EstopTable
from agent.link.security import SecurityConfig, apply_security
from agent.link.wire import (
    DetachMsg,
    DropCounter,
    EstopMsg,
    Flags,
    PoseMsg,
    QMsg,
    StatusMsg,
    TeleopMsg,
    decode_detach,
    decode_estop,
    decode_pose,
    decode_q,
    decode_teleop,
)
from drivers.base import Clock, monotonic_clock
from drivers.latch import Latch, Stamped

T = TypeVar("T")
M = TypeVar("M", QMsg, EstopMsg, StatusMsg)

_ENDPOINT = re.compile(r"^[a-z][a-z0-9-]*/\S+$")


_OPEN_LINKS: weakref.WeakSet[Link] = weakref.WeakSet()

_STALE_FLAGS = {
    "scan": Flags.SCAN_STALE,
    "pose": Flags.POSE_STALE,
    "motor": Flags.MOTOR_FAULT,
    "odometry": Flags.ODOMETRY_STALE,
}
"""The runtime's stale-input names -> StatusMsg flags."""

ESTOP_QUERY_TIMEOUT_S = 0.5
"""How long a starting Link waits for the fleet's answers to its e-stop query (it
blocks for at most this long, so a robot never runs before it knows the latched
e-stop of the peers it is connected to; an answer comes in ms on a LAN)."""
__all__ = ["ESTOP_QUERY_TIMEOUT_S", "MAX_OPERATORS", "Link", "LinkConfig", "make_zenoh_config"]
MAX_FLEET_ROBOTS = 256

Q_RESEND_COPIES = 3
"""How many times the newest q is re-sent (``Link._schedule_resend``) if no newer
one follows: ``q_resend_ms``, then twice and four times that apart."""
"""Robots whose liveliness the e-stop re-query tracks (a bound against made-up tokens)."""


def _close_open_links() -> None:
    """Interpreter shutdown: close what the program forgot to (see module doc)."""
    for link in list(_OPEN_LINKS):
        with contextlib.suppress(Exception):
            link.close()


_register_before_thread_join = getattr(threading, "_register_atexit", None)
if _register_before_thread_join is not None:  # private but stable since Python 3.9
    _register_before_thread_join(_close_open_links)


@dataclass
class LinkConfig:
    """The robot's Zenoh session settings (the ``link:`` section of its YAML).

    ``lease_ms``: the lease this session announces to its peers: a peer that
    hears nothing from us for this long declares the link dead and drops our
    liveliness token (so a frozen or unplugged robot reads as dead after at
    most about ``lease_ms``, measured 0.93-0.97 s for 1000 ms; a closed or
    killed one within a few ms). Zenoh's default is 10000 ms; 1000 ms suits a
    platoon that must stop soon after losing a neighbour. ``keep_alive``: how
    many keep-alives we send per lease period (Zenoh default 4).
    ``seq_reset_s``: a teleop message whose seq is not newer than the latched
    one (a pose: its stamp) is dropped, unless the latched one is older than
    this (the sender restarted and counts from 0 again). Not for q: a q carries
    its sender's life (``QMsg.boot``), so a restart is recognised without a
    window that a replay could use (``Link._on_q``).
    """

    mode: Literal["peer", "client"] = "peer"
    listen: list[str] = field(default_factory=list)
    connect: list[str] = field(default_factory=list)
    multicast_scouting: bool = False
    gossip_scouting: bool = True
    lease_ms: int = 1000
    keep_alive: int = 4
    prefix: str = DEFAULT_PREFIX
    seq_reset_s: float = 2.0
    reliable_q: bool = False
    """Block instead of dropping q when the link is congested. Off on robots
    (a stale q is worse than a dropped one, and the newest always wins); the
    lockstep simulator turns it on so a run is reproducible."""
    status_hz: float = 2.0
    """How often the agent publishes its ``<robot>/status`` (injected clock;
    0: never), ``Link.publish_tick_status``."""
    odom_hz: float = 10.0
    """How often the agent shares its odometry on ``<robot>/odom`` for observers such
    as ``platoon-ros2`` (agent clock; 0: never), agent/link/robot_data.py."""
    scan_hz: float = 10.0
    """At most this many new range scans a second on ``<robot>/scan`` (0: never)."""
    q_resend_ms: int = 50
    """With DROP (``reliable_q`` off): re-send the newest q this long after it,
    then after twice and four times as long again (50/100/200 ms), until a newer
    one is published (0: never), so the last q of a burst is never the only copy
    and one dropped re-send is not the last chance (``Link._schedule_resend``)."""
    security: SecurityConfig = field(default_factory=SecurityConfig)
    """TLS and user/password towards a secure fleet's router (agent.link.security)."""

    def validate(self) -> None:
        self._check_endpoints()
        self._check_session_numbers()
        self._check_security()

    def _check_endpoints(self) -> None:
        """Mode, endpoint syntax, and that the session can reach someone."""
        if self.mode not in ("peer", "client"):
            raise ValueError("mode: must be peer or client")
        for name in ("listen", "connect"):
            for i, ep in enumerate(getattr(self, name)):
                if not isinstance(ep, str) or not _ENDPOINT.match(ep):
                    raise ValueError(f"{name}[{i}]: {ep!r} is not <proto>/<address>")
        if self.mode == "client" and not self.connect and not self.multicast_scouting:
            raise ValueError("connect: a client needs at least one router endpoint")
        if not (self.listen or self.connect or self.multicast_scouting):
            raise ValueError("listen: a peer without listen, connect or scouting is alone")

    def _check_session_numbers(self) -> None:
        """Lease, keep-alive, key prefix, and the seq, status and resend periods."""
        if not isinstance(self.lease_ms, int) or not 100 <= self.lease_ms <= 600_000:
            raise ValueError("lease_ms: must be an integer in [100, 600000]")
        if not isinstance(self.keep_alive, int) or not 1 <= self.keep_alive <= 100:
            raise ValueError("keep_alive: must be an integer in [1, 100]")
        try:
            validate_prefix(self.prefix)
        except ValueError as exc:
            raise ValueError(f"prefix: {exc}") from None
        if not math.isfinite(self.seq_reset_s) or self.seq_reset_s <= 0:
            raise ValueError("seq_reset_s: must be a positive number")
        if not math.isfinite(self.status_hz) or not 0 <= self.status_hz <= 100:
            raise ValueError("status_hz: must be in [0, 100]")
        for name in ("odom_hz", "scan_hz"):
            v = getattr(self, name)
            if not isinstance(v, int | float) or not math.isfinite(v) or not 0 <= v <= 100:
                raise ValueError(f"{name}: must be in [0, 100]")
        if not isinstance(self.q_resend_ms, int) or not 0 <= self.q_resend_ms <= 10_000:
            raise ValueError("q_resend_ms: must be an integer in [0, 10000]")

    def _check_security(self) -> None:
        """The security section, a client of the router with it, tls/ endpoints with TLS."""
        try:
            self.security.validate()
        except ValueError as exc:
            raise ValueError(f"security.{exc}") from None
        if self.security.enabled and self.mode != "client":
            # measured: peers learn each other's locators by gossip and open direct
            # links, which carry a forged q past the router's access control
            raise ValueError("mode: a robot with link.security must be a client of the router")
        if self.security.tls:
            for name in ("listen", "connect"):
                for i, ep in enumerate(getattr(self, name)):
                    if not ep.startswith("tls/"):
                        raise ValueError(f"{name}[{i}]: {ep!r}: security.root_ca is set, use tls/")


_LOCAL_PROTOCOLS = ("unixsock-stream", "unixpipe", "vsock")


def _is_loopback(endpoint: str) -> bool:
    proto, _, rest = endpoint.partition("/")
    if proto in _LOCAL_PROTOCOLS:
        return True
    addr = rest.split("#", 1)[0].split("?", 1)[0]
    host = addr.rsplit(":", 1)[0] if ":" in addr else addr
    host = host.strip("[]").lower()
    if host == "localhost" or host == "::1":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name: it may resolve anywhere


def open_link_warning(cfg: LinkConfig) -> str | None:
    """One line if this session is reachable beyond loopback without
    ``link.security`` (the open peer mode, docs/safety.md), else None."""
    if cfg.security.enabled:
        return None
    exposed = [ep for ep in (*cfg.listen, *cfg.connect) if not _is_loopback(ep)]
    if cfg.multicast_scouting:
        exposed.append("multicast scouting")
    if not exposed:
        return None
    return (
        f"WARNING: link open without link.security on {', '.join(exposed)}: anyone who "
        "reaches it can forge q (defeat the halt), release e-stops and drive a "
        "tele-operated leader (docs/safety.md, 'The non-secure mode')"
    )


def make_zenoh_config(cfg: LinkConfig) -> zenoh.Config:
    """A zenoh.Config with explicit endpoints and no multicast unless asked.

    A peer whose ``connect`` endpoint is not up yet still opens (after about
    0.5 s, measured) and keeps retrying in the background, so robots and the
    sim bridge may start in any order.
    """
    cfg.validate()
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(cfg.mode))
    c.insert_json5("listen/endpoints", json.dumps(list(cfg.listen)))
    c.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    c.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast_scouting))
    c.insert_json5("scouting/gossip/enabled", json.dumps(cfg.gossip_scouting))
    c.insert_json5("transport/link/tx/lease", json.dumps(cfg.lease_ms))
    c.insert_json5("transport/link/tx/keep_alive", json.dumps(cfg.keep_alive))
    apply_security(c, cfg.security)
    return c


@dataclass(frozen=True)
class Received(Generic[T]):
    """A latched message and when we received it (injected clock)."""

    msg: T
    rx_stamp: float

    @classmethod
    def of(cls, held: Stamped[T] | None) -> Received[T] | None:
        """What a :class:`~drivers.latch.Latch` holds, as the link hands it out."""
        return None if held is None else cls(held.value, held.rx)


RETIRED_LIFE = -math.inf
"""The order stamp of a q from a retired life (a replay): older than any latched q."""


def _lower_q(held: QMsg, late: QMsg) -> QMsg | None:
    """An out-of-order q may lower the latched one, never raise it: the smaller q,
    and a halt is never dropped (``Link._on_q``); None if it asks for nothing less."""
    if late.q < held.q or (late.halt and not held.halt):
        return replace(held, q=min(late.q, held.q), halt=held.halt or late.halt)
    return None


class Link:
    """One robot's link. See the module docstring for the topology.

    ``session``: use this open session (the caller keeps ownership and closes
    it); otherwise a session is opened from ``cfg`` and closed by :meth:`close`.
    """

    def __init__(
        self,
        cfg: LinkConfig,
        fleet: str,
        robot_id: str,
        follower_id: str | None,
        *,
        clock: Clock = monotonic_clock,
        session: zenoh.Session | None = None,
        teleop: bool = False,
        pose_ext: bool = False,
    ) -> None:
        cfg.validate()
        self.cfg = cfg
        self.keys = FleetKeys(fleet, cfg.prefix)
        self.robot_id = validate_id(robot_id, "robot_id")
        self.follower_id = None if follower_id is None else validate_id(follower_id, "follower")
        if self.follower_id == self.robot_id:
            raise ValueError("follower: a robot cannot follow itself")
        self._clock = clock
        self._lock = threading.Lock()
        self._closed = False
        self._entities: list[Any] = []
        self._counters: dict[str, DropCounter] = {}
        self._q: Latch[QMsg] = Latch(clock=clock)
        """Order: seq within the sender's life; a new life resets it (``_on_q``)."""
        self._q_hist: deque[Stamped[QMsg]] = deque(maxlen=16)
        self._q_head: QMsg | None = None
        self._q_lives_retired: deque[int] = deque(maxlen=64)
        self.boot = secrets.randbits(64)
        """This Link's life (QMsg.boot): drawn at random, so a restart never
        reopens the replay window of an earlier life."""
        self._resend: tuple[float, int, bytes, int] | None = None
        """(due, seq, payload, copies already re-sent) of the pending re-send."""
        self._resend_cv = threading.Condition(self._lock)
        self._resender: threading.Thread | None = None
        self.q_resent = 0
        """q messages re-sent (``_schedule_resend``)."""
        self._status_next: float | None = None
        self.status_errors = 0
        self._alive: bool | None = None
        self._alive_stamp: float | None = None
        # A secure fleet: only operators may put on the e-stop key and only the
        # router's register answers queries (its ACL), ordered by arrival; the
        # open peer mesh keeps the per-operator seq order (agent/link/estop.py).
        self.estop_authority = "router" if cfg.security.enabled else "peers"
        self._estop = EstopTable("arrival" if self.estop_authority == "router" else "seq")
        self._estop_synced = False
        self._fleet_alive: set[str] = set()
        self._detach: Received[DetachMsg] | None = None
        self._teleop: Latch[TeleopMsg] = Latch(reset_after=cfg.seq_reset_s, clock=clock)
        """Order: the operator's seq."""
        self._pose: Latch[PoseMsg] = Latch(reset_after=cfg.seq_reset_s, clock=clock)
        """Order: the sender's stamp."""
        self._q_seq = 0
        self._estop_seq = 0
        self._status_seq = 0
        self._owns_session = session is None
        warning = open_link_warning(cfg)
        if warning is not None:
            print(f"platoon link {robot_id}: {warning}", file=sys.stderr, flush=True)
        self.session = session if session is not None else zenoh.open(make_zenoh_config(cfg))
        _OPEN_LINKS.add(self)
        try:
            self._declare(teleop, pose_ext)
        except BaseException:
            self.close()
            raise

    # -- declarations ------------------------------------------------------

    def _declare(self, teleop: bool, pose_ext: bool) -> None:
        s, k = self.session, self.keys
        self._declare_estop_sync()
        self._pub_q = self._keep(
            s.declare_publisher(
                k.q(self.robot_id),
                priority=zenoh.Priority.INTERACTIVE_HIGH,
                congestion_control=(
                    zenoh.CongestionControl.BLOCK
                    if self.cfg.reliable_q
                    else zenoh.CongestionControl.DROP
                ),
                express=True,
            )
        )
        self._pub_estop = self._keep(
            s.declare_publisher(
                k.estop(),
                priority=zenoh.Priority.REAL_TIME,
                congestion_control=zenoh.CongestionControl.BLOCK,
                express=True,
            )
        )
        self._pub_status = self._keep(
            s.declare_publisher(k.status(self.robot_id), priority=zenoh.Priority.DATA_LOW)
        )
        self._keep(s.liveliness().declare_token(k.alive(self.robot_id)))
        self._subscribe(k.estop(), self._on_estop)
        if self.follower_id is not None:
            self._subscribe(k.q(self.follower_id), self._on_q)
            key = k.alive(self.follower_id)
            self._counters[key] = DropCounter(key)
            on_alive = self._guarded(key, self._on_alive)
            self._keep(s.liveliness().declare_subscriber(key, on_alive, history=True))
        if teleop:
            self._subscribe(k.teleop(self.robot_id), self._on_teleop)
        if pose_ext:
            self._subscribe(k.pose_ext(self.robot_id), self._on_pose)
        self._query_estop(blocking=True)

    def _declare_estop_sync(self) -> None:
        """Make the latched e-stop discoverable by robots that start later.

        A publication reaches only the sessions up at that moment, so every Link
        also answers queries on the e-stop key with its latched per-operator
        state (one encoded :class:`EstopMsg` per operator it heard, engaged or
        released), and asks that question itself: once at start (blocking, at
        most :data:`ESTOP_QUERY_TIMEOUT_S`, before the control loop can run) and
        again whenever a fleet robot's liveliness token appears that it had not
        seen alive (our session has just reached it: a late connect, a healed
        partition), so an engage it missed while cut off is latched too.
        Detach messages for our follower are subscribed here as well.
        """
        s, k = self.session, self.keys
        queries, replies = f"{k.estop()} (queries)", f"{k.estop()} (replies)"
        self._counters[queries] = DropCounter(queries)
        self._counters[replies] = DropCounter(replies)
        if self.estop_authority == "peers":
            # a secure fleet's robots do not answer: the router's register does
            # (agent/link/estop_register.py), and its ACL refuses robots' replies
            on_query = self._guarded(queries, self._on_estop_query)
            self._keep(s.declare_queryable(k.estop(), on_query))
        fleet = k.all_alive()
        self._counters[fleet] = DropCounter(fleet)
        on_fleet = self._guarded(fleet, self._on_fleet_alive)
        self._keep(s.liveliness().declare_subscriber(fleet, on_fleet, history=True))
        if self.follower_id is not None:
            self._subscribe(k.detach(self.robot_id), self._on_detach)

    def _keep(self, entity: T) -> T:
        self._entities.append(entity)
        return entity

    def _subscribe(self, key: str, handler) -> None:
        self._counters[key] = DropCounter(key)
        self._keep(self.session.declare_subscriber(key, self._guarded(key, handler)))

    def _guarded(self, key: str, handler):
        """Wrap a handler so nothing escapes into Zenoh's thread; tally the outcome."""
        counter = self._counters[key]

        def callback(sample: zenoh.Sample) -> None:
            try:
                outcome = handler(sample)
            except Exception:
                outcome = "errors"
            counter.count(outcome)

        return callback

    # -- callbacks: decode, order, latch; return the outcome to tally ---------

    def _on_q(self, sample: zenoh.Sample) -> str:
        """Newest (boot, seq) wins; anything else is dropped but may still LOWER
        the latched q.

        Order: the sender draws a random ``boot`` per life (each Link), and counts
        ``seq`` from 1 within it. A q of the latched life is newer only with a
        higher seq (no reset window: a q recorded earlier in this life and
        replayed after any silence is out of order). A q of a life we have not
        seen is a restarted follower: accepted whatever its seq, and the latched
        life is retired; a q of a retired life is a replay (out of order). An
        exact repeat of the latched message (the sender re-sends its newest q,
        ``q_resend_ms``) is tallied as ``repeats`` only.

        Why lowering: a writer that is not our follower (a spoofer on an
        unsecured fleet, a buggy tool) can put one well-formed q with a huge
        seq; taking min(latched, out-of-order) keeps the latched seq and receive
        time (so a silent spoofer's q still ages out) but lets any writer of the
        key ask for less speed, never more: the safe direction, as with the
        e-stop. The same holds for ``halt``: an out-of-order q that carries it
        sets it on the latched q (before, the flag was lost and the halt was
        forwarded only once the latch aged out). On a secured fleet (ACL) only
        the follower can write here.
        """
        msg = decode_q(sample.payload.to_bytes())
        if msg is None or msg.sender != self.follower_id:
            return "malformed"
        now = self._clock()
        with self._lock:
            held = self._q.get()
            order: float = msg.seq
            if held is not None:
                head = self._q_head  # as received (the latch may have been lowered)
                assert head is not None
                if msg == head:
                    return "repeat"
                if msg.boot != head.boot:
                    if msg.boot in self._q_lives_retired:
                        order = RETIRED_LIFE
                    else:  # a restarted follower: its first q wins whatever its seq
                        self._q_lives_retired.append(head.boot)
                        self._q.reset()
            if not self._q.offer(msg, order, now=now, merge=_lower_q):
                lowered = self._q.get()
                if lowered is not held and self._q_hist and self._q_hist[-1] is held:
                    assert lowered is not None
                    self._q_hist[-1] = lowered
                return "out_of_order"
            latched = self._q.get()
            assert latched is not None
            self._q_head = msg
            self._q_hist.append(latched)
        return "accepted"

    def _on_alive(self, sample: zenoh.Sample) -> str:
        now = self._clock()
        alive = sample.kind == zenoh.SampleKind.PUT
        with self._lock:
            self._alive = alive
            self._alive_stamp = now
            if alive:
                self._detach = None  # a removed follower that returns is back in the chain
        return "accepted"

    def _on_estop(self, sample: zenoh.Sample) -> str:
        """Engage is always accepted (it is the safe direction); a release clears
        its operator's engage (peers: only if its seq is newer than that engage's;
        a secure fleet: in arrival order). Net: engaged while any operator holds
        it. See :mod:`agent.link.estop`."""
        msg = decode_estop(sample.payload.to_bytes())
        if msg is None:
            return "malformed"
        with self._lock:
            return self._estop.publication(msg)

    def _on_estop_query(self, query: zenoh.Query) -> str:
        """Answer with every operator's latched state (see ``_declare_estop_sync``)."""
        try:
            with self._lock:
                held = self._estop.answers()
            for msg in held:
                query.reply(self.keys.estop(), msg.encode())
        finally:
            query.drop()  # finalises the query at once: the asker need not wait
        return "accepted"

    def _on_estop_reply(self, reply: zenoh.Reply, asked_at: int | None = None) -> str:
        """Merge one answer, taking ENGAGES only; a release inside an answer is
        counted as ``ignored``.

        Why not releases: on the peer mesh any robot may answer the query (it
        must, for a late joiner to learn an engage), so a release taken from an
        answer would let a compromised or buggy robot release a starting robot
        that an operator holds stopped. Ignoring them errs to the safe side: a
        newcomer may come up engaged on a stale robot's old engage (that robot is
        itself still stopped), and the operator's next release, a publication,
        clears both. In a secure fleet only the router's register answers, and
        an engage learned from it is cleared by the next release that arrives,
        whatever its seq (agent/link/estop.py); ``asked_at`` (the table's
        publication count when the query went out) keeps a late answer from
        undoing a publication that arrived after we asked."""
        sample = reply.ok
        if sample is None:
            return "malformed"  # an error reply
        msg = decode_estop(sample.payload.to_bytes())
        if msg is None:
            return "malformed"
        with self._lock:
            return self._estop.answer(msg, asked_at)

    def _query_estop(self, blocking: bool) -> None:
        """Ask every reachable Link for its latched e-stop (not our own session)."""
        opts: dict[str, Any] = {
            "consolidation": zenoh.ConsolidationMode.NONE,  # all answers share one key
            "timeout": ESTOP_QUERY_TIMEOUT_S,
            "allowed_destination": zenoh.Locality.REMOTE,
        }
        with self._lock:
            asked_at = self._estop.arrivals
        on_reply = self._guarded(
            f"{self.keys.estop()} (replies)", lambda r: self._on_estop_reply(r, asked_at)
        )
        if blocking:
            for reply in self.session.get(self.keys.estop(), **opts):
                on_reply(reply)
            with self._lock:
                self._estop_synced = True
        else:
            self.session.get(self.keys.estop(), on_reply, **opts)

    def _on_fleet_alive(self, sample: zenoh.Sample) -> str:
        """A fleet robot's token appeared: re-ask for the e-stop if it is new to us."""
        robot = str(sample.key_expr).split("/")[-2]
        with self._lock:
            if sample.kind != zenoh.SampleKind.PUT:
                self._fleet_alive.discard(robot)
                return "accepted"
            new = robot != self.robot_id and robot not in self._fleet_alive
            if new and len(self._fleet_alive) >= MAX_FLEET_ROBOTS:
                return "out_of_order"
            if new:
                self._fleet_alive.add(robot)
            ask = new and self._estop_synced and not self._closed
        if ask:
            self._query_estop(blocking=False)
        return "accepted"

    def _on_detach(self, sample: zenoh.Sample) -> str:
        """An operator removes our follower. Only a dead (or never seen) follower
        can be removed: a live one stays in the chain (counted out_of_order)."""
        msg = decode_detach(sample.payload.to_bytes())
        if msg is None or msg.follower != self.follower_id:
            return "malformed"
        now = self._clock()
        with self._lock:
            if self._alive is True:
                return "out_of_order"
            self._detach = Received(msg, now)
        return "accepted"

    def _on_teleop(self, sample: zenoh.Sample) -> str:
        msg = decode_teleop(sample.payload.to_bytes())
        if msg is None:
            return "malformed"
        if not self._teleop.offer(msg, msg.seq, now=self._clock()):
            return "out_of_order"
        return "accepted"

    def _on_pose(self, sample: zenoh.Sample) -> str:
        msg = decode_pose(sample.payload.to_bytes())
        if msg is None:
            return "malformed"
        if not self._pose.offer(msg, msg.stamp, now=self._clock()):
            return "out_of_order"
        return "accepted"

    # -- the control loop's side ------------------------------------------

    def q_as_of(self, stamp: float, tol: float = 1e-9) -> Received[QMsg] | None:
        """The newest q the follower sent at or before ``stamp`` (sender's clock),
        from the last 16 received; None if none that old is known. The lockstep
        simulator uses it to take exactly the previous step's q even when the
        follower has already sent the next one."""
        with self._lock:
            for rx in reversed(self._q_hist):
                if rx.value.stamp <= stamp + tol:
                    return Received.of(rx)
        return None

    def latest_q(self) -> Received[QMsg] | None:
        """The newest q from the follower, or None (none yet / no follower)."""
        return Received.of(self._q.get())

    def follower_alive(self) -> bool | None:
        """True/False from the follower's liveliness token; None: nothing heard yet."""
        with self._lock:
            return self._alive

    def follower_alive_since(self) -> float | None:
        """When (injected clock) the follower's liveliness last changed."""
        with self._lock:
            return self._alive_stamp

    def q_has_subscriber(self) -> bool:
        """Whether Zenoh knows a subscriber for our q (our predecessor is listening).
        Right after connecting this lags: a put before it is True is not delivered."""
        try:
            status: Any = self._pub_q.matching_status  # the stub says bool; it is not
            return bool(status.matching)
        except zenoh.ZError:
            return False

    def follower_removed(self) -> bool:
        """Whether an operator removed our (dead) follower from the fleet: the robot
        then runs as the last one (q_in = 1) until the follower's token returns."""
        with self._lock:
            return self._detach is not None and self._alive is not True

    def follower_removed_by(self) -> Received[DetachMsg] | None:
        """The operator's detach message behind :meth:`follower_removed`, if any."""
        with self._lock:
            return self._detach if self._alive is not True else None

    def estop_engaged(self) -> bool:
        with self._lock:
            return self._estop.engaged()

    def estop_holders(self) -> list[str]:
        """Operators whose engage is latched (for status / the operator's screen)."""
        with self._lock:
            return self._estop.holders()

    def latest_teleop(self) -> Received[TeleopMsg] | None:
        return Received.of(self._teleop.get())

    def latest_pose_ext(self) -> Received[PoseMsg] | None:
        return Received.of(self._pose.get())

    def publish_q(self, q: float, stamp: float | None = None, halt: bool = False) -> QMsg | None:
        """Send q to the predecessor (``halt``: a fault behind us, q must be 0).
        Raises ValueError for q outside [0, 1] or non-finite (we never publish
        what receivers would drop); None after close."""
        with self._lock:
            if self._closed:
                return None
            self._q_seq += 1
            msg = QMsg(
                self.robot_id, self._q_seq, self._now(stamp), float(q), bool(halt), self.boot
            )
        sent = self._put(self._pub_q, msg)
        self._schedule_resend(msg)
        return sent

    def _schedule_resend(self, msg: QMsg) -> None:
        """Re-send ``msg`` ``Q_RESEND_COPIES`` times, ``q_resend_ms`` after it and
        then at doubling intervals (50/100/200 ms), until a newer q is published.
        Why: q goes with DROP congestion control (a stale q is worse than a lost
        one), and under load the last message of a burst may be the one dropped,
        and under the same starvation so may a single copy of it; a robot ticking
        at its rate sends a newer q on the next tick anyway, but a sender that
        pauses or stops would leave that loss standing. The receiver tallies each
        copy as a repeat (``_on_q``)."""
        if self.cfg.reliable_q or self.cfg.q_resend_ms <= 0:
            return  # BLOCK does not drop
        payload = msg.encode()
        with self._resend_cv:
            if self._closed:
                return
            due = time.monotonic() + self.cfg.q_resend_ms / 1000.0
            self._resend = (due, msg.seq, payload, 0)
            if self._resender is None:
                self._resender = threading.Thread(
                    target=self._resend_loop, name=f"q-resend-{self.robot_id}", daemon=True
                )
                self._resender.start()
            self._resend_cv.notify()

    def _resend_loop(self) -> None:
        """The re-send thread (daemon; ends at close). It puts while holding the
        lock and only if no newer seq was allocated, so a copy never follows a
        newer q (publish_q allocates its seq under the lock before it puts)."""
        with self._resend_cv:
            while not self._closed:
                if self._resend is None:
                    self._resend_cv.wait()
                    continue
                due, seq, payload, sent = self._resend
                wait = due - time.monotonic()
                if wait > 0:
                    self._resend_cv.wait(wait)
                    continue
                self._resend = None
                if seq != self._q_seq:
                    continue  # a newer q was published: it has its own schedule
                with contextlib.suppress(Exception):  # close() may race us: a no-op
                    self._pub_q.put(payload)
                    self.q_resent += 1
                if sent + 1 < Q_RESEND_COPIES:
                    gap = self.cfg.q_resend_ms / 1000.0 * 2 ** (sent + 1)
                    self._resend = (time.monotonic() + gap, seq, payload, sent + 1)

    def publish_estop(self, engaged: bool, operator: str | None = None) -> EstopMsg | None:
        """Engage or release the fleet e-stop as ``operator`` (default: this robot).
        Our own subscriber latches it too."""
        with self._lock:
            if self._closed:
                return None
            self._estop_seq += 1
            who = operator or self.robot_id
            msg = EstopMsg(bool(engaged), self._estop_seq, self._now(None), who)
        return self._put(self._pub_estop, msg)

    def publish_status(
        self,
        mode: str,
        q_in: float,
        q_out: float,
        d: float | None,
        beta: float | None,
        u: float,
        omega: float,
        flags: int = 0,
        stamp: float | None = None,
    ) -> StatusMsg | None:
        """Publish telemetry. ``d``/``beta`` None (no detection) travel as 0 with
        DETECTION_STALE set. Raises ValueError on out-of-range fields."""
        if d is None or beta is None:
            d, beta, flags = 0.0, 0.0, flags | Flags.DETECTION_STALE
        with self._lock:
            if self._closed:
                return None
            self._status_seq += 1
            msg = StatusMsg(
                self.robot_id,
                self._status_seq,
                self._now(stamp),
                mode,
                float(q_in),
                float(q_out),
                float(d),
                float(beta),
                float(u),
                float(omega),
                int(flags),
            )
        return self._put(self._pub_status, msg)

    def publish_tick_status(
        self,
        now: float,
        mode: str,
        q_in: float,
        diag: dict[str, float],
        stale: Sequence[str] = (),
        q_stale: bool = False,
    ) -> StatusMsg | None:
        """The agent's status, at most ``status_hz`` per second of the injected
        clock, from one tick's diagnostics (``u``, ``w``, ``q_out``, ``d``,
        ``beta``; a NaN ``d``/``beta`` is no detection) and its stale inputs
        (``motor``, ``scan``, ``pose``, ``odometry``). Never raises: a value
        outside the message's range is counted (``status_errors``) and skipped,
        so telemetry can never stop the control loop."""
        if self.cfg.status_hz <= 0:
            return None
        with self._lock:
            if self._status_next is not None and now < self._status_next:
                return None
            self._status_next = now + 1.0 / self.cfg.status_hz
        flags = 0
        for name in stale:
            flags |= _STALE_FLAGS.get(name, 0)
        if q_stale:
            flags |= Flags.Q_IN_STALE
        if self.estop_engaged():
            flags |= Flags.ESTOP
        if self.follower_id is not None and self.follower_alive() is False:
            flags |= Flags.FOLLOWER_DEAD
        d, beta = diag.get("d", math.nan), diag.get("beta", math.nan)
        seen = math.isfinite(d) and math.isfinite(beta)
        try:
            return self.publish_status(
                mode,
                min(1.0, max(0.0, float(q_in))),
                min(1.0, max(0.0, float(diag.get("q_out", 1.0)))),
                float(d) if seen else None,
                float(beta) if seen else None,
                float(diag.get("u", 0.0)),
                float(diag.get("w", 0.0)),
                int(flags),
                stamp=now,
            )
        except (ValueError, zenoh.ZError):
            self.status_errors += 1
            return None

    def _put(self, publisher: zenoh.Publisher, msg: M) -> M | None:
        payload = msg.encode()
        try:
            publisher.put(payload)
        except zenoh.ZError:
            if self._closed:
                return None  # close() raced us: publishing after close is a no-op
            raise
        return msg

    def _now(self, stamp: float | None) -> float:
        return self._clock() if stamp is None else float(stamp)

    def counters(self) -> dict[str, dict[str, int]]:
        """Per subscribed key: received / accepted / malformed / out_of_order / errors."""
        return {key: c.snapshot() for key, c in self._counters.items()}

    # -- shutdown --------------------------------------------------------------

    def close(self) -> None:
        """Undeclare everything and close the session if we opened it. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._resend_cv.notify_all()
            entities, self._entities = self._entities, []
        _OPEN_LINKS.discard(self)
        for entity in reversed(entities):
            # closing must go on whatever fails: the session close undeclares too
            with contextlib.suppress(Exception):
                entity.undeclare()
        if self._owns_session:
            with contextlib.suppress(Exception):
                self.session.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> Link:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()
