"""rosbag2 MCAP bags written with the rosbags library (rosbag2 itself is not in the wheels).

Messages arrive already CDR-serialized (an rclpy raw subscription, or
rclpy.serialization.serialize_message), which is what rosbag2 stores, so writing is a copy. Our
own types are registered from bpp_msgs' installed .msg files, so the bag carries their
definitions and `ros2 bag play` / `ros2 bag info` read it wherever bpp_msgs is built.

No rclpy here: the `bpp record` command and the demo feed this from their subscriptions.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import get_types_from_msg, get_typestore, Stores


def bpp_msgs_definitions() -> dict[str, str]:
    """{'bpp_msgs/msg/Box': text of Box.msg, ...} from the installed bpp_msgs share directory."""
    from ament_index_python.packages import get_package_share_directory

    share = Path(get_package_share_directory('bpp_msgs')) / 'msg'
    return {f'bpp_msgs/msg/{p.stem}': p.read_text() for p in sorted(share.glob('*.msg'))}


def make_typestore():
    """A Jazzy typestore with bpp_msgs registered (a missing bpp_msgs build is a clear error)."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for name, text in bpp_msgs_definitions().items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


@dataclass
class BagRecorder:
    """Write CDR messages to a rosbag2 (version 9) MCAP bag at path (a directory, must not exist).

    Usage: `with BagRecorder(path) as bag: bag.write(topic, 'sensor_msgs/msg/Image', raw, t_ns)`.
    """

    path: Path
    typestore: object = None
    counts: dict[str, int] = field(default_factory=dict)
    # Messages not written (the disk full, the file gone) per topic, and the first error: the
    # run goes on and the summary says what the bag lost.
    lost: dict[str, int] = field(default_factory=dict)
    error: str = ''

    def __post_init__(self) -> None:
        self.path = Path(self.path)
        if self.path.exists():
            raise FileExistsError(f'bag directory {self.path} already exists; choose a new path')
        self.typestore = self.typestore or make_typestore()
        self._writer = None
        self._connections = {}

    def __enter__(self) -> 'BagRecorder':
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def write(self, topic: str, msgtype: str, cdr: bytes, timestamp_ns: int) -> None:
        if self._writer is None:
            raise RuntimeError('BagRecorder.write outside its with-block')
        if topic not in self._connections and msgtype not in self.typestore.types:
            raise KeyError(f'no definition for {msgtype} (topic {topic}) in the typestore')
        if self.error:
            self.lost[topic] = self.lost.get(topic, 0) + 1
            return
        try:
            if topic not in self._connections:
                self._connections[topic] = self._writer.add_connection(
                    topic, msgtype, typestore=self.typestore)
            self._writer.write(self._connections[topic], int(timestamp_ns), bytes(cdr))
        except OSError as exc:
            self.error = (f'bag {self.path}: {exc.strerror or exc} (writing stopped at a '
                          f'message on {topic})')
            self.lost[topic] = self.lost.get(topic, 0) + 1
            return
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def close(self) -> None:
        if self._writer is not None:
            writer, self._writer = self._writer, None
            try:
                writer.close()
            except OSError as exc:   # the summary and index could not be written
                self.error = self.error or f'bag {self.path}: {exc.strerror or exc} on close'


def bag_summary(path: str | Path) -> dict[str, dict]:
    """{topic: {'type': msgtype, 'count': n}} of a rosbag2 bag, read back with rosbags."""
    with Reader(Path(path)) as reader:
        return {c.topic: {'type': c.msgtype, 'count': c.msgcount} for c in reader.connections}
