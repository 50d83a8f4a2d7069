#!/usr/bin/env python3
"""Write ROS 2 bags with the Python writers robot teams use without ROS installed, for `fil import ros2`.

usage: python3 tests/interop/write_ros2_bags.py OUT_DIR

Packages: rosbags (its rosbag2 writer and typestore: message definitions and CDR, both byte orders),
mcap-ros2-support (mcap_ros2.writer, which serialises from dicts), mcap (the plain MCAP writer, for the
ros2idl bag and the damaged ones), numpy, pillow (JPEG). pip install rosbags mcap-ros2-support mcap numpy pillow

Writes into OUT_DIR (which must not exist):
  drive_a/         rosbags rosbag2 folder (metadata.yaml + drive_a_0.mcap, ros2msg schemas, zstd chunks):
                   /camera/image_raw rgb8 20 Hz, /camera/image_bgr bgr8 15 Hz, /camera/depth 16UC1 10 Hz,
                   /camera/depth_m 32FC1 10 Hz (NaN holes), /cmd_vel Twist 30 Hz with no message in
                   [GAP_START, GAP_END) s, /ackermann_cmd AckermannDriveStamped 50 Hz (every third message
                   big-endian CDR; steering beyond the range in [CLAMP_START, CLAMP_END) s)
  drive_b.mcap     mcap_ros2.writer: /camera/image/compressed CompressedImage jpeg 20 Hz, /cmd_vel_stamped
                   TwistStamped 25 Hz, /semantic mono8 label image 10 Hz with robot class ids (see classes.json)
  drive_idl.mcap   mcap writer, ros2idl schemas, rosbags CDR: /camera/image_raw rgb8 20 Hz all big-endian,
                   /cmd_vel Twist 30 Hz little-endian
  classes.json     the label map for drive_b's /semantic: {"robot id": fil id}
  bad/truncated.mcap        drive_b.mcap cut at 60 %
  bad/corrupt_cdr.mcap      a valid MCAP whose 5th camera message is not valid CDR
  bad/unsupported.mcap      camera images in bayer_rggb8
  manifest.json    what was written: per bag and topic the message count, the times of the gap and clamp windows

Every image shows a road whose centre line leans with the steering, so a policy can learn from it. Steering
follows s(t) = 0.5 sin(2 pi t / 4 s) in fil's units (1 = 0.69 rad); Twist commands are v = 3 m/s and
w = v tan(0.69 s) / 2.7 m, so fil's defaults (--max-steer-deg 39.53, --wheelbase 2.7) give back s.
"""

import io
import json
import math
import sys
from pathlib import Path

T0 = 1_700_000_000_000_000_000  # ns
DURATION = 4.0  # s
GAP_START, GAP_END = 1.5, 2.0  # s, no /cmd_vel in drive_a
CLAMP_START, CLAMP_END = 3.0, 3.3  # s, Ackermann steering beyond the range
MAX_STEER = 0.69  # rad
WHEELBASE = 2.7  # m
H, W = 96, 128  # source image size

ACKERMANN_DRIVE = """float32 steering_angle
float32 steering_angle_velocity
float32 speed
float32 acceleration
float32 jerk
"""
ACKERMANN_DRIVE_STAMPED = """std_msgs/Header header
ackermann_msgs/AckermannDrive drive
"""

IDL_SEP = "=" * 80


def steer(t):
    return 0.5 * math.sin(2 * math.pi * t / 4.0)


def times(rate, start=0.0, end=DURATION):
    n = int(round((end - start) * rate))
    return [start + i / rate for i in range(n)]


def ns(t):
    return T0 + int(round(t * 1e9))


def stamp(t):
    n = ns(t)
    return n // 1_000_000_000, n % 1_000_000_000


def scene(t, np):
    """H x W x 3 uint8: sky, grey road with a white centre line leaning with the steering."""
    img = np.zeros((H, W, 3), np.uint8)
    horizon = int(H * 0.4)
    img[:horizon] = (110, 150, 200)
    img[horizon:] = (70, 120, 60)
    s = steer(t)
    for y in range(horizon, H):
        depth = (y - horizon) / (H - horizon)
        centre = W / 2 + s * 60 * (1 - depth)
        half = 6 + 50 * depth
        x0, x1 = int(max(0, centre - half)), int(min(W, centre + half))
        img[y, x0:x1] = (90, 90, 95)
        c = int(centre)
        img[y, max(0, c - 1) : min(W, c + 1)] = (240, 240, 240)
    return img


