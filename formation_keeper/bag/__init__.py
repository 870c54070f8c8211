"""
ROS 2 bags in the rosbag2 (Jazzy) MCAP layout, written, read and repaired without ROS.

``qos`` (QoS profiles and their matching), ``msgdefs`` (schemas from the ``.msg`` files),
``metadata`` (``metadata.yaml``), ``writer`` (`BagWriter`), ``reader`` (`BagReader`) and
``salvage`` (`salvage`) are pure Python (mcap, PyYAML, ament_index_python): nothing here imports
rclpy or a message package, so offline tools work without ROS.  What needs rclpy lives outside:
the player and the rclpy QoS conversions in ``formation_keeper.nodes`` (``player``, ``qos``),
message classes and deserialisation in ``formation_keeper.ros_messages``.
"""

from formation_keeper.bag.metadata import FileInfo, TopicInfo
from formation_keeper.bag.msgdefs import MessageDefinition
from formation_keeper.bag.qos import QosDuration, QosProfile
from formation_keeper.bag.reader import BagMessage, BagReader
from formation_keeper.bag.salvage import FileSalvage, salvage, SalvageReport
from formation_keeper.bag.writer import BagWriter

__all__ = [
    'BagMessage', 'BagReader', 'BagWriter', 'FileInfo', 'FileSalvage', 'MessageDefinition',
    'QosDuration', 'QosProfile', 'SalvageReport', 'TopicInfo', 'salvage',
]
