"""A third-party ROS 2 peer for tests/ros2_peer.rs: the PyPI `eclipse-zenoh` client and
the PyPI `rosbags` CDR implementation (an independent one), no ROS installation.

Connects to the bridge at argv[1] (tcp/127.0.0.1:PORT, multicast scouting off), reads
`cmd_vel` (geometry_msgs/msg/Twist), `map` (nav_msgs/msg/OccupancyGrid), `plan`
(nav_msgs/msg/Path), `cgfm/scene_markers` (visualization_msgs/msg/MarkerArray) and
`cgfm/status` (std_msgs/msg/String) and decodes them with rosbags; publishes a
std_msgs/msg/String goal on `goal`, and a camera (bgr8 colour and 16UC1 depth of one
stamp, CameraInfo, Odometry) that the bridge turns into cgfm frames, plus bad input
(truncated CDR, a big-endian encapsulation header, an image whose size lies, NaN in
odometry) until every topic arrived and a few seconds more; prints one JSON line with
what it decoded.
"""

import json
import sys
import threading
import time

import numpy as np
import zenoh
from rosbags.typesys import Stores, get_typestore

WIDTH, HEIGHT = 4, 3
# Pixel (i) of the colour image is (b, g, r) = (i, 100 + i, 200 + i); depth is 1000 + i mm.
BGR = np.array([[i, 100 + i, 200 + i] for i in range(WIDTH * HEIGHT)], dtype=np.uint8).ravel()
DEPTH_MM = np.array([1000 + i for i in range(WIDTH * HEIGHT)], dtype="<u2")
K = [200.0, 0.0, 1.5, 0.0, 210.0, 1.0, 0.0, 0.0, 1.0]
ODOM_XY_YAW = (1.0, 2.0, 0.5)


def camera_messages(store, stamp_ns):
    """CDR of a colour image, a depth image, CameraInfo and Odometry, serialised by rosbags."""
    T = store.types
    time = T["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
    header = lambda frame: T["std_msgs/msg/Header"](stamp=time, frame_id=frame)
    Image = T["sensor_msgs/msg/Image"]
    colour = Image(header=header("camera_color_optical_frame"), height=HEIGHT, width=WIDTH,
                   encoding="bgr8", is_bigendian=0, step=3 * WIDTH, data=BGR)
    depth = Image(header=header("camera_color_optical_frame"), height=HEIGHT, width=WIDTH,
                  encoding="16UC1", is_bigendian=0, step=2 * WIDTH,
                  data=np.frombuffer(DEPTH_MM.tobytes(), dtype=np.uint8))
    roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                do_rectify=False)
    info = T["sensor_msgs/msg/CameraInfo"](
        header=header("camera_color_optical_frame"), height=HEIGHT, width=WIDTH,
        distortion_model="plumb_bob", d=np.zeros(5), k=np.array(K),
        r=np.eye(3).ravel(), p=np.zeros(12), binning_x=0, binning_y=0, roi=roi)
    x, y, yaw = ODOM_XY_YAW
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=np.sin(yaw / 2),
                                                      w=np.cos(yaw / 2)))
    zero = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    odometry = T["nav_msgs/msg/Odometry"](
        header=header("odom"), child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=zero, angular=zero),
            covariance=np.zeros(36)))
    ser = lambda msg, name: bytes(store.serialize_cdr(msg, name))
    lying = Image(header=header("camera_color_optical_frame"), height=HEIGHT + 1, width=WIDTH,
                  encoding="bgr8", is_bigendian=0, step=3 * WIDTH, data=BGR)
    nan_pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=float("nan"), y=y, z=0.0),
        orientation=pose.orientation)
    nan_odometry = T["nav_msgs/msg/Odometry"](
        header=header("odom"), child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=nan_pose, covariance=np.zeros(36)),
        twist=odometry.twist)
    return {
        "colour": ser(colour, "sensor_msgs/msg/Image"),
        "depth": ser(depth, "sensor_msgs/msg/Image"),
        "info": ser(info, "sensor_msgs/msg/CameraInfo"),
        "odometry": ser(odometry, "nav_msgs/msg/Odometry"),
        "lying_image": ser(lying, "sensor_msgs/msg/Image"),
        "nan_odometry": ser(nan_odometry, "nav_msgs/msg/Odometry"),
    }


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

    def on_plan(sample):
        msg = store.deserialize_cdr(bytes(sample.payload.to_bytes()), "nav_msgs/msg/Path")
        with lock:
            got["plan"] = {
                "frame_id": msg.header.frame_id,
                "poses": [[p.pose.position.x, p.pose.position.y] for p in msg.poses],
            }

    def on_markers(sample):
        raw = bytes(sample.payload.to_bytes())
        msg = store.deserialize_cdr(raw, "visualization_msgs/msg/MarkerArray")
        with lock:
            got["scene_markers"] = [
                {
                    "ns": m.ns,
                    "id": int(m.id),
                    "type": int(m.type),
                    "action": int(m.action),
                    "frame_id": m.header.frame_id,
                    "position": [m.pose.position.x, m.pose.position.y, m.pose.position.z],
                    "scale": [m.scale.x, m.scale.y, m.scale.z],
                    "text": m.text,
                }
                for m in msg.markers
            ]

    def on_status(sample):
        msg = store.deserialize_cdr(bytes(sample.payload.to_bytes()), "std_msgs/msg/String")
        with lock:
            got["status"] = msg.data

    subscribers = [
        session.declare_subscriber("cmd_vel", on_twist),
        session.declare_subscriber("map", on_map),
        session.declare_subscriber("plan", on_plan),
        session.declare_subscriber("cgfm/scene_markers", on_markers),
        session.declare_subscriber("cgfm/status", on_status),
    ]
    camera = {
        topic: session.declare_publisher(topic)
        for topic in ["camera/color/image_raw", "camera/depth/image_raw",
                      "camera/color/camera_info", "odom"]
    }
    String = store.types["std_msgs/msg/String"]
    goal = bytes(store.serialize_cdr(String(data=goal_text), "std_msgs/msg/String"))
    truncated = goal[:-3]
    big_endian = bytes([0x00, 0x00, 0x00, 0x00]) + goal[4:]
    publisher = session.declare_publisher("goal")
    bad_sent = 0
    frames_sent = 0
    wanted = ["cmd_vel", "map", "plan", "scene_markers", "status"]
    deadline = time.time() + 60
    done_at = None
    while time.time() < deadline:
        with lock:
            if done_at is None and all(k in got for k in wanted):
                # Keep the camera going a little so the test sees frames while we run.
                done_at = time.time() + 2.0
        if done_at is not None and time.time() > done_at:
            break
        publisher.put(truncated)
        publisher.put(big_endian)
        publisher.put(goal)
        messages = camera_messages(store, 1_700_000_000 * 10**9 + frames_sent * 10**8)
        camera["camera/color/camera_info"].put(messages["info"])
        camera["odom"].put(messages["odometry"])
        camera["odom"].put(messages["nan_odometry"])
        camera["camera/color/image_raw"].put(messages["lying_image"])
        bad_sent += 4
        camera["camera/color/image_raw"].put(messages["colour"])
        camera["camera/depth/image_raw"].put(messages["depth"])
        frames_sent += 1
        time.sleep(0.1)
    with lock:
        got["goal_cdr"] = list(goal)
        got["bad_sent"] = bad_sent
        got["frames_sent"] = frames_sent
        print(json.dumps(got), flush=True)
    del subscribers
    session.close()


if __name__ == "__main__":
    main()
