"""The controller in a robot's loop: a plant and a controller in separate processes, paced by a wall
clock, exchanging ROS 2 messages.

* :mod:`quadjax.realtime.messages`: the messages' ROS 2 CDR (``nav_msgs/msg/Odometry``,
  ``sensor_msgs/msg/JointState``, ``geometry_msgs/msg/Twist``), written here and checked against
  ``rosbags``' serializer;
* :mod:`quadjax.realtime.transport`: the topics and the transports (DDS through Cyclone DDS with
  ROS 2's names, a pipe between processes, queues in one process);
* :mod:`quadjax.realtime.runner`: the plant's and the controller's loops, the run, its replay and
  its timing;
* :mod:`quadjax.realtime.report` and :mod:`quadjax.cli.realtime`: ``quadjax realtime``.
"""

__all__ = ["messages", "transport", "runner", "report", "cli"]
