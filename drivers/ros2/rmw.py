"""ROS 2 over Zenoh without ROS: the two key conventions, rmw_zenoh's attachment and
liveliness tokens, and the type hashes of the messages platoon-ros2 speaks.

rmw_zenoh (``ros2/rmw_zenoh``, docs/design.md; rmw_zenoh_cpp >= 0.6 as in Jazzy/Kilted/Rolling):

- data key ``<domain>/<topic without the leading slash>/<DDS type>/<type hash>``, e.g.
  ``0/chatter/std_msgs::msg::dds_::String_/RIHS01_df668c74...``;
- every sample carries an attachment (a subscriber drops a sample without it), written
  with Zenoh's serialisation: ``i64 sequence number`` (per publisher, from 1),
  ``i64 source timestamp`` (ns since the epoch), the publisher's 16-byte GID as a
  sequence (LEB128 length 16, then the bytes): 33 bytes;
- liveliness tokens make the graph: ``@ros2_lv/<domain>/<zid>/<nid>/<id>/<NN|MP|MS>/
  <enclave>/<namespace>/<node>[/<topic>/<type>/<hash>/<qos>]`` with ``/`` in names
  written ``%`` (an empty namespace is ``%``).

zenoh-bridge-ros2dds: data key ``<namespace>/<topic>`` (no leading slash), plain CDR,
no attachment; the bridge itself announces the DDS side.

GID: rmw_zenoh hashes the entity's liveliness key with XXH3-128; we use BLAKE2b-128 of
the same key (no xxhash dependency). A GID only has to be unique and stable per
publisher; no subscriber recomputes it.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass
from typing import Literal

Convention = Literal["rmw_zenoh", "bridge"]
CONVENTIONS: tuple[str, ...] = ("rmw_zenoh", "bridge")

# RIHS01 type hashes (ROS 2 Jazzy message definitions). Golden-tested against
# rosbags' ``hash_rihs01`` (tests/unit/test_ros2_rmw.py); std_msgs/String is the
# example in rmw_zenoh's design document.
TYPE_HASHES: dict[str, str] = {
    "std_msgs/msg/String": (
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
    ),
    "std_msgs/msg/Float64": (
        "RIHS01_705ba9c3d1a09df43737eb67095534de36fd426c0587779bda2bc51fe790182a"
    ),
    "std_msgs/msg/Bool": (
        "RIHS01_feb91e995ff9ebd09c0cb3d2aed18b11077585839fb5db80193b62d74528f6c9"
    ),
    "sensor_msgs/msg/LaserScan": (
        "RIHS01_64c191398013af96509d518dac71d5164f9382553fce5c1f8cca5be7924bd828"
    ),
    "nav_msgs/msg/Odometry": (
        "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"
    ),
    "tf2_msgs/msg/TFMessage": (
        "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"
    ),
    "geometry_msgs/msg/PointStamped": (
        "RIHS01_4c0296af86e01e562e9e0405d138a01537247580076c58ea38d7923ac1045897"
    ),
    "geometry_msgs/msg/Twist": (
        "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"
    ),
    "sensor_msgs/msg/Image": (
        "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47"
    ),
    "sensor_msgs/msg/CompressedImage": (
        "RIHS01_15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a"
    ),
    "diagnostic_msgs/msg/DiagnosticArray": (
        "RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e"
    ),
}

LIVELINESS_ADMIN = "@ros2_lv"
DEFAULT_QOS = "::,10:,:,:,,"
"""rmw_zenoh's QoS chunk for reliable, volatile, keep-last 10 (default fields empty)."""

_ROS_NAME_CHUNK = re.compile(r"[A-Za-z][A-Za-z0-9_]*\Z")


def dds_type(ros_type: str) -> str:
    """``geometry_msgs/msg/Twist`` -> ``geometry_msgs::msg::dds_::Twist_``."""
    pkg, kind, name = ros_type.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def ros_name_problem(chunk: str) -> str | None:
    """Why ``chunk`` cannot be one token of a ROS 2 topic or node name (None: it can).

    ROS 2 names are ``[A-Za-z][A-Za-z0-9_]*`` per token; platoon ids also allow
    ``. @ : -`` and a leading digit, which ROS 2 refuses.
    """
    if _ROS_NAME_CHUNK.match(chunk) and "__" not in chunk:
        return None
    return (
        f"{chunk!r} is not a ROS 2 name token (a letter, then letters, digits or "
        "single underscores)"
    )


def data_key(convention: Convention, topic: str, ros_type: str, domain: int = 0) -> str:
    """The Zenoh key of ``topic`` (``/fleet/r1/scan``) in ``convention``."""
    name = topic.strip("/")
    if convention == "bridge":
        return name
    return f"{domain}/{name}/{dds_type(ros_type)}/{TYPE_HASHES[ros_type]}"


def data_key_any_hash(topic: str, ros_type: str, domain: int = 0) -> str:
    """An rmw_zenoh subscription key that also matches Humble's ``TypeHashNotSupported``."""
    return f"{domain}/{topic.strip('/')}/{dds_type(ros_type)}/*"


def mangle(name: str) -> str:
    """rmw_zenoh's name mangling: ``/`` -> ``%`` (so ``/`` alone is ``%``)."""
    return name.replace("/", "%")


def encode_attachment(seq: int, stamp_ns: int, gid: bytes) -> bytes:
    """rmw_zenoh's attachment: i64 seq, i64 source time (ns), 16-byte GID as a sequence."""
    if len(gid) != 16:
        raise ValueError("gid: must be 16 bytes")
    return (
        seq.to_bytes(8, "little", signed=True)
        + stamp_ns.to_bytes(8, "little", signed=True)
        + b"\x10"
        + bytes(gid)
    )


@dataclass(frozen=True)
class Attachment:
    seq: int
    stamp_ns: int
    gid: bytes


def decode_attachment(raw: bytes | None) -> Attachment | None:
    """The attachment of an rmw_zenoh sample, or None (absent or not exactly 33 bytes)."""
    if raw is None:
        return None
    b = bytes(raw)
    if len(b) != 33 or b[16] != 16:
        return None
    return Attachment(
        int.from_bytes(b[0:8], "little", signed=True),
        int.from_bytes(b[8:16], "little", signed=True),
        b[17:33],
    )


def gid_of(liveliness_key: str) -> bytes:
    return hashlib.blake2b(liveliness_key.encode(), digest_size=16).digest()


@dataclass(frozen=True)
class NodeName:
    domain: int
    zid: str
    nid: int
    name: str
    namespace: str = "/"
    enclave: str = "/"

    def _prefix(self, entity_id: int, kind: str) -> str:
        return (
            f"{LIVELINESS_ADMIN}/{self.domain}/{self.zid}/{self.nid}/{entity_id}/{kind}/"
            f"{mangle(self.enclave)}/{mangle(self.namespace)}/{mangle(self.name)}"
        )

    def node_token(self) -> str:
        """The node's ``NN`` token (its entity id is its node id)."""
        return self._prefix(self.nid, "NN")

    def endpoint_token(
        self, entity_id: int, kind: Literal["MP", "MS"], topic: str, ros_type: str
    ) -> str:
        """A publisher's (``MP``) or subscription's (``MS``) token."""
        return (
            f"{self._prefix(entity_id, kind)}/{mangle(topic)}/{dds_type(ros_type)}/"
            f"{TYPE_HASHES[ros_type]}/{DEFAULT_QOS}"
        )
