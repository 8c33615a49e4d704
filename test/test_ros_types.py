"""dipr_ros.io.ros_types: type names and the message definitions a bag brings (parsed as data)."""

from __future__ import annotations

import pytest

from dipr_ros.io import bag as bagio
from dipr_ros.io.ros_types import split_type_name


@pytest.mark.parametrize(
    "name, parts",
    [
        ("sensor_msgs/msg/PointCloud2", ("sensor_msgs", "msg", "PointCloud2")),
        ("std_srvs/srv/Trigger_Event", ("std_srvs", "srv", "Trigger_Event")),
        ("my_pkg/action/Fibonacci_FeedbackMessage", ("my_pkg", "action", "Fibonacci_FeedbackMessage")),
    ],
)
def test_type_names(name, parts):
    assert split_type_name(name) == parts


@pytest.mark.parametrize(
    "name",
    [
        "os/path/join",
        "PointCloud2",
        "pkg/msg/",
        "pkg/msg/A B",
        "../msg/X",
        "pkg/msg/X\nimport os",
        "pkg/msg/_X",
        "a/msg/b/c",
        None,
    ],
)
def test_other_names_are_refused(name):
    with pytest.raises(
        bagio.BagError,
        match="is not a ROS 2 type name: expected "
        r"'package/msg\|srv\|action/Name' of letters, "
        "digits and '_'",
    ):
        split_type_name(name)


def test_only_message_kinds_asked_for():
    with pytest.raises(bagio.BagError, match="expected 'package/msg/Name'"):
        split_type_name("std_srvs/srv/Trigger", kinds=("msg",))


def test_definitions_under_other_names_are_not_registered(tmp_path):
    """A bag's definition is used for a ROS 2 type name only; others are reported, not parsed."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    with Writer(tmp_path / "b", version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        for topic, typ in (("/good", "my_hostile_test_msgs/msg/Count"), ("/bad", "os/path/join")):
            c = w.add_connection(topic, typ, msgdef="int32 x", rihs01="RIHS01_" + "0" * 64)
            w.write(c, 10, b"\x00\x01\x00\x00\x05\x00\x00\x00")
    with bagio.BagReader(tmp_path / "b") as r:
        assert r.problems == [
            "topic /bad: message type 'os/path/join' is not a ROS 2 type name: "
            "expected 'package/msg|srv|action/Name' of letters, digits and '_'; "
            "its definition in the bag is not used"
        ]
        good, bad = sorted(r.messages(), key=lambda m: m.topic != "/good")
        assert r.deserialize(good).x == 5
        with pytest.raises(bagio.BagError, match="unknown message type os/path/join"):
            r.deserialize(bad)
    assert "os/path/join" not in bagio.typestore().fielddefs
