"""What an id (fleet, robot, operator, key prefix chunk) may be: the one rule.

An id ends up in a Zenoh key expression (one chunk: ``platoon/<fleet>/<robot>/q``),
in file names (``OUT/configs/<robot>.yaml``, ``stats/<robot>.json``, the fleet's
certificates) and in a certificate's common name. So it is:

* 1 to 64 characters (64 is the longest X.509 common name, ``ub-common-name``,
  and the wire messages' string fields);
* ASCII letters, digits and ``_ . @ : -`` only: no ``/`` (a key chunk
  separator and a path separator), no ``* $ # ?`` (Zenoh wildcards, DSL and
  selectors), no ``+ =`` (they split an OpenSSL ``-subj`` into several
  attributes: ``deploy/make-fleet-certs.sh`` checks the same rule), no
  whitespace, no control or non-ASCII characters;
* not starting with ``.`` or ``-`` (no hidden or ``..`` file names, no names a
  command line would take for an option).

It lives in ``drivers/`` because the sim drivers' keys need it and drivers
import nothing of ours; ``agent.core.keys`` re-exports it.
"""

from __future__ import annotations

import re

MAX_ID_LEN = 64
ID_CHARS = "A-Za-z0-9_.@:-"
_ID = re.compile(rf"[{ID_CHARS}]+")
ID_RULE = f"1 to {MAX_ID_LEN} ASCII letters, digits or _ . @ : -, not starting with . or -"


def id_problem(value: object) -> str:
    """Why ``value`` is not a valid id, or ``""`` if it is one."""
    if not isinstance(value, str) or not value:
        return f"must be a non-empty string ({ID_RULE})"
    if len(value) > MAX_ID_LEN:
        return f"{len(value)} characters, at most {MAX_ID_LEN} ({ID_RULE})"
    if not _ID.fullmatch(value):
        bad = sorted({c for c in value if not _ID.fullmatch(c)})
        shown = " ".join(repr(c) for c in bad[:5])
        return f"must not contain {shown} ({ID_RULE})"
    if value[0] in ".-":
        return f"must not start with {value[0]!r} ({ID_RULE})"
    return ""


def validate_id(value: object, what: str = "id") -> str:
    """Return ``value`` if it is a valid id, else raise ``ValueError("<what>: <reason>")``."""
    problem = id_problem(value)
    if problem:
        raise ValueError(f"{what}: {problem}")
    assert isinstance(value, str)
    return value