def depth_mm(t, np):
    """H x W uint16 millimetres: the road plane below the horizon, 0 (no reading) above it."""
    rows = np.arange(H, dtype=np.float64)
    horizon = H * 0.4
    d = np.where(rows > horizon + 0.5, 1.5 * (H / 2) / np.maximum(rows - horizon, 0.5), 0.0)
    d = np.minimum(d, 60.0)
    mm = np.repeat((d * 1000).astype(np.uint16)[:, None], W, axis=1)
    mm[rows <= horizon] = 0
    return mm


def labels(t, np):
    """H x W uint8 robot class ids: 3 sky, 7 road, 9 grass, 26 a car box that moves."""
    ids = np.full((H, W), 9, np.uint8)
    horizon = int(H * 0.4)
    ids[:horizon] = 3
    ids[horizon:, W // 4 : 3 * W // 4] = 7
    x = int(W / 2 + 30 * steer(t))
    ids[horizon + 5 : horizon + 15, max(0, x - 6) : x + 6] = 26
    return ids


def typestore():
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    types = {}
    types.update(get_types_from_msg(ACKERMANN_DRIVE, "ackermann_msgs/msg/AckermannDrive"))
    types.update(get_types_from_msg(ACKERMANN_DRIVE_STAMPED, "ackermann_msgs/msg/AckermannDriveStamped"))
    ts.register(types)
    return ts


def write_drive_a(out, ts, np):
    from rosbags.rosbag2 import StoragePlugin, Writer

    T = ts.types
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    Image = T["sensor_msgs/msg/Image"]
    Twist, Vector3 = T["geometry_msgs/msg/Twist"], T["geometry_msgs/msg/Vector3"]
    Drive, DriveStamped = T["ackermann_msgs/msg/AckermannDrive"], T["ackermann_msgs/msg/AckermannDriveStamped"]

    def header(t, frame="camera"):
        s, n = stamp(t)
        return Header(stamp=Time(sec=s, nanosec=n), frame_id=frame)

    def image(t, enc, data, step):
        return Image(
            header=header(t), height=H, width=W, encoding=enc, is_bigendian=0, step=step,
            data=np.frombuffer(data.tobytes(), np.uint8),
        )

    counts = {}
    with Writer(out / "drive_a", version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {
            "/camera/image_raw": w.add_connection("/camera/image_raw", "sensor_msgs/msg/Image", typestore=ts),
            "/camera/image_bgr": w.add_connection("/camera/image_bgr", "sensor_msgs/msg/Image", typestore=ts),
            "/camera/depth": w.add_connection("/camera/depth", "sensor_msgs/msg/Image", typestore=ts),
            "/camera/depth_m": w.add_connection("/camera/depth_m", "sensor_msgs/msg/Image", typestore=ts),
            "/cmd_vel": w.add_connection("/cmd_vel", "geometry_msgs/msg/Twist", typestore=ts),
            "/ackermann_cmd": w.add_connection(
                "/ackermann_cmd", "ackermann_msgs/msg/AckermannDriveStamped", typestore=ts
            ),
        }
        msgs = []
        for t in times(20):
            msgs.append((t, "/camera/image_raw", image(t, "rgb8", scene(t, np), W * 3), True))
        for t in times(15):
            msgs.append((t, "/camera/image_bgr", image(t, "bgr8", scene(t, np)[:, :, ::-1].copy(), W * 3), True))
        for t in times(10):
            msgs.append((t, "/camera/depth", image(t, "16UC1", depth_mm(t, np).astype("<u2"), W * 2), True))
            m = depth_mm(t, np).astype(np.float32) / 1000.0
            m[m == 0] = np.nan
            msgs.append((t, "/camera/depth_m", image(t, "32FC1", m.astype("<f4"), W * 4), True))
        for t in times(30):
            if GAP_START <= t < GAP_END:
                continue
            v = 3.0
            wz = v * math.tan(MAX_STEER * steer(t)) / WHEELBASE
            msgs.append((t, "/cmd_vel", Twist(linear=Vector3(x=v, y=0.0, z=0.0), angular=Vector3(x=0.0, y=0.0, z=wz)), True))
        for i, t in enumerate(times(50)):
            delta = 0.9 if CLAMP_START <= t < CLAMP_END else MAX_STEER * steer(t)
            d = Drive(steering_angle=delta, steering_angle_velocity=0.0, speed=3.0, acceleration=0.0, jerk=0.0)
            msgs.append((t, "/ackermann_cmd", DriveStamped(header=header(t, "base_link"), drive=d), i % 3 != 2))
        msgs.sort(key=lambda m: (m[0], m[1]))
        for t, topic, msg, little in msgs:
            conn = conns[topic]
            data = ts.serialize_cdr(msg, conn.msgtype, little_endian=little)
            w.write(conn, ns(t), bytes(data))
            counts[topic] = counts.get(topic, 0) + 1
    return counts


def msgdef(ts, typename):
    text, _ = ts.generate_msgdef(typename, ros_version=2)
    return text


def write_drive_b(out, ts, np):
    from mcap_ros2.writer import Writer
    from PIL import Image as PILImage

    counts = {}
    with open(out / "drive_b.mcap", "wb") as f:
        w = Writer(f)
        s_img = w.register_msgdef("sensor_msgs/msg/CompressedImage", msgdef(ts, "sensor_msgs/msg/CompressedImage"))
        s_lab = w.register_msgdef("sensor_msgs/msg/Image", msgdef(ts, "sensor_msgs/msg/Image"))
        s_cmd = w.register_msgdef("geometry_msgs/msg/TwistStamped", msgdef(ts, "geometry_msgs/msg/TwistStamped"))

        def header(t):
            s, n = stamp(t)
            return {"stamp": {"sec": s, "nanosec": n}, "frame_id": "camera"}

        msgs = []
        for t in times(20):
            buf = io.BytesIO()
            PILImage.fromarray(scene(t, np)).save(buf, format="JPEG", quality=90)
            msgs.append((t, "/camera/image/compressed", s_img, {"header": header(t), "format": "rgb8; jpeg compressed bgr8", "data": buf.getvalue()}))
        for t in times(10):
            ids = labels(t, np)
            msgs.append((t, "/semantic", s_lab, {
                "header": header(t), "height": H, "width": W, "encoding": "mono8", "is_bigendian": 0,
                "step": W, "data": ids.tobytes(),
            }))
        for t in times(25):
            v = 3.0
            wz = v * math.tan(MAX_STEER * steer(t)) / WHEELBASE
            msgs.append((t, "/cmd_vel_stamped", s_cmd, {
                "header": header(t), "twist": {"linear": {"x": v, "y": 0.0, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": wz}},
            }))
        msgs.sort(key=lambda m: (m[0], m[1]))
        for t, topic, schema, msg in msgs:
            w.write_message(topic, schema, msg, log_time=ns(t), publish_time=ns(t))
            counts[topic] = counts.get(topic, 0) + 1
        w.finish()
    return counts


def idl(name, body, deps=()):
    pkg, _, ty = name.split("/")
    parts = [f"{IDL_SEP}\nIDL: {name}\nmodule {pkg} {{ module msg {{ struct {ty} {{ {body} }}; }}; }};"]
    parts.extend(deps)
    return "\n".join(parts)


def plain_writer(f):
    from mcap.writer import Writer

    w = Writer(f)
    w.start(profile="ros2", library="fil write_ros2_bags.py")
    return w


def write_drive_idl(out, ts, np):
    T = ts.types
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    Image = T["sensor_msgs/msg/Image"]
    Twist, Vector3 = T["geometry_msgs/msg/Twist"], T["geometry_msgs/msg/Vector3"]
    vec3 = idl("geometry_msgs/msg/Vector3", "double x; double y; double z;")
    twist_idl = idl("geometry_msgs/msg/Twist", "geometry_msgs::msg::Vector3 linear; geometry_msgs::msg::Vector3 angular;", [vec3])
    time_idl = idl("builtin_interfaces/msg/Time", "int32 sec; uint32 nanosec;")
    header_idl = idl("std_msgs/msg/Header", "builtin_interfaces::msg::Time stamp; string frame_id;", [time_idl])
    image_idl = idl(
        "sensor_msgs/msg/Image",
        "std_msgs::msg::Header header; uint32 height; uint32 width; string encoding; uint8 is_bigendian; uint32 step; sequence<uint8> data;",
        [header_idl],
    )
    counts = {}
    with open(out / "drive_idl.mcap", "wb") as f:
        w = plain_writer(f)
        s_img = w.register_schema("sensor_msgs/msg/Image", "ros2idl", image_idl.encode())
        s_cmd = w.register_schema("geometry_msgs/msg/Twist", "ros2idl", twist_idl.encode())
        c_img = w.register_channel("/camera/image_raw", "cdr", s_img)
        c_cmd = w.register_channel("/cmd_vel", "cdr", s_cmd)
        msgs = []
        for t in times(20):
            s, n = stamp(t)
            m = Image(header=Header(stamp=Time(sec=s, nanosec=n), frame_id="camera"), height=H, width=W,
                      encoding="rgb8", is_bigendian=0, step=W * 3, data=np.frombuffer(scene(t, np).tobytes(), np.uint8))
            msgs.append((t, c_img, bytes(ts.serialize_cdr(m, "sensor_msgs/msg/Image", little_endian=False)), "/camera/image_raw"))
        for t in times(30):
            v = 3.0
            wz = v * math.tan(MAX_STEER * steer(t)) / WHEELBASE
            m = Twist(linear=Vector3(x=v, y=0.0, z=0.0), angular=Vector3(x=0.0, y=0.0, z=wz))
            msgs.append((t, c_cmd, bytes(ts.serialize_cdr(m, "geometry_msgs/msg/Twist")), "/cmd_vel"))
        msgs.sort(key=lambda m: (m[0], m[1]))
        for seq, (t, ch, data, topic) in enumerate(msgs):
            w.add_message(ch, log_time=ns(t), data=data, publish_time=ns(t), sequence=seq)
            counts[topic] = counts.get(topic, 0) + 1
        w.finish()
    return counts


def write_bad(out, ts, np):
    bad = out / "bad"
    bad.mkdir()
    whole = (out / "drive_b.mcap").read_bytes()
    (bad / "truncated.mcap").write_bytes(whole[: len(whole) * 6 // 10])

    T = ts.types
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    Image = T["sensor_msgs/msg/Image"]
    Twist, Vector3 = T["geometry_msgs/msg/Twist"], T["geometry_msgs/msg/Vector3"]

    def write(name, encoding, corrupt_index):
        with open(bad / name, "wb") as f:
            w = plain_writer(f)
            s_img = w.register_schema("sensor_msgs/msg/Image", "ros2msg", msgdef(ts, "sensor_msgs/msg/Image").encode())
            s_cmd = w.register_schema("geometry_msgs/msg/Twist", "ros2msg", msgdef(ts, "geometry_msgs/msg/Twist").encode())
            c_img = w.register_channel("/camera/image_raw", "cdr", s_img)
            c_cmd = w.register_channel("/cmd_vel", "cdr", s_cmd)
            seq = 0
            for i, t in enumerate(times(10, end=1.0)):
                s, n = stamp(t)
                m = Image(header=Header(stamp=Time(sec=s, nanosec=n), frame_id="camera"), height=H, width=W,
                          encoding=encoding, is_bigendian=0, step=W * 3,
                          data=np.frombuffer(scene(t, np).tobytes(), np.uint8))
                data = bytes(ts.serialize_cdr(m, "sensor_msgs/msg/Image"))
                if i == corrupt_index:
                    # height becomes 2^31 - 1 and the payload is cut short inside its fields.
                    data = data[:4] + data[4:24] + b"\xff\xff\xff\x7f" + data[28:60]
                w.add_message(c_img, log_time=ns(t), data=data, publish_time=ns(t), sequence=seq)
                seq += 1
                cmd = Twist(linear=Vector3(x=3.0, y=0.0, z=0.0), angular=Vector3(x=0.0, y=0.0, z=0.0))
                w.add_message(c_cmd, log_time=ns(t), data=bytes(ts.serialize_cdr(cmd, "geometry_msgs/msg/Twist")),
                              publish_time=ns(t), sequence=seq)
                seq += 1
            w.finish()

    write("corrupt_cdr.mcap", "rgb8", 4)
    write("unsupported.mcap", "bayer_rggb8", None)


def main(argv):
    if len(argv) != 2 or argv[1] in ("-h", "--help"):
        print(__doc__)
        return 0 if len(argv) == 2 else 2
    try:
        import numpy as np
    except ImportError as e:
        print(f"missing package: {e}; pip install rosbags mcap-ros2-support mcap numpy pillow", file=sys.stderr)
        return 3
    out = Path(argv[1])
    out.mkdir(parents=True)
    ts = typestore()
    manifest = {
        "t0_ns": T0,
        "duration_s": DURATION,
        "gap_s": [GAP_START, GAP_END],
        "clamp_s": [CLAMP_START, CLAMP_END],
        "size": [H, W],
        "bags": {
            "drive_a": write_drive_a(out, ts, np),
            "drive_b.mcap": write_drive_b(out, ts, np),
            "drive_idl.mcap": write_drive_idl(out, ts, np),
        },
    }
    (out / "classes.json").write_text(json.dumps({"3": 11, "7": 1, "9": 9, "26": 14, "*": 0}))
    write_bad(out, ts, np)
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1, sort_keys=True))
    print(json.dumps(manifest, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
