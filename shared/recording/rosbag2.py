"""rosbag2's metadata of a recording: the BagMetadata (version 9) rosbag2's MCAP plugin reads from
a file's `rosbag2` metadata record and from a bag directory's metadata.yaml, and the QoS profile
each channel offers (`offered_qos_profiles`), written as rosbag2 writes them.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

ROSBAG2_METADATA = "rosbag2"             # metadata record rosbag2's MCAP plugin reads (serialized_metadata)
ROSBAG2_VERSION = 9                      # bag metadata version whose QoS policies are strings (Jazzy on)
_INFINITE = {"sec": 9223372036, "nsec": 854775807}   # rmw's RMW_DURATION_INFINITE, as rosbag2 writes it


# --- YAML (no YAML package needed: the shapes are fixed) ----------------------------------------

def _yaml_scalar(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    return json.dumps(str(v))   # a JSON string is a YAML double-quoted scalar


def to_yaml(obj: Any, indent: int = 0) -> str:
    """Block-style YAML of nested dicts, lists and scalars, as yaml-cpp's Dump writes it."""
    pad = " " * indent
    lines: list[str] = []
    if isinstance(obj, dict):
        for k, v in obj.items():
            if isinstance(v, (dict, list)) and v:
                lines.append(f"{pad}{k}:")
                lines.append(to_yaml(v, indent + 2))
            else:
                lines.append(f"{pad}{k}: {'{}' if v == {} else '[]' if v == [] else _yaml_scalar(v)}")
    elif isinstance(obj, list):
        for v in obj:
            if isinstance(v, dict) and v:
                inner = to_yaml(v, indent + 2).splitlines()
                lines.append(f"{pad}- {inner[0].lstrip()}")
                lines.extend(inner[1:])
            else:
                lines.append(f"{pad}- {_yaml_scalar(v)}")
    else:
        lines.append(pad + _yaml_scalar(obj))
    return "\n".join(lines)


def qos_profile() -> dict[str, Any]:
    """The ROS 2 QoS that matches how shared.bus publishes every topic: reliable, BLOCK congestion
    control (rmw_zenoh's mapping of KEEP_ALL), volatile, no deadline or lifespan."""
    return {"history": "keep_all", "depth": 0, "reliability": "reliable", "durability": "volatile",
            "deadline": dict(_INFINITE), "lifespan": dict(_INFINITE), "liveliness": "automatic",
            "liveliness_lease_duration": dict(_INFINITE), "avoid_ros_namespace_conventions": False}


def offered_qos_profiles() -> str:
    """The `offered_qos_profiles` channel metadata: a YAML list of the profiles offered on the topic."""
    return to_yaml([qos_profile()]) + "\n"


# --- bag metadata -------------------------------------------------------------------------------

@dataclass(frozen=True)
class BagFile:
    """One file of a bag, as rosbag2's BagMetadata `files` lists it."""

    path: str              # file name, relative to the bag directory
    start_ns: int          # earliest receipt time in the file
    end_ns: int            # latest receipt time in the file
    message_count: int

    def to_dict(self) -> dict[str, Any]:
        return {"path": self.path, "starting_time": {"nanoseconds_since_epoch": self.start_ns},
                "duration": {"nanoseconds": max(0, self.end_ns - self.start_ns)}, "message_count": self.message_count}


def rosbag2_metadata(topics_info: list[dict[str, Any]], start_ns: int, end_ns: int, message_count: int,
                     file_name: str, compression: str, custom: dict[str, str]) -> str:
    """`serialized_metadata` as rosbag2's MCAP plugin writes it (BagMetadata, version 9), for one file."""
    bag = bag_metadata(topics_info, [BagFile(file_name, start_ns, end_ns, message_count)], compression, custom)
    return to_yaml(bag) + "\n"


def bag_metadata(topics_info: list[dict[str, Any]], files: list[BagFile], compression: str,
                 custom: dict[str, str]) -> dict[str, Any]:
    """rosbag2's BagMetadata (version 9) of a bag made of `files`, with per-topic totals over them:
    what rosbag2's writer puts in each file it closes (then the files so far) and in metadata.yaml."""
    counted = [f for f in files if f.message_count]
    start_ns = min((f.start_ns for f in counted), default=0)
    end_ns = max((f.end_ns for f in counted), default=0)
    message_count = sum(f.message_count for f in files)
    duration = {"nanoseconds": max(0, end_ns - start_ns)}
    starting = {"nanoseconds_since_epoch": start_ns}
    return {
        "version": ROSBAG2_VERSION,
        "storage_identifier": "mcap",
        "duration": duration,
        "starting_time": starting,
        "message_count": message_count,
        "topics_with_message_count": [
            {"topic_metadata": {"name": t["name"], "type": t["type"], "serialization_format": t["encoding"],
                                "offered_qos_profiles": [qos_profile()],
                                "type_description_hash": ""},
             "message_count": t["count"]} for t in topics_info],
        # chunk compression is inside the MCAP file; rosbag2's own compression modes are file/message
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [f.path for f in files],
        "files": [f.to_dict() for f in files],
        "custom_data": custom,
        "ros_distro": "",
    }
