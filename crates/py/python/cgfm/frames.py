"""Zero-copy views of the fixed-layout payloads (``sensor/rgbd``, ``map/occupancy``).

The ctypes structures below mirror the Rust ``#[repr(C)]`` types byte for byte; at import
their sizes and field offsets are checked against what the Rust types themselves report
(``_native.fixed_layouts()``), so a layout change on either side fails loudly here
instead of misreading shared memory.

A view never copies pixels: ``RgbdView.rgb`` and ``RgbdView.depth_m`` are numpy arrays
over the sample's memory (or over any writable/readonly buffer given to
``from_buffer``), and they keep the owner of that memory (an iceoryx2 sample) alive.
"""

from __future__ import annotations

import ctypes
from typing import Any

import numpy as np
import numpy.typing as npt

from . import _native

_LAYOUTS = _native.fixed_layouts()
_RGBD = _LAYOUTS["RgbdFrame"]
_GRID = _LAYOUTS["OccupancyGrid"]

MAX_WIDTH: int = _RGBD["max_width"]
MAX_HEIGHT: int = _RGBD["max_height"]
MAX_PIXELS: int = MAX_WIDTH * MAX_HEIGHT
MAX_CELLS_X: int = _GRID["max_width"]
MAX_CELLS_Y: int = _GRID["max_height"]
MAX_CELLS: int = MAX_CELLS_X * MAX_CELLS_Y


class Intrinsics(ctypes.Structure):
    _fields_ = [
        ("fx", ctypes.c_double),
        ("fy", ctypes.c_double),
        ("cx", ctypes.c_double),
        ("cy", ctypes.c_double),
    ]


class RgbdHeader(ctypes.Structure):
    """Everything about a frame except its pixels (``cgfm_wire::sensor::RgbdHeader``)."""

    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("stamp_ns", ctypes.c_uint64),
        ("t_world_camera_xyz_m", ctypes.c_double * 3),
        ("t_world_camera_quat_xyzw", ctypes.c_double * 4),
        ("intrinsics", Intrinsics),
        ("width", ctypes.c_uint32),
        ("height", ctypes.c_uint32),
        ("pixel_checksum", ctypes.c_uint64),
    ]


class RgbdFrame(ctypes.Structure):
    """``cgfm_wire::sensor::RgbdFrame``: the iceoryx2 payload type of ``sensor/rgbd``."""

    _fields_ = [
        ("header", RgbdHeader),
        ("rgb", ctypes.c_uint8 * (3 * MAX_PIXELS)),
        ("depth_m", ctypes.c_float * MAX_PIXELS),
    ]

    @staticmethod
    def type_name() -> str:
        return str(_RGBD["type_name"])


class OccupancyHeader(ctypes.Structure):
    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("stamp_ns", ctypes.c_uint64),
        ("origin_x_m", ctypes.c_double),
        ("origin_y_m", ctypes.c_double),
        ("resolution_m", ctypes.c_double),
        ("width", ctypes.c_uint32),
        ("height", ctypes.c_uint32),
    ]


class OccupancyGrid(ctypes.Structure):
    """``cgfm_wire::map::OccupancyGrid``: the iceoryx2 payload type of ``map/occupancy``."""

    _fields_ = [("header", OccupancyHeader), ("cells", ctypes.c_uint8 * MAX_CELLS)]

    @staticmethod
    def type_name() -> str:
        return str(_GRID["type_name"])


class LayoutMismatch(ImportError):
    """The Python mirror of a Rust payload layout disagrees with the Rust type."""


def _check_layouts() -> None:
    checks = [
        ("RgbdFrame size", ctypes.sizeof(RgbdFrame), _RGBD["size"]),
        ("RgbdFrame align", ctypes.alignment(RgbdFrame), _RGBD["align"]),
        ("RgbdHeader size", ctypes.sizeof(RgbdHeader), _RGBD["header_size"]),
        ("RgbdFrame.rgb offset", RgbdFrame.rgb.offset, _RGBD["rgb_offset"]),
        ("RgbdFrame.depth_m offset", RgbdFrame.depth_m.offset, _RGBD["depth_offset"]),
        ("RgbdHeader.width offset", RgbdHeader.width.offset, _RGBD["width_offset"]),
        ("RgbdHeader.height offset", RgbdHeader.height.offset, _RGBD["height_offset"]),
        (
            "RgbdHeader.pixel_checksum offset",
            RgbdHeader.pixel_checksum.offset,
            _RGBD["checksum_offset"],
        ),
        ("OccupancyGrid size", ctypes.sizeof(OccupancyGrid), _GRID["size"]),
        ("OccupancyGrid align", ctypes.alignment(OccupancyGrid), _GRID["align"]),
        ("OccupancyHeader size", ctypes.sizeof(OccupancyHeader), _GRID["header_size"]),
        ("OccupancyGrid.cells offset", OccupancyGrid.cells.offset, _GRID["cells_offset"]),
        ("OccupancyHeader.width offset", OccupancyHeader.width.offset, _GRID["width_offset"]),
        (
            "OccupancyHeader.height offset",
            OccupancyHeader.height.offset,
            _GRID["height_offset"],
        ),
    ]
    wrong = [f"{what}: Python {py}, Rust {rust}" for what, py, rust in checks if py != rust]
    if wrong:
        raise LayoutMismatch("cgfm payload layouts differ from the Rust types: " + "; ".join(wrong))


_check_layouts()


class FrameError(ValueError):
    """A frame or grid header that cannot be trusted (size outside the buffer)."""


def _buffer_at(owner: Any, address: int, size: int) -> memoryview:
    """A memoryview of ``size`` bytes at ``address`` that keeps ``owner`` alive."""
    array = (ctypes.c_uint8 * size).from_address(address)
    array._cgfm_owner = owner  # type: ignore[attr-defined]
    return memoryview(array).cast("B")


