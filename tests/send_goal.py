"""Publish one latched MoveGoal (tests run it as its own process, e.g. in a network namespace).

    python tests/send_goal.py GOAL_INDEX START_TIME_S [SECONDS_TO_STAY]
"""
import math
import sys
import time

import rclpy
from kickcatch_interfaces.msg import MoveGoal

from kickcatch_ros.contract import MAGNETIC
from kickcatch_ros.ros.convert import to_msg_time
from kickcatch_ros.ros.qos import GOAL


def main() -> int:
    index, start, stay = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])
    rclpy.init()
    node = rclpy.create_node("goal_sender")
    pub = node.create_publisher(MoveGoal, MAGNETIC["goal"], GOAL)
    pub.publish(MoveGoal(goal_index=index, kick_voltage=math.nan,
                         start_time=to_msg_time(round(start * 1e9))))
    end = time.monotonic() + stay          # latched: stay so late subscribers get it
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.1)
    print(f"goal sent, {pub.get_subscription_count()} subscribers", flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
