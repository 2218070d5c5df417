"""``tlearn_ros.bags``: the message definitions of every tlearn_msgs type are what rosbag2
and MCAP want (they parse with rosbags, nested types included, and give the type hash rosidl
gave), a bag written from serialized messages reads back the same (MCAP and sqlite3), and a
bag folder is never written over nor left under its final name unless it was closed."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from ament_index_python.packages import get_package_share_directory
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from ruamel.yaml import YAML
from tlearn_msgs.msg import EpisodeStats, Observation
from tlearn_ros import bags, qos

SHARE = Path(get_package_share_directory("tlearn_msgs")) / "msg"
MSG_TYPES = sorted(f"tlearn_msgs/msg/{p.stem}" for p in SHARE.glob("*.msg"))


def rosidl_hash(msgtype: str) -> str:
    """The type hash rosidl wrote beside the installed .msg (``<Type>.json``)."""
    name = msgtype.rsplit("/", 1)[1]
    hashes = json.loads((SHARE / f"{name}.json").read_text())["type_hashes"]
    return next(h["hash_string"] for h in hashes if h["type_name"] == msgtype)


def tlearn_typestore():
    """A typestore with the installed tlearn_msgs definitions registered from their .msg
    files (std_msgs and builtin_interfaces come with the store)."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for path in SHARE.glob("*.msg"):
        types.update(get_types_from_msg(path.read_text(), f"tlearn_msgs/msg/{path.stem}"))
    store.register(types)
    return store


def test_every_message_type_of_the_project_is_there():
    assert len(MSG_TYPES) == 10 and "tlearn_msgs/msg/EpisodeStats" in MSG_TYPES


@pytest.mark.parametrize("msgtype", MSG_TYPES)
def test_a_definition_parses_with_rosbags_and_hashes_as_rosidl_did(msgtype):
    definition = bags.message_definition(msgtype)
    # the type's own .msg text first, comments and all, as ros2 bag record stores it
    assert definition.startswith((SHARE / f"{msgtype.rsplit('/', 1)[1]}.msg").read_text())
    types = get_types_from_msg(definition, msgtype)
    assert msgtype in types
    if "header" in {name for name, _ in types[msgtype][1]}:  # nested: each once, in order
        assert {"std_msgs/msg/Header", "builtin_interfaces/msg/Time"} <= set(types)
        assert definition.count(f"{bags.SEPARATOR}\nMSG: std_msgs/Header\n") == 1
        assert definition.index("MSG: std_msgs/Header") < \
            definition.index("MSG: builtin_interfaces/Time")
    assert bags.type_hash(msgtype) == rosidl_hash(msgtype)


def test_nested_types_are_the_fields_message_types():
    text = ("# a comment naming pkg/Nope\nint32 A = -1  # a constant\nstring B=\"x # y\"\n"
            "std_msgs/Header header\nPoint[] points\nother_msgs/msg/Pose[<=3] poses\n"
            "string<=10 name\nuint8[16] raw\nPoint second\n")
    assert bags.nested_types(text, "geo") == ["std_msgs/Header", "geo/Point", "other_msgs/Pose"]


@pytest.mark.parametrize("bad", ["EpisodeStats", "tlearn_msgs/srv/Reset", "a/b/c/d", "/x"])
def test_a_type_that_is_no_message_type_is_refused(bad):
    with pytest.raises(bags.BagError, match="not a message type"):
        bags.full_type(bad)


def test_a_type_without_an_installed_definition_is_named():
    with pytest.raises(bags.BagError, match="no_such_msgs.*not in the ament index"):
        bags.message_definition("no_such_msgs/msg/Thing")
    with pytest.raises(bags.BagError, match="no message definition at .*Nope.msg"):
        bags.message_definition("tlearn_msgs/Nope")


