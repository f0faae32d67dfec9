"""Rosbag2 bags of a run, without ROS (the ``rosbags`` library): writing and reading.

:mod:`.writer` has :class:`BagWriter` (every bag the package writes goes through it) and
:func:`write_run`; :mod:`.reader` has :func:`read_run`. Both import without rclpy.
"""

from formation_control.bag.reader import read_run, stamp_ns
from formation_control.bag.writer import (
    ROBOT_TOPICS,
    SCENARIO_QOS,
    TYPESTORE,
    BagWriter,
    normalise_msgtype,
    scenario_to_yaml,
    write_run,
)

__all__ = ['ROBOT_TOPICS', 'SCENARIO_QOS', 'TYPESTORE', 'BagWriter', 'normalise_msgtype',
           'read_run', 'scenario_to_yaml', 'stamp_ns', 'write_run']
