"""cgfm for Python: the wire codec (every message type, the same envelope bytes as
Rust), zero-copy numpy views of ``sensor/rgbd`` frames and ``map/occupancy`` grids, and
``Stage``, the runtime that makes a Python process a stage of a cgfm graph.

See docs/python.md.
"""

from ._native import (
    HEADER_BYTES,
    MAX_BODY_BYTES,
    DecodeError,
    EncodeError,
    channels,
    decode,
    encode,
    message_types,
)
from .frames import (
    OCCUPANCY_GRID_BYTES,
    RGBD_FRAME_BYTES,
    FrameError,
    GridView,
    LayoutMismatch,
    OccupancyGrid,
    RgbdFrame,
    RgbdView,
    pixel_checksum,
)
from .stage import BadInput, Input, Options, Outbox, Stage, StageError, run, run_main

__all__ = [
    "HEADER_BYTES",
    "MAX_BODY_BYTES",
    "DecodeError",
    "EncodeError",
    "decode",
    "encode",
    "message_types",
    "channels",
    "OCCUPANCY_GRID_BYTES",
    "RGBD_FRAME_BYTES",
    "FrameError",
    "GridView",
    "LayoutMismatch",
    "OccupancyGrid",
    "RgbdFrame",
    "RgbdView",
    "pixel_checksum",
    "BadInput",
    "Input",
    "Options",
    "Outbox",
    "Stage",
    "StageError",
    "run",
    "run_main",
]
