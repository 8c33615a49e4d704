"""rviz/dipr_ros.rviz names only topics register_node publishes (read from the node's source: its
create_publisher calls), shows what the node publishes in consecutive mode, and has the node's
odom frame as its fixed frame. test_register_node_clouds.py checks the same topics on a running
node."""

from __future__ import annotations

import ast
import importlib

import yaml

from dipr_ros.app import settings

from data_paths import REPO

RVIZ = REPO / "rviz" / "dipr_ros.rviz"
NODE = REPO / "dipr_ros" / "ros" / "register_node.py"


def _walk(node):
    if isinstance(node, dict):
        yield node
        for v in node.values():
            yield from _walk(v)
    elif isinstance(node, list):
        for v in node:
            yield from _walk(v)


def rviz_topics(path=RVIZ) -> dict:
    """Display (or tool) name -> its topic (`Topic: {Value: ...}` or `Topic: name`)."""
    doc = yaml.safe_load(path.read_text())
    out = {}
    for d in _walk(doc):
        if "Topic" in d:
            topic = d["Topic"]
            out[d.get("Name", d.get("Class"))] = topic["Value"] if isinstance(topic, dict) else topic
    return out


def _imported_modules(tree: ast.Module) -> dict:
    """Local name -> module of the node's relative `from .. import x` imports."""
    parts = ["dipr_ros", "ros"]
    names = {}
    for n in ast.walk(tree):
        if isinstance(n, ast.ImportFrom) and n.level:
            base = parts[: len(parts) - n.level + 1] + ([n.module] if n.module else [])
            for a in n.names:
                names[a.asname or a.name] = ".".join(base + [a.name])
    return names


def published_topics() -> set:
    """The topic of every create_publisher call of the node: a literal, or `module.NAME`."""
    tree = ast.parse(NODE.read_text())
    modules = _imported_modules(tree)
    topics = set()
    calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute)]
    for n in calls:
        if n.func.attr == "create_publisher":
            arg = n.args[1]
            if isinstance(arg, ast.Constant):
                topics.add(arg.value)
            else:
                assert isinstance(arg, ast.Attribute) and isinstance(arg.value, ast.Name), ast.dump(arg)
                topics.add(getattr(importlib.import_module(modules[arg.value.id]), arg.attr))
    return topics


def test_the_node_source_gives_its_topics():
    from dipr_ros.app.clouds import MAP_TOPIC, SCAN_TOPIC

    assert published_topics() == {"pose", "odometry", "path", "/diagnostics", "/tf", SCAN_TOPIC, MAP_TOPIC}


def test_every_rviz_topic_is_one_the_node_publishes():
    published = {t if t.startswith("/") else "/" + t for t in published_topics()}  # root namespace
    topics = rviz_topics()
    assert topics and set(topics.values()) <= published, set(topics.values()) - published


def test_rviz_shows_the_clouds_path_odometry_and_tf_in_the_odom_frame():
    from dipr_ros.app.clouds import MAP_TOPIC, SCAN_TOPIC

    doc = yaml.safe_load(RVIZ.read_text())
    manager = doc["Visualization Manager"]
    assert manager["Global Options"]["Fixed Frame"] == settings.DEFAULTS["odom_frame"]
    classes = {d["Class"] for d in manager["Displays"]}
    assert "rviz_default_plugins/TF" in classes
    assert sorted(rviz_topics().values()) == sorted(["/" + SCAN_TOPIC, "/" + MAP_TOPIC, "/path", "/odometry"])
    by_topic = {d["Topic"]["Value"]: d for d in manager["Displays"] if "Topic" in d}
    # the map is published transient local: the display asks for it (a volatile one gets it too,
    # but misses the last map when RViz2 starts after it went out)
    assert by_topic["/" + MAP_TOPIC]["Topic"]["Durability Policy"] == "Transient Local"
    assert by_topic["/" + SCAN_TOPIC]["Class"] == "rviz_default_plugins/PointCloud2"
