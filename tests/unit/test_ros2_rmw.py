"""Golden: rmw_zenoh's type hashes, key expressions, attachment and liveliness tokens."""

from __future__ import annotations

import pytest
import zenoh.ext as zext

from drivers.ros2 import rmw

rosbags = pytest.importorskip("rosbags.typesys")

# rmw_zenoh docs/design.md: the std_msgs/msg/String data key and publisher token
DESIGN_STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
DESIGN_TALKER_TOKEN = (
    "@ros2_lv/0/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/"
    f"std_msgs::msg::dds_::String_/{DESIGN_STRING_HASH}/::,7:,:,:,,"
)


def test_type_hashes_match_rosbags_and_the_design_document() -> None:
    ts = rosbags.get_typestore(rosbags.Stores.ROS2_JAZZY)
    for name, h in rmw.TYPE_HASHES.items():
        assert ts.hash_rihs01(name) == h, name
    assert rmw.TYPE_HASHES["std_msgs/msg/String"] == DESIGN_STRING_HASH


def test_data_keys_of_both_conventions() -> None:
    assert (
        rmw.data_key("rmw_zenoh", "/chatter", "std_msgs/msg/String")
        == f"0/chatter/std_msgs::msg::dds_::String_/{DESIGN_STRING_HASH}"
    )
    assert rmw.data_key("rmw_zenoh", "/sim/f1/scan", "sensor_msgs/msg/LaserScan", 7).startswith(
        "7/sim/f1/scan/sensor_msgs::msg::dds_::LaserScan_/RIHS01_64c19139"
    )
    assert rmw.data_key("bridge", "/sim/f1/scan", "sensor_msgs/msg/LaserScan") == "sim/f1/scan"
    assert (
        rmw.data_key_any_hash("/sim/leader/cmd_vel", "geometry_msgs/msg/Twist")
        == "0/sim/leader/cmd_vel/geometry_msgs::msg::dds_::Twist_/*"
    )


def test_attachment_is_zenoh_serialisation_of_seq_stamp_and_gid() -> None:
    gid = bytes(range(0xE0, 0xF0))
    ours = rmw.encode_attachment(42, 1_765_000_000_123_456_789, gid)
    theirs = zext.z_serialize(
        (zext.Int64(42), zext.Int64(1_765_000_000_123_456_789), gid)
    ).to_bytes()
    assert ours == theirs and len(ours) == 33 and ours[16] == 16
    a = rmw.decode_attachment(ours)
    assert a == rmw.Attachment(42, 1_765_000_000_123_456_789, gid)
    assert rmw.decode_attachment(None) is None
    assert rmw.decode_attachment(ours[:-1]) is None
    with pytest.raises(ValueError):
        rmw.encode_attachment(1, 1, b"\x00" * 15)


def test_liveliness_tokens_have_rmw_zenohs_layout() -> None:
    talker = rmw.NodeName(0, "8b20917502ee955ac4476e0266340d5c", 0, "talker")
    assert talker.node_token() == "@ros2_lv/0/8b20917502ee955ac4476e0266340d5c/0/0/NN/%/%/talker"
    tok = talker.endpoint_token(10, "MP", "/chatter", "std_msgs/msg/String")
    # everything but the QoS chunk is the design document's token (its talker has depth 7)
    assert tok.rsplit("/", 1)[0] == DESIGN_TALKER_TOKEN.rsplit("/", 1)[0]
    assert tok.endswith("/::,10:,:,:,,")
    assert len(rmw.gid_of(tok)) == 16 and rmw.gid_of(tok) != rmw.gid_of(talker.node_token())


@pytest.mark.parametrize("bad", ["f-1", "1st", "a.b", "x@y", "a__b", "_a"])
def test_ids_that_are_not_ros_names_are_refused(bad: str) -> None:
    assert rmw.ros_name_problem(bad) is not None
    assert rmw.ros_name_problem("leader") is None and rmw.ros_name_problem("f_1") is None