class RgbdView:
    """One RGB-D frame without a copy: ``header`` (ctypes, live), ``rgb`` as
    ``uint8[height, width, 3]`` and ``depth_m`` as ``float32[height, width]``."""

    __slots__ = ("header", "rgb", "depth_m", "_buffer")

    def __init__(self, buffer: memoryview) -> None:
        if buffer.nbytes < _RGBD["size"]:
            raise FrameError(f"RgbdFrame: buffer of {buffer.nbytes} bytes, need {_RGBD['size']}")
        self._buffer = buffer
        if buffer.readonly:
            self.header = RgbdHeader.from_buffer_copy(buffer[: ctypes.sizeof(RgbdHeader)])
        else:
            self.header = RgbdHeader.from_buffer(buffer)
        width, height = self.header.width, self.header.height
        self.rgb: npt.NDArray[np.uint8]
        self.depth_m: npt.NDArray[np.float32]
        self.rgb, self.depth_m = self._arrays(width, height)

    def _arrays(
        self, width: int, height: int
    ) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.float32]]:
        if not (0 < width <= MAX_WIDTH and 0 < height <= MAX_HEIGHT):
            raise FrameError(
                f"RgbdFrame: size {width}x{height} outside 1..={MAX_WIDTH} x 1..={MAX_HEIGHT}"
            )
        pixels = width * height
        rgb = np.frombuffer(self._buffer, np.uint8, 3 * pixels, _RGBD["rgb_offset"])
        depth = np.frombuffer(self._buffer, np.float32, pixels, _RGBD["depth_offset"])
        return rgb.reshape(height, width, 3), depth.reshape(height, width)

    @classmethod
    def from_buffer(cls, buffer: Any) -> RgbdView:
        """A view over any buffer holding one ``RgbdFrame`` (bytes, bytearray, mmap…)."""
        return cls(memoryview(buffer).cast("B"))

    @classmethod
    def from_address(cls, owner: Any, address: int) -> RgbdView:
        """A view over the frame at ``address`` (shared memory) that keeps ``owner``
        (the sample) alive as long as any array of the view lives."""
        return cls(_buffer_at(owner, address, _RGBD["size"]))

    def resize(self, width: int, height: int) -> None:
        """Sets the frame's size (writable views only) and re-lays the arrays."""
        self.header.width, self.header.height = width, height
        self.rgb, self.depth_m = self._arrays(width, height)

    @property
    def seq(self) -> int:
        return int(self.header.seq)

    @property
    def stamp_ns(self) -> int:
        return int(self.header.stamp_ns)

    def t_world_camera(self) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
        """``T_world_camera`` as (translation xyz in metres, quaternion xyzw)."""
        t = tuple(self.header.t_world_camera_xyz_m)
        q = tuple(self.header.t_world_camera_quat_xyzw)
        return (t[0], t[1], t[2]), (q[0], q[1], q[2], q[3])


def pixel_checksum(view: RgbdView) -> int:
    """FNV-1a 64 over size, RGB and depth bytes: ``RgbdFrame::pixel_checksum``.

    Pure Python over the bytes (slow for a full frame: for tests and small frames)."""
    h = 0xCBF29CE484222325
    data = (
        int(view.header.width).to_bytes(4, "little")
        + int(view.header.height).to_bytes(4, "little")
        + view.rgb.tobytes()
        + view.depth_m.astype("<f4").tobytes()
    )
    for byte in data:
        h = ((h ^ byte) * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return h


class GridView:
    """One occupancy grid without a copy: ``header`` and ``cells`` as
    ``uint8[height, width]`` (state in bits 0–1: 0 unknown, 1 free, 2 obstacle; bit 7
    explored)."""

    __slots__ = ("header", "cells", "_buffer")

    def __init__(self, buffer: memoryview) -> None:
        if buffer.nbytes < _GRID["size"]:
            raise FrameError(
                f"OccupancyGrid: buffer of {buffer.nbytes} bytes, need {_GRID['size']}"
            )
        self._buffer = buffer
        if buffer.readonly:
            self.header = OccupancyHeader.from_buffer_copy(
                buffer[: ctypes.sizeof(OccupancyHeader)]
            )
        else:
            self.header = OccupancyHeader.from_buffer(buffer)
        width, height = self.header.width, self.header.height
        if not (0 < width <= MAX_CELLS_X and 0 < height <= MAX_CELLS_Y):
            raise FrameError(
                f"OccupancyGrid: size {width}x{height} outside 1..={MAX_CELLS_X} x 1..={MAX_CELLS_Y}"
            )
        cells = np.frombuffer(buffer, np.uint8, width * height, _GRID["cells_offset"])
        self.cells: npt.NDArray[np.uint8] = cells.reshape(height, width)

    @classmethod
    def from_buffer(cls, buffer: Any) -> GridView:
        return cls(memoryview(buffer).cast("B"))

    @classmethod
    def from_address(cls, owner: Any, address: int) -> GridView:
        return cls(_buffer_at(owner, address, _GRID["size"]))

    @property
    def seq(self) -> int:
        return int(self.header.seq)

    def state(self) -> npt.NDArray[np.uint8]:
        """Cell states (0 unknown, 1 free, 2 obstacle), a new array."""
        return np.bitwise_and(self.cells, np.uint8(0b11))

    def explored(self) -> npt.NDArray[np.bool_]:
        return (self.cells & 0x80) != 0


RGBD_FRAME_BYTES: int = _RGBD["size"]
OCCUPANCY_GRID_BYTES: int = _GRID["size"]
