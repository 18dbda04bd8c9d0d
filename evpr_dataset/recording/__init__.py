"""The recording format: one MCAP file (ROS 2 profile) per traverse.

Channels (see ``schemas/ros2`` for the message texts):

=====================  ================================  ==================================
topic                  type                              content
=====================  ================================  ==================================
``/dvs/events``        event_camera_msgs/EventPacket     events, encoding ``libcaer``
``/dvs/image_raw``     sensor_msgs/Image                 APS frames, ``mono16``
``/dvs/exposure``      evpr_msgs/FrameExposure           exposure of each frame
``/dvs/imu``           sensor_msgs/Imu                   IMU samples, SI units
``/dvs/imu_temperature`` sensor_msgs/Temperature         IMU temperature, °C
``/dvs/special``       evpr_msgs/SpecialEvents           resets, triggers, frame markers
``/evpr/stats``        evpr_msgs/RecordingStats          recording health per second
=====================  ================================  ==================================
"""

from evpr_dataset.recording.reader import (
    RecordingReader,
    RecordingSummary,
    recording_is_finished,
)
from evpr_dataset.recording.recover import RecoveryResult, recover
from evpr_dataset.recording.writer import RecordingWriter

__all__ = [
    "RecordingReader",
    "RecordingSummary",
    "RecordingWriter",
    "RecoveryResult",
    "recording_is_finished",
    "recover",
]
