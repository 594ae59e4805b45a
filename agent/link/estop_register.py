"""The e-stop register of a secure fleet, hosted by ``platoon-router``.

Why in the router: a publication reaches only the sessions up at that moment, so
a robot that starts (or reconnects) later must ask someone for the latched
e-stop. On the open peer mesh every robot answers; in a secure fleet that let an
authenticated but compromised robot answer with a forged engage (seq 2**64-1 in
the operator's name) that no release could out-number, and which healthy robots
then repeated to every later robot. So in a secure fleet the router's access
control lets only operator sessions put on the e-stop key and lets no client
declare a queryable or reply on it; the only answer a robot can get comes from
this register, the router's own session (the router is the fleet's trust anchor
already: it checks every certificate and password and enforces every rule).

The register subscribes to each fleet's e-stop key (it hears only what the ACL
let in: operators' puts), latches per operator in ARRIVAL order
(:class:`agent.link.estop.EstopTable`, ``"arrival"``: no sender's seq or clock
decides anything) and answers queries with the engages it holds. With
``state_file`` it keeps that table across router restarts (written atomically on
every change), so a robot that starts after a router restart still comes up
stopped.
"""

from __future__ import annotations

import contextlib
import json
import os
import threading
from collections.abc import Sequence

import zenoh

from agent.link.estop import EstopTable
from agent.link.wire import DropCounter, EstopMsg, decode_estop


class EstopRegister:
    """Latched e-stop per fleet key on ``session`` (see the module doc)."""

    def __init__(
        self, session: zenoh.Session, keys: Sequence[str], state_file: str | None = None
    ) -> None:
        self._lock = threading.Lock()
        self._state_file = state_file
        self.tables: dict[str, EstopTable] = {key: EstopTable("arrival") for key in keys}
        self.counters: dict[str, DropCounter] = {key: DropCounter(key) for key in keys}
        self._load()
        self._entities: list = []
        for key in keys:
            self._entities.append(session.declare_subscriber(key, self._on_put(key)))
            self._entities.append(session.declare_queryable(key, self._on_query(key)))

    def _on_put(self, key: str):
        def callback(sample: zenoh.Sample) -> None:
            try:
                msg = decode_estop(sample.payload.to_bytes())
                if msg is None:
                    outcome = "malformed"
                else:
                    with self._lock:
                        outcome = self.tables[key].publication(msg)
                        self._save()
            except Exception:
                outcome = "errors"
            self.counters[key].count(outcome)  # type: ignore[arg-type]

        return callback

    def _on_query(self, key: str):
        def callback(query: zenoh.Query) -> None:
            try:
                with self._lock:
                    held = self.tables[key].answers(engaged_only=True)
                for msg in held:
                    query.reply(key, msg.encode())
            except Exception:
                self.counters[key].count("errors")
            finally:
                query.drop()

        return callback

    def holders(self, key: str) -> list[str]:
        with self._lock:
            return self.tables[key].holders()

    def _load(self) -> None:
        if not self._state_file or not os.path.exists(self._state_file):
            return
        with open(self._state_file, encoding="utf-8") as f:
            data = json.load(f)
        for key, ops in data.items():
            table = self.tables.get(key)
            if table is None:
                continue
            for name, (seq, stamp) in ops.items():
                table.publication(EstopMsg(True, int(seq), float(stamp), name))

    def _save(self) -> None:
        """Lock held. Engages only, written to a temporary file then renamed."""
        if not self._state_file:
            return
        data = {
            key: {m.operator: [m.seq, m.stamp] for m in t.answers(engaged_only=True)}
            for key, t in self.tables.items()
        }
        tmp = f"{self._state_file}.tmp"
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump(data, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self._state_file)

    def close(self) -> None:
        for entity in reversed(self._entities):
            with contextlib.suppress(Exception):
                entity.undeclare()
        self._entities = []
