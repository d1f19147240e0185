"""A recorded run as a ROS 2 bag of standard message types: ``sdpteam export DIR --rosbag2``
writes ``DIR/rosbag2/`` (the rosbag2 sqlite3 format, written with the ``rosbags`` library;
``ros2 bag play`` and Foxglove read it).

Topics, one message per epoch, stamped (and logged) at the epoch's simulated time, in frame
``world`` (z up):

- ``/robots`` (``geometry_msgs/msg/PoseArray``): each robot's position, its heading as a yaw
  quaternion, in the header's robot order;
- ``/obstacles`` and ``/targets`` (``geometry_msgs/msg/PoseArray``): positions;

A planar run's positions are at z = 0; a 3-D run's (header ``dim`` 3) at their heights.
- ``/certificates`` (``std_msgs/msg/String``): the JSON of world.recording.series (status,
  certified, Fiedler values, thresholds and margins, solve time, contacts).
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

from sdpteam.world.record import BAG_DIR, read_run
from sdpteam.world.recording import series

FRAME = "world"


def export_rosbag2(dir: str | Path, path: str | Path | None = None) -> Path:
    """Write the run directory's log as a ROS 2 bag (module docstring) to ``path`` (default
    DIR/rosbag2, replaced if present); return the bag's directory."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    d = Path(dir)
    header, epochs = read_run(d)
    out = Path(path) if path is not None else d / BAG_DIR
    if out.exists():
        shutil.rmtree(out)
    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    PoseArray, Pose = T["geometry_msgs/msg/PoseArray"], T["geometry_msgs/msg/Pose"]
    Point, Quaternion, String = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"], T["std_msgs/msg/String"]

    D = int(header.get("dim") or 2)  # a robot's row is (*position, heading)

    def poses(rows, with_heading: bool) -> list:
        out = []
        for r in rows or []:
            yaw = float(r[D]) if with_heading and len(r) > D and r[D] is not None else 0.0
            z = float(r[2]) if D == 3 else 0.0
            out.append(Pose(position=Point(x=float(r[0]), y=float(r[1]), z=z),
                            orientation=Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))))
        return out

    with Writer(out, version=8) as w:
        conns = {topic: w.add_connection(topic, kind, typestore=ts) for topic, kind in (
            ("/robots", PoseArray.__msgtype__), ("/obstacles", PoseArray.__msgtype__),
            ("/targets", PoseArray.__msgtype__), ("/certificates", String.__msgtype__))}
        for e in epochs:
            ns = int(round(float(e["t"]) * 1e9))
            head = Header(stamp=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id=FRAME)
            msgs = {"/robots": PoseArray(header=head, poses=poses(e.get("robots"), True)),
                    "/obstacles": PoseArray(header=head, poses=poses(e.get("obstacles"), False)),
                    "/targets": PoseArray(header=head, poses=poses(e.get("targets"), False)),
                    "/certificates": String(data=json.dumps(series(e)))}
            for topic, msg in msgs.items():
                w.write(conns[topic], ns, ts.serialize_cdr(msg, msg.__msgtype__))
    return out
