"""Test stage: publishes bytes that are not a valid ``DetectionBatch`` on
``perception/detections``, two a second (``CGFM_MALFORMED_COUNT`` in all), to check
that the Rust readers refuse them with a count and go on (tests/python_stage.rs)."""

from __future__ import annotations

import os
import sys

import cgfm


class MalformedDetections(cgfm.Stage):
    outputs = ["perception/detections"]

    def __init__(self, count: int) -> None:
        good = cgfm.encode("DetectionBatch", {"frame_seq": 0, "stamp_ns": 0, "detections": []})
        self.kinds = [
            b"not a cgfm message",  # bad magic
            good[:-1],  # truncated body
            good[:4] + b"\xff\xff" + good[6:],  # unknown schema id
            good[:6] + b"\x09\x00" + good[8:],  # wrong version
        ]
        self.left = count
        self.next_s = 0.5

    def tick(self, now_s: float, out: cgfm.Outbox) -> None:
        if self.left > 0 and now_s >= self.next_s:
            self.left -= 1
            self.next_s = now_s + 0.5
            out.publish_bytes("perception/detections", self.kinds[self.left % len(self.kinds)])

    def gauges(self) -> dict[str, float]:
        return {"malformed_left": float(self.left)}


if __name__ == "__main__":
    count = int(os.environ.get("CGFM_MALFORMED_COUNT", "1000"))
    sys.exit(cgfm.run_main(lambda _o: MalformedDetections(count), "malformed", 10.0))
