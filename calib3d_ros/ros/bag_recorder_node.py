"""
A small rosbag2 recorder node (``ros2 bag`` is not on PyPI), used by the demo.

It subscribes to a fixed set of topics with serialized (raw) callbacks and writes the CDR
bytes straight into an mcap bag, so recording costs no deserialization.
"""
from calib3d_ros.ros.conversions import stamp_to_nanoseconds
from calib3d_ros.storage.bags import BagWriter, message_class
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

RECORDED_QOS = QoSProfile(depth=2000, reliability=ReliabilityPolicy.RELIABLE)
LATCHED_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)


class BagRecorderNode(Node):
    """Record ``topics`` (``{name: 'pkg/msg/Type'}``) into a new mcap bag at ``output``."""

    def __init__(self, output, topics, latched_topics=(), **kwargs):
        """Create the bag and one serialized subscription per topic."""
        super().__init__('calib3d_bag_recorder', **kwargs)
        self._writer = BagWriter(output)
        self._writer.__enter__()
        self.counts = {}
        self._subscriptions_by_topic = {}
        for topic, msgtype in topics.items():
            qos = LATCHED_QOS if topic in latched_topics else RECORDED_QOS
            self._subscriptions_by_topic[topic] = self.create_subscription(
                message_class(msgtype), topic, self._make_callback(topic, msgtype), qos,
                raw=True)

    def _make_callback(self, topic, msgtype):
        resolved = self.resolve_topic_name(topic)
        self.counts[resolved] = 0

        def record(serialized):
            log_time_ns = stamp_to_nanoseconds(self.get_clock().now().to_msg())
            self._writer.write_serialized(resolved, msgtype, serialized, log_time_ns)
            self.counts[resolved] += 1
        return record

    def close(self):
        """Finish the bag (writes its metadata); safe to call twice."""
        if self._writer is not None:
            self._writer.__exit__(None, None, None)
            self._writer = None
