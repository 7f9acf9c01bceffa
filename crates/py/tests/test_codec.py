"""The codec and the frame views, in Python (run by scripts/test.sh)."""

from __future__ import annotations

import ctypes

import numpy as np
import pytest

import cgfm

BATCH = {
    "frame_seq": 12,
    "stamp_ns": 34,
    "detections": [],
}


def test_every_message_type_is_listed_with_a_unique_schema_id() -> None:
    types = cgfm.message_types()
    assert len(types) >= 21
    ids = [info["schema_id"] for info in types.values()]
    assert len(set(ids)) == len(ids)
    assert types["DetectionBatch"]["channel"] == "perception/detections"
    assert types["DetectionBatch"]["lossless"]
    assert cgfm.channels()["perception/raw_detections"]["type_name"] == "DetectionBatch"


def test_round_trip_keeps_the_envelope() -> None:
    data = cgfm.encode("DetectionBatch", BATCH)
    assert data[:4] == b"CGFM"
    info = cgfm.message_types()["DetectionBatch"]
    assert int.from_bytes(data[4:6], "little") == info["schema_id"]
    assert int.from_bytes(data[6:8], "little") == info["version"]
    assert int.from_bytes(data[8:12], "little") == len(data) - cgfm.HEADER_BYTES
    assert cgfm.decode(data) == ("DetectionBatch", BATCH)
    assert cgfm.decode(bytearray(data), "DetectionBatch") == ("DetectionBatch", BATCH)
    assert cgfm.decode(memoryview(data)) == ("DetectionBatch", BATCH)


def test_enums_are_names_or_one_key_dicts() -> None:
    assert cgfm.decode(cgfm.encode("LauncherEvent", "Shutdown"))[1] == "Shutdown"
    event = {"PeerRestarted": {"stage": "mapping", "pid": 4, "restarts": 1}}
    assert cgfm.decode(cgfm.encode("LauncherEvent", event))[1] == event


@pytest.mark.parametrize(
    ("mutate", "words"),
    [
        (lambda b: b[:5], "truncated"),
        (lambda b: b"XXXX" + b[4:], "bad magic"),
        (lambda b: b[:6] + b"\x63\x00" + b[8:], "wrong schema version"),
        (lambda b: b + b"\x00", "does not match"),
        (lambda b: b[:4] + b"\xee\x7f" + b[6:], "no message type has schema id"),
    ],
)
def test_malformed_bytes_raise_decode_error_naming_the_problem(mutate, words) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(cgfm.DecodeError, match=words):
        cgfm.decode(mutate(cgfm.encode("DetectionBatch", BATCH)))


def test_wrong_type_is_named() -> None:
    data = cgfm.encode("DetectionBatch", BATCH)
    with pytest.raises(cgfm.DecodeError, match="Odometry: wrong schema"):
        cgfm.decode(data, "Odometry")


def test_values_that_do_not_fit_raise_encode_error_naming_the_type() -> None:
    with pytest.raises(cgfm.EncodeError, match="DetectionBatch"):
        cgfm.encode("DetectionBatch", {"frame_seq": 1})
    with pytest.raises(cgfm.EncodeError, match="Odometry"):
        cgfm.encode("Odometry", {"frame_seq": -1, "subtask_index": 0, "x_m": 0, "y_m": 0, "yaw_rad": 0})
    with pytest.raises(ValueError, match="unknown message type `Nope`"):
        cgfm.encode("Nope", {})


def test_rgbd_view_is_zero_copy_over_the_buffer() -> None:
    buf = bytearray(cgfm.RGBD_FRAME_BYTES)
    frame = cgfm.RgbdFrame.from_buffer(buf)
    frame.header.width, frame.header.height = 640, 480
    frame.header.seq = 9
    view = cgfm.RgbdView.from_buffer(buf)
    assert view.rgb.shape == (480, 640, 3) and view.rgb.dtype == np.uint8
    assert view.depth_m.shape == (480, 640) and view.depth_m.dtype == np.float32
    assert view.seq == 9
    # Writes through the view land in the buffer: no copy was made.
    view.depth_m[479, 639] = 2.5
    offset = cgfm.RgbdFrame.depth_m.offset + 4 * (480 * 640 - 1)
    assert np.frombuffer(buf, np.float32, 1, offset)[0] == 2.5
    assert np.shares_memory(view.rgb, np.frombuffer(buf, np.uint8))
    assert not view.depth_m.flags.owndata


def test_a_lying_frame_header_is_refused() -> None:
    buf = bytearray(cgfm.RGBD_FRAME_BYTES)
    frame = cgfm.RgbdFrame.from_buffer(buf)
    frame.header.width, frame.header.height = 641, 10
    with pytest.raises(cgfm.FrameError, match="641x10"):
        cgfm.RgbdView.from_buffer(buf)
    with pytest.raises(cgfm.FrameError, match="need"):
        cgfm.RgbdView.from_buffer(bytearray(100))


def test_pixel_checksum_matches_the_rust_definition_on_a_small_frame() -> None:
    buf = bytearray(cgfm.RGBD_FRAME_BYTES)
    frame = cgfm.RgbdFrame.from_buffer(buf)
    frame.header.width, frame.header.height = 2, 1
    view = cgfm.RgbdView.from_buffer(buf)
    view.rgb[:] = np.arange(6, dtype=np.uint8).reshape(1, 2, 3)
    view.depth_m[:] = [1.0, 0.5]
    # FNV-1a 64 over (width, height, rgb, depth) little-endian, written out by hand.
    data = (2).to_bytes(4, "little") + (1).to_bytes(4, "little") + bytes(range(6))
    data += np.array([1.0, 0.5], "<f4").tobytes()
    h = 0xCBF29CE484222325
    for byte in data:
        h = ((h ^ byte) * 0x100000001B3) % (1 << 64)
    assert cgfm.pixel_checksum(view) == h


def test_grid_view_is_zero_copy_and_decodes_cells() -> None:
    buf = bytearray(cgfm.OCCUPANCY_GRID_BYTES)
    grid = cgfm.OccupancyGrid.from_buffer(buf)
    grid.header.width, grid.header.height, grid.header.resolution_m = 3, 2, 0.05
    view = cgfm.GridView.from_buffer(buf)
    view.cells[1, 2] = 0x81  # free, explored
    assert buf[cgfm.OccupancyGrid.cells.offset + 5] == 0x81
    assert view.state()[1, 2] == 1 and view.explored()[1, 2]
    assert ctypes.sizeof(cgfm.OccupancyGrid) == cgfm.OCCUPANCY_GRID_BYTES
