"""
ROS 2 bags in the rosbag2 (Jazzy) MCAP layout, usable without a ROS context.

``writer`` (`BagWriter`), ``reader`` (`BagReader`) and ``salvage`` (`salvage`) are pure Python
(mcap, PyYAML, ament_index_python): offline tools work without rclpy.  ``play`` republishes a
bag and needs rclpy, so it is not imported here: ``from formation_keeper.bag.play import play``.
"""

from formation_keeper.bag.metadata import FileInfo, TopicInfo
from formation_keeper.bag.msgdefs import MessageDefinition
from formation_keeper.bag.qos import QosDuration, QosProfile
from formation_keeper.bag.reader import BagMessage, BagReader, deserialize
from formation_keeper.bag.salvage import FileSalvage, salvage, SalvageReport
from formation_keeper.bag.writer import BagWriter

__all__ = [
    'BagMessage', 'BagReader', 'BagWriter', 'FileInfo', 'FileSalvage', 'MessageDefinition',
    'QosDuration', 'QosProfile', 'SalvageReport', 'TopicInfo', 'deserialize', 'salvage',
]
