"""metadata.yaml through libyaml (wheel_power_manager.io.bag_metadata) gives what rosbags'
reader gets from ruamel.yaml, or declines and lets ruamel read it."""

from __future__ import annotations

import collections
import contextlib
import io
import random
from pathlib import Path
from typing import Any

import pytest
from rosbags.rosbag2 import Reader
from rosbags.rosbag2 import metadata as rosbags_metadata
from rosbags.rosbag2 import reader as rosbags_reader
from ruamel.yaml import YAML

from wheel_power_manager.io import bag_metadata
from wheel_power_manager.io.bag_metadata import fast_load, fast_metadata, fast_metadata_dump
from wheel_power_manager.io.bag_reader import BagReader

BAGS = Path(__file__).parent / "data" / "bags"
#: the rosbags modules whose YAML is replaced while a bag opens (Any: a private name)
ROSBAGS_MODULES: tuple[Any, ...] = (rosbags_reader, rosbags_metadata)

# what rosbag2 (C++) writes: Jazzy (version 9, QoS as a list) and Humble (version 5, QoS as
# a double-quoted string with \n escapes), with an empty custom_data, a ~ and quoted hashes
ROSBAG2_JAZZY = """\
rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 8119427734
  starting_time:
    nanoseconds_since_epoch: 1714557600123456789
  message_count: 1620
  topics_with_message_count:
    - topic_metadata:
        name: /wheel_states
        type: sensor_msgs/msg/JointState
        serialization_format: cdr
        offered_qos_profiles:
          - history: keep_last
            depth: 10
            reliability: reliable
            durability: volatile
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
      message_count: 812
    - topic_metadata:
        name: /imu/data
        type: sensor_msgs/msg/Imu
        serialization_format: cdr
        offered_qos_profiles: []
        type_description_hash: "RIHS01_7d9a00ff131080897a5ec7e26e315954b8eae3353c3f995c55faf71574000b5b"
      message_count: 808
  compression_format: ""
  compression_mode: ""
  relative_file_paths:
    - rosbag2_2024_05_01-10_00_00_0.mcap
  files:
    - path: rosbag2_2024_05_01-10_00_00_0.mcap
      starting_time:
        nanoseconds_since_epoch: 1714557600123456789
      duration:
        nanoseconds: 8119427734
      message_count: 1620
  custom_data: ~
  ros_distro: jazzy
"""

ROSBAG2_HUMBLE = """\
rosbag2_bagfile_information:
  version: 5
  storage_identifier: sqlite3
  duration:
    nanoseconds: 4000000000
  starting_time:
    nanoseconds_since_epoch: 1700000000000000000
  message_count: 2
  topics_with_message_count:
    - topic_metadata:
        name: /odom
        type: nav_msgs/msg/Odometry
        serialization_format: cdr
        offered_qos_profiles: "- history: 3\\n  depth: 0\\n  reliability: 1\\n  durability: 2\\n  deadline:\\n    sec: 9223372036\\n    nsec: 854775807\\n  lifespan:\\n    sec: 9223372036\\n    nsec: 854775807\\n  liveliness: 1\\n  liveliness_lease_duration:\\n    sec: 9223372036\\n    nsec: 854775807\\n  avoid_ros_namespace_conventions: false"
      message_count: 2
  compression_format: ""
  compression_mode: ""
  relative_file_paths:
    - my_bag_0.db3
  files:
    - path: my_bag_0.db3
      starting_time:
        nanoseconds_since_epoch: 1700000000000000000
      duration:
        nanoseconds: 4000000000
      message_count: 2
"""


def ruamel_load(text: str) -> Any:
    return YAML(typ="safe").load(text)


def strictly_equal(a: Any, b: Any) -> bool:
    """Equal values of the same types (True is not 1, "1" is not 1)."""
    if type(a) is not type(b):
        return False
    if isinstance(a, dict):
        return list(a) == list(b) and all(
            strictly_equal(ka, kb) and strictly_equal(a[ka], b[kb])
            for ka, kb in zip(a, b, strict=True))
    if isinstance(a, list):
        return len(a) == len(b) and all(strictly_equal(x, y) for x, y in zip(a, b, strict=True))
    return bool(a == b)