@pytest.mark.parametrize("storage,suffix", [("mcap", ".mcap"), ("sqlite3", ".db3")])
def test_a_bag_reads_back_what_was_written(tmp_path, storage, suffix):
    out = tmp_path / "run1"
    sent = [EpisodeStats(episode=i, steps=3 * i, agent="t_learner", policy_converged="false",
                         episode_return=0.5 * i) for i in range(1, 6)]
    obs = Observation(incarnation=7, episode=2, step=1, state=3, previous_state=1, action=8)
    with bags.BagWriter(out, storage) as bag:
        assert bag.partial == tmp_path / "run1.partial" and bag.partial.is_dir()
        assert not out.exists()  # only once closed
        stats = bag.add("/t_learning/episode_stats", "tlearn_msgs/EpisodeStats", qos.STATS_QOS)
        steps = bag.add("/t_learning/observation", "tlearn_msgs/msg/Observation")
        for i, msg in enumerate(sent):
            bag.write(stats, 1_000 + i, serialize_message(msg))
        bag.write(steps, 2_000, serialize_message(obs))
    assert bag.counts == {"/t_learning/episode_stats": 5, "/t_learning/observation": 1}
    assert "6 messages (/t_learning/episode_stats 5, /t_learning/observation 1)" in bag.summary()
    assert out.is_dir() and not bag.partial.exists()
    assert sorted(p.name for p in out.iterdir()) == ["metadata.yaml", f"run1{suffix}"]
    meta = YAML(typ="safe").load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == bags.BAG_VERSION and meta["storage_identifier"] == storage
    assert meta["relative_file_paths"] == [f"run1{suffix}"] and meta["message_count"] == 6
    topic = meta["topics_with_message_count"][0]["topic_metadata"]
    assert topic["type"] == "tlearn_msgs/msg/EpisodeStats"
    assert topic["type_description_hash"] == rosidl_hash("tlearn_msgs/msg/EpisodeStats")
    offered = topic["offered_qos_profiles"][0]  # what ros2 bag play publishes it with
    assert (offered["durability"], offered["reliability"], offered["depth"]) == \
        ("transient_local", "reliable", 1000)

    store = tlearn_typestore()
    with Reader(out) as reader:
        assert reader.message_count == 6
        got = {c.topic: c for c in reader.connections}
        assert got["/t_learning/observation"].msgtype == "tlearn_msgs/msg/Observation"
        read = [(c.topic, t, store.deserialize_cdr(raw, c.msgtype))
                for c, t, raw in reader.messages()]
    episodes = [(t, m) for topic, t, m in read if topic.endswith("episode_stats")]
    assert [t for t, _ in episodes] == [1_000 + i for i in range(5)]
    assert [(m.episode, m.steps, m.agent, m.episode_return) for _, m in episodes] == \
        [(s.episode, s.steps, s.agent, s.episode_return) for s in sent]
    (_, t, back), = [r for r in read if r[0].endswith("observation")]
    assert (t, back.incarnation, back.episode, back.step, back.state, back.action) == \
        (2_000, 7, 2, 1, 3, 8)


def test_an_existing_output_is_refused_and_left_alone(tmp_path):
    out = tmp_path / "run.bag"
    out.mkdir()
    (out / "kept").write_text("mine")
    with pytest.raises(bags.BagError, match="exists already: bags are never written over"):
        bags.BagWriter(out)
    assert (out / "kept").read_text() == "mine" and not bags.partial_path(out).exists()
    as_file = tmp_path / "file"
    as_file.write_text("x")
    with pytest.raises(bags.BagError, match="exists already"):
        bags.BagWriter(as_file)
    with pytest.raises(bags.BagError, match="storage 'rosbag1': one of mcap, sqlite3"):
        bags.BagWriter(tmp_path / "other", "rosbag1")


def test_a_partial_bag_left_behind_is_refused(tmp_path):
    out = tmp_path / "run"
    bags.partial_path(out).mkdir()
    with pytest.raises(bags.BagError) as err:
        bags.BagWriter(out)
    assert "run.partial exists, a bag not finished" in str(err.value)
    assert "\n" not in str(err.value)  # one line


def test_an_error_leaves_the_partial_folder_and_never_the_final_name(tmp_path):
    out = tmp_path / "sub" / "run"  # parents are made
    with pytest.raises(RuntimeError, match="boom"):
        with bags.BagWriter(out) as bag:
            conn = bag.add("/episode_stats", "tlearn_msgs/msg/EpisodeStats")
            bag.write(conn, 1, serialize_message(EpisodeStats(episode=1)))
            raise RuntimeError("boom")
    assert not out.exists() and bags.partial_path(out).is_dir()
    assert bag.closed
    with pytest.raises(bags.BagError, match="the bag was given up: what it holds is in"):
        bag.close()  # once given up, a close makes nothing either
    assert not out.exists()


def test_a_bag_given_up_at_start_leaves_nothing(tmp_path):
    bag = bags.BagWriter(tmp_path / "run")
    bag.discard()
    assert list(tmp_path.iterdir()) == []


def test_a_topic_is_added_once(tmp_path):
    with bags.BagWriter(tmp_path / "run") as bag:
        bag.add("/env_stats", "tlearn_msgs/msg/EnvStats")
        with pytest.raises(bags.BagError, match="in the bag already"):
            bag.add("/env_stats", "tlearn_msgs/msg/EnvStats")
    assert bags.bag_summary(tmp_path / "run") == {
        "messages": 0,
        "topics": {"/env_stats": ("tlearn_msgs/msg/EnvStats", 0)}}
