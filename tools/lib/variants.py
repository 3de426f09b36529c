"""Variants of a launch file on a private bus: what tests and benchmarks run on.

A variant gets its own router port and ROS namespace, so it never hears another run on the machine
(a demo, another test), and its own recording folder.
"""

from __future__ import annotations

import socket
import tomllib
from pathlib import Path
from typing import Any

import tomli_w

from shared.config import DEFAULT_CONFIG


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def merge_sections(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """Merge sections; a key given inside a section replaces the old value whole."""
    for section, values in over.items():
        base.setdefault(section, {}).update(values)
    return base


def write_variant(directory: Path, overrides: dict[str, Any] | None = None, name: str = "variant.toml",
                  base: Path = DEFAULT_CONFIG) -> Path:
    data = tomllib.loads(base.read_text())
    port = free_port()
    merge_sections(data, {
        "bus": {"connect": [f"tcp/127.0.0.1:{port}"], "router_listen": [f"tcp/127.0.0.1:{port}"],
                "namespace": f"/run{port}", "wait_timeout_s": 30.0},
        "recorder": {"directory": str(directory / "recordings")},
    })
    merge_sections(data, overrides or {})
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / name
    path.write_bytes(tomli_w.dumps(data).encode())
    return path