def metadata_texts() -> list[str]:
    return [p.read_text() for p in sorted(BAGS.glob("*/metadata.yaml"))] + [
        ROSBAG2_JAZZY, ROSBAG2_HUMBLE]


def test_metadata_files_are_read_fast_and_as_ruamel_reads_them() -> None:
    texts = metadata_texts()
    assert len(texts) >= 4
    for text in texts:
        ok, value = fast_load(text)
        assert ok
        assert strictly_equal(value, ruamel_load(text))
        assert value["rosbag2_bagfile_information"]["message_count"] > 0


# plain scalars of each form the loader reads itself
READ = ["0", "-0", "7", "-12", "1765000000000800000", "true", "True", "TRUE", "false",
        "False", "FALSE", "null", "Null", "NULL", "~", "mcap", "/wheel_states",
        "_private", "sensor_msgs/msg/JointState", "keep_last", "no_such", "yesterday",
        "Nonsense", "n", "t", "a b c", "a:b", "x#y", "http://x.y/z",
        # booleans in YAML 1.1 (PyYAML's reading), strings in YAML 1.2 (ruamel's)
        "yes", "no", "on", "off", "y", "Yes", "OFF"]
# plain scalars it leaves to ruamel (YAML 1.1 and 1.2 differ, or forms not worth doing)
DECLINED = ["012", "0o17", "0x1f", "0b101",
            "+1", "1_000", "1.5", "-2.5e3", "1e3", ".5", ".inf", "-.inf", ".nan",
            "2024-05-01", "2024-05-01 10:00:00", "1:20", "<<", "=", "12abc", "-", "-x",
            ".hidden", "é", "über", "%x"]


@pytest.mark.parametrize("scalar", READ)
def test_plain_scalars_read_here_are_ruamels(scalar: str) -> None:
    for text in (f"key: {scalar}\n", f"- {scalar}\n", f"{{k: [{scalar}]}}\n"
                 if "#" not in scalar and ":" not in scalar else f"k: {scalar}\n"):
        ok, value = fast_load(text)
        assert ok, text
        assert strictly_equal(value, ruamel_load(text)), text


@pytest.mark.parametrize("scalar", DECLINED)
def test_other_plain_scalars_go_to_ruamel(scalar: str) -> None:
    ok, value = fast_load(f"rosbag2_bagfile_information:\n  key: {scalar}\n")
    assert not ok and value is None


@pytest.mark.parametrize("text", [
    "a: &x 1\nb: *x\n",  # anchor and alias
    "a: !!str 1\n",  # a tag
    "a: !custom x\n",
    "a: ! x\n",
    "%YAML 1.1\n---\na: yes\n",  # a directive changes the reading of scalars
    "a: 1\na: 2\n",  # ruamel raises on a duplicate key
    "true: 1\nTrue: 2\n",
    "1: x\n1: y\n",
    "--- 1\n--- 2\n",  # several documents
    "",  # no document
    "? [a, b]\n: 1\n",  # a collection as a key
    'a: "tab\\x09"\n',  # an escape other than \\n \\t \\" \\\\
    'a: "line \\\n  continued"\n',
    'a: "trailing \\',
    'a: "\\\\\\q"\n',
    "a: \"caf\u00e9\"\n",  # outside printable ASCII
    "a:\tb\n",
    "a: b\r\n",
    "a: [1, 2\n",  # not YAML
    "a: b\n  c: d\n",
])
def test_unusual_documents_go_to_ruamel(text: str) -> None:
    assert fast_load(text) == (False, None)


@pytest.mark.parametrize("text", [
    "a: 'single ''quoted'' 012'\nb: \"double \\\"q\\\" \\\\ \\n \\t yes\"\n",
    "a: |\n  literal\n   block 1.5\n\nb: >-\n  folded\n  text\n",
    "a:\nb: []\nc: {}\nd: [x, 'y', 3, {e: null}]\n",
    "a: plain\n  continued on\n  more lines\n",
    "a: \n  RIHS01_next_line\n",
    "---\na: 1\n...\n",
    "# comment\na: 1  # trailing\n",
    "- - - deep\n    - 2\n",
])
def test_strings_and_structures_are_ruamels(text: str) -> None:
    ok, value = fast_load(text)
    assert ok, text
    assert strictly_equal(value, ruamel_load(text))


