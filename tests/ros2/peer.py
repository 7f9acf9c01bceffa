"""A third-party ROS 2 peer for tests/ros2_peer.rs: the PyPI `eclipse-zenoh` client and
the PyPI `rosbags` CDR implementation (an independent one), no ROS installation.

Connects to the bridge at argv[1] (tcp/127.0.0.1:PORT, multicast scouting off), reads
`cmd_vel` (geometry_msgs/msg/Twist) and `map` (nav_msgs/msg/OccupancyGrid) and decodes
them with rosbags; publishes a std_msgs/msg/String goal on `goal` (serialised by
rosbags) and bad bytes on the same key (truncated CDR, a big-endian encapsulation
header) until both topics arrived; prints one JSON line with what it decoded.
"""

import json
import sys
import threading
import time

import zenoh
from rosbags.typesys import Stores, get_typestore


def main():
    endpoint, goal_text = sys.argv[1], sys.argv[2]
    store = get_typestore(Stores.ROS2_JAZZY)
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    session = zenoh.open(config)

    got = {}
    lock = threading.Lock()

    def on_twist(sample):
        raw = bytes(sample.payload.to_bytes())
        msg = store.deserialize_cdr(raw, "geometry_msgs/msg/Twist")
        with lock:
            got["cmd_vel"] = {
                "bytes": len(raw),
                "linear": [msg.linear.x, msg.linear.y, msg.linear.z],
                "angular": [msg.angular.x, msg.angular.y, msg.angular.z],
            }

    def on_map(sample):
        raw = bytes(sample.payload.to_bytes())
        msg = store.deserialize_cdr(raw, "nav_msgs/msg/OccupancyGrid")
        with lock:
            got["map"] = {
                "frame_id": msg.header.frame_id,
                "resolution": float(msg.info.resolution),
                "width": int(msg.info.width),
                "height": int(msg.info.height),
                "origin": [msg.info.origin.position.x, msg.info.origin.position.y],
                "data": [int(v) for v in msg.data],
            }

    subscribers = [
        session.declare_subscriber("cmd_vel", on_twist),
        session.declare_subscriber("map", on_map),
    ]
    String = store.types["std_msgs/msg/String"]
    goal = bytes(store.serialize_cdr(String(data=goal_text), "std_msgs/msg/String"))
    truncated = goal[:-3]
    big_endian = bytes([0x00, 0x00, 0x00, 0x00]) + goal[4:]
    publisher = session.declare_publisher("goal")
    bad_sent = 0
    deadline = time.time() + 60
    while time.time() < deadline:
        with lock:
            if "cmd_vel" in got and "map" in got:
                break
        publisher.put(truncated)
        publisher.put(big_endian)
        bad_sent += 2
        publisher.put(goal)
        time.sleep(0.1)
    with lock:
        got["goal_cdr"] = list(goal)
        got["bad_sent"] = bad_sent
        print(json.dumps(got), flush=True)
    del subscribers
    session.close()


if __name__ == "__main__":
    main()
