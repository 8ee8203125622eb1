"""
Read and write rosbag2 bags (sqlite3 or mcap; ROS 1 bags converted) as rclpy messages.

rosbags does the file formats; rclpy's serializer turns the CDR bytes into the same message
classes the nodes use, so replay runs the nodes' own code on them.
"""
from dataclasses import dataclass
import importlib
from pathlib import Path

from rclpy.serialization import deserialize_message, serialize_message
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import get_typestore, Stores

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


class BagError(Exception):
    """A bag that cannot be read or written, with a human reason."""


@dataclass(frozen=True)
class BagMessage:
    """One message of a bag: topic, ROS type name, receive time (ns) and the rclpy message."""

    topic: str
    msgtype: str
    log_time_ns: int
    msg: object


def message_class(msgtype):
    """Return the rclpy message class of a type name such as ``sensor_msgs/msg/Imu``."""
    package, _, name = msgtype.replace('/msg/', '/').partition('/')
    try:
        return getattr(importlib.import_module(package + '.msg'), name)
    except (ImportError, AttributeError) as error:
        raise BagError(f'message type {msgtype} is not available: {error}') from error


def type_name(msg):
    """Return the ROS type name (``pkg/msg/Name``) of an rclpy message instance."""
    module = type(msg).__module__.split('.')
    return f'{module[0]}/msg/{type(msg).__name__}'


def list_topics(path):
    """Return ``{topic: (msgtype, count)}`` of a bag."""
    with _open_reader(path) as reader:
        return reader_topics(reader)


def reader_topics(reader):
    """
    Return ``{topic: (msgtype, count)}`` of an open rosbags AnyReader.

    A topic with several connections (a ROS 1 bag of two publishers) counts them all, so
    that a count compared with what was read finds the missing ones; its type is the first.
    """
    topics = {}
    for connection in reader.connections:
        msgtype, count = topics.get(connection.topic, (connection.msgtype, 0))
        topics[connection.topic] = (msgtype, count + connection.msgcount)
    return topics


def unread_messages(path, topics, read):
    """
    Return why fewer messages were read than the bag lists ('' when none are missing).

    ``topics`` is ``list_topics``' answer, ``read`` ``{topic: messages read}``. A damaged
    chunk in the middle of an mcap file is skipped by the reader without an error: only
    the bag's own counts show that messages are missing (replay, fit).
    """
    short = [f'{count} of the {topics[topic][1]} on {topic}' for topic, count in read.items()
             if topic is not None and count < topics[topic][1]]
    if not short:
        return ''
    return (f'{path}: damaged: read only ' + ', '.join(short)
            + ' that the bag lists; the rest could not be read')


def open_bag_reader(path):
    """
    Return an open rosbags AnyReader of the bag at ``path``; the caller closes it.

    Raise ``BagError`` (no such bag, not a readable bag) as ``list_topics`` does.
    """
    return _open_reader(path).reader


def read_bag(path, topics=None):
    """
    Yield the messages of a bag in time order as ``BagMessage`` (rclpy messages).

    ``topics`` limits the topics (names with or without the leading slash). Unknown types are
    skipped. A truncated or corrupt file raises ``BagError`` at the point it breaks.
    """
    wanted = None if topics is None else {_absolute(t) for t in topics}
    with _open_reader(path) as reader:
        connections = [c for c in reader.connections
                       if wanted is None or _absolute(c.topic) in wanted]
        classes = {}
        for connection in connections:
            try:
                classes[connection.id] = message_class(connection.msgtype)
            except BagError:
                continue
        connections = [c for c in connections if c.id in classes]
        if not connections:
            return
        is_ros1 = reader.is2 is False
        try:
            for connection, log_time_ns, rawdata in reader.messages(connections=connections):
                if is_ros1:
                    rawdata = TYPESTORE.ros1_to_cdr(rawdata, connection.msgtype)
                msg = deserialize_message(bytes(rawdata), classes[connection.id])
                yield BagMessage(_absolute(connection.topic), connection.msgtype,
                                 int(log_time_ns), msg)
        except BagError:
            raise
        except Exception as error:  # noqa: B902 - any decoder failure means a damaged bag
            raise BagError(f'{path}: cannot read further: {error}') from error


class BagWriteError(OSError):
    """The output bag could not be written (a full disk, a file size limit)."""


class BagWriter:
    """Write rclpy messages into a new mcap rosbag2 bag; topics are added on first use."""

    def __init__(self, path):
        """Create the bag directory ``path`` (it must not exist yet)."""
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f'{self.path} exists already; choose a new output path')
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._connections = {}

    def __enter__(self):
        """Open the bag for writing."""
        self._writer.open()
        return self

    def __exit__(self, *exc_info):
        """Close the bag, writing its metadata."""
        try:
            self._writer.close()
        except OSError as error:
            raise BagWriteError(f'{self.path}: cannot write: {error}') from None

    def write(self, topic, msg, log_time_ns):
        """Append ``msg`` on ``topic`` at receive time ``log_time_ns``."""
        self.write_serialized(topic, type_name(msg), serialize_message(msg), log_time_ns)

    def write_serialized(self, topic, msgtype, data, log_time_ns):
        """Append already CDR-serialized ``data`` of type ``msgtype`` (``pkg/msg/Name``)."""
        connection = self._connections.get(topic)
        if connection is None:
            connection = self._writer.add_connection(topic, msgtype, typestore=TYPESTORE)
            self._connections[topic] = connection
        try:
            self._writer.write(connection, int(log_time_ns), bytes(data))
        except OSError as error:
            # (A full disk gave two tracebacks and left the partial bag.)
            raise BagWriteError(f'{self.path}: cannot write: {error}') from None


def _open_reader(path):
    path = Path(path)
    if not path.exists():
        raise BagError(f'{path}: no such bag')
    if path.is_dir() and not (path / 'metadata.yaml').is_file():
        # rosbags would say "Expected metadata file 'X' does not exist", naming the folder.
        raise BagError(f'{path}: not a readable bag: the folder has no metadata.yaml (a '
                       'rosbag2 bag is a folder with one; a ROS 1 bag, a .bag file)')
    try:
        reader = AnyReader([path], default_typestore=TYPESTORE)
        reader.open()
    except Exception as error:  # noqa: B902 - rosbags raises several unrelated types
        # One line: a YAML parser's message spans several, with a caret under the column.
        reason = ' '.join(str(error).split())
        raise BagError(f'{path}: not a readable bag: {reason}') from error
    for connection in reader.connections:
        count = connection.msgcount
        if isinstance(count, bool) or not isinstance(count, int) or count < 0:
            # rosbags takes the metadata's counts as they are: 'abc' raised a TypeError
            # only after a whole replay, when the counts were compared with what was read.
            reader.close()
            raise BagError(f'{path}: not a readable bag: the metadata gives {count!r} '
                           f'messages on {connection.topic}, not a count')
    return _ClosingReader(reader)


class _ClosingReader:
    def __init__(self, reader):
        self.reader = reader

    def __enter__(self):
        return self.reader

    def __exit__(self, *exc_info):
        self.reader.close()


def _absolute(topic):
    return topic if topic.startswith('/') else '/' + topic