def test_random_documents_are_ruamels_or_declined() -> None:
    rng = random.Random(20261213)
    atoms = [*READ, *DECLINED, "'012'", '"yes"', "''", '""', "'a: b'", "\"x\\ny\""]
    accepted = 0

    def node(depth: int) -> list[str]:
        kind = rng.random() if depth < 3 else 0.0
        if kind < 0.5:
            return [rng.choice(atoms)]
        if kind < 0.75:
            return [f"- {line}" if i == 0 else f"  {line}"
                    for _ in range(rng.randint(1, 3))
                    for i, line in enumerate(node(depth + 1))]
        lines = []
        for k in rng.sample(["a", "b", "c", "d", "e", "1", "true", "~", "x_y"],
                            rng.randint(1, 4)):
            sub = node(depth + 1)
            if len(sub) == 1:
                lines.append(f"{k}: {sub[0]}")
            else:
                lines.append(f"{k}:")
                lines += [f"  {line}" for line in sub]
        return lines

    for _ in range(400):
        text = "\n".join(node(0)) + "\n"
        ok, value = fast_load(text)
        try:
            want = ruamel_load(text)
        except Exception:  # not YAML (a "- x" under a scalar...), or a duplicate key
            assert not ok, text
            continue
        if ok:
            accepted += 1
            assert strictly_equal(value, want), text
    assert accepted > 100  # most documents are in the fast subset


def test_the_reader_opens_bags_as_rosbags_does_through_the_fast_loader(
        monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[bool] = []
    real = bag_metadata.fast_load

    def counted(text: str) -> tuple[bool, Any]:
        result = real(text)
        calls.append(result[0])
        return result

    monkeypatch.setattr(bag_metadata, "fast_load", counted)
    for bag in sorted(BAGS.iterdir()):
        plain = Reader(bag)
        plain.open()
        try:
            with BagReader([bag]) as ours:
                src = ours._sources[0]
                assert src.reader is not None
                assert [c._replace(owner=None) for c in src.reader.connections] == [
                    c._replace(owner=None) for c in plain.connections]
                assert src.reader.storage.metadata == plain.storage.metadata
                assert (src.start_ns, src.end_ns) == (plain.start_time, plain.end_time)
                assert [m.t_ns for m in ours.messages()] == [
                    t for _, t, _ in plain.messages()]
        finally:
            plain.close()
    # metadata.yaml and each MCAP channel's QoS profiles ("[]")
    assert calls and all(calls)
    assert len(calls) > len(list(BAGS.iterdir()))
    assert all(m.YAML is YAML for m in ROSBAGS_MODULES)  # put back


def test_qos_profiles_are_parsed_as_rosbags_parses_them() -> None:
    humble = ruamel_load(ROSBAG2_HUMBLE)["rosbag2_bagfile_information"]
    qos_text = humble["topics_with_message_count"][0]["topic_metadata"][
        "offered_qos_profiles"]
    jazzy = ruamel_load(ROSBAG2_JAZZY)["rosbag2_bagfile_information"]
    qos_list = jazzy["topics_with_message_count"][0]["topic_metadata"]["offered_qos_profiles"]
    for qos in (qos_text, "[]", qos_list):
        want = rosbags_metadata.parse_qos(qos)
        with fast_metadata():
            got = rosbags_metadata.parse_qos(qos)
        assert got == want
    assert len(want) == 1 and want[0].depth == 10
    assert fast_load(qos_text)[0]


def test_damaged_metadata_is_reported_as_rosbags_reports_it(tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: [1, 2\n")
    with pytest.raises(Exception, match="Could not load YAML") as plain:
        Reader(bag).open()
    with fast_metadata(), pytest.raises(type(plain.value), match="Could not load YAML"):
        Reader(bag).open()
    assert all(m.YAML is YAML for m in ROSBAGS_MODULES)  # put back


# --------------------------------------------------------------------------- writing
def ruamel_dump(data: Any) -> str:
    yaml = YAML(typ="safe")
    yaml.default_flow_style = False
    stream = io.StringIO()
    yaml.dump(data, stream)
    return stream.getvalue()


def test_metadata_is_written_as_ruamel_writes_it() -> None:
    texts = metadata_texts()
    assert texts[-1] is ROSBAG2_HUMBLE
    for text in texts[:-1]:
        data = ruamel_load(text)
        for doc in (data, data["rosbag2_bagfile_information"]):
            got = bag_metadata.fast_dump(doc)
            assert got is not None and got == ruamel_dump(doc)
    # Humble's QoS profiles are a string of several lines: ruamel writes it
    assert bag_metadata.fast_dump(ruamel_load(ROSBAG2_HUMBLE)) is None
    # a long word on a line of its own (the hashes), and long keys or values ruamel breaks
    deep = {"a": {"b": {"c": [{"d": {"type_description_hash": "RIHS01_" + "f" * 64}}]}}}
    assert bag_metadata.fast_dump(deep) == ruamel_dump(deep)
    assert "type_description_hash: \n" in ruamel_dump(deep)
    long = {"k": "x" * 200, "list": ["y" * 70]}
    assert bag_metadata.fast_dump(long) == ruamel_dump(long)


@pytest.mark.parametrize("data", [
    {"k": 1.5}, {"k": "two words"}, {"k": "1.0"}, {"k": "012"}, {"k": "true"}, {"k": "null"},
    {"k": "yes"}, {"k": "a: b"}, {"k": "é"}, {"k": "#x"}, {"k": "-x"}, {1: "int key"},
    {"": "empty key"}, {"k": [["nested"]]}, {"k": ["x" * 90]}, {"x" * 90: 1}, 5, "text",
    None, {"k": ("tuple",)}, {"/k": 1}, {"a,b": 1}, {"k": collections.OrderedDict(a=1)},
])
def test_other_data_is_left_to_ruamel(data: Any) -> None:
    assert bag_metadata.fast_dump(data) is None


def test_random_documents_are_written_as_ruamel_writes_them_or_declined() -> None:
    rng = random.Random(99)
    words = ["a", "abc", "/wheel_states", "sensor_msgs/msg/Imu", "x_y.z-1", "a,b", "mcap",
             "RIHS01_" + "0123456789abcdef" * 4, "w" * 60, "", "1", "yes", "two words",
             None, True, False, 0, -7, 2**63, 1.5]
    keys = ["a", "b", "key", "custom_data", "type_description_hash", "x" * 40, "wpm.sources",
            "Z", "_k", "k1"]

    def node(depth: int) -> Any:
        r = rng.random() if depth < 4 else 0.0
        if r < 0.55:
            return rng.choice(words)
        if r < 0.7:
            return [node(depth + 1) for _ in range(rng.randint(0, 3))]
        return {k: node(depth + 1) for k in rng.sample(keys, rng.randint(0, 4))}

    accepted = 0
    for _ in range(1500):
        data = {k: node(1) for k in rng.sample(keys, rng.randint(1, 4))}
        got = bag_metadata.fast_dump(data)
        if got is not None:
            accepted += 1
            assert got == ruamel_dump(data), data
    assert accepted > 300


def test_the_writer_writes_through_the_fast_dump_what_ruamel_writes(tmp_path: Path) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2 import writer as rosbags_writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    bags = []
    for fast in (False, True):
        bag = tmp_path / str(fast) / "bag"
        bag.parent.mkdir()
        w = Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP)
        w.set_custom_data("wpm.sources", "a/b,c/d")
        w.open()
        with fast_metadata_dump() if fast else contextlib.nullcontext():
            conn = w.add_connection("/x", "std_msgs/msg/String", typestore=store)
            w.write(conn, 5, bytes(store.serialize_cdr(
                store.types["std_msgs/msg/String"](data="hi"), "std_msgs/msg/String")))
            w.close()
        bags.append(bag)
    assert (bags[0] / "metadata.yaml").read_text() == (bags[1] / "metadata.yaml").read_text()
    assert (bags[0] / "bag.mcap").read_bytes() == (bags[1] / "bag.mcap").read_bytes()
    assert rosbags_writer.YAML is YAML
