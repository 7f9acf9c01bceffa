"""A perception stage in Python: ``sensor/rgbd`` frames in, ``perception/detections`` out,
with a pluggable ``detect(frame, hint)``.

Without weights (here, in CI) the detector is ``SimulatedDetector``: it returns the
simulator's own detections for the frame, which the simulator publishes on
``perception/raw_detections`` when started with ``--raw-detections``. The stage pairs each
frame with that batch by ``frame_seq`` and publishes one ``DetectionBatch`` per frame.

A real model replaces ``SimulatedDetector`` with an object whose ``detect`` looks at the
pixels, e.g. (PyTorch, not run here)::

    class TorchDetector:
        def __init__(self) -> None:
            import torch, torchvision
            self.model = torchvision.models.detection.fasterrcnn_resnet50_fpn(weights="DEFAULT").eval()

        def detect(self, frame: cgfm.RgbdView, hint: list | None) -> list[dict]:
            import torch
            rgb = torch.from_numpy(frame.rgb).permute(2, 0, 1).float() / 255  # no copy of the frame
            with torch.no_grad():
                out = self.model([rgb])[0]
            return [lift(frame, box, label, score) for box, label, score in
                    zip(out["boxes"], out["labels"], out["scores"]) if score > 0.5]

where ``lift`` turns a box and the depth under it into a ``Detection`` dict (category,
attributes, score, centroid_world, extent_world_m, feature, view) with the frame's
``T_world_camera`` and intrinsics (``frame.header``). docs/python.md has the fields.

Graph (config/sim.toml plus)::

    [[stage]]
    name = "perception"
    command = ".venv/bin/python"
    args = ["examples/python/perception_stage.py"]
    # and the simulator's stage gets: args = ["--raw-detections"]
"""

from __future__ import annotations

import sys
from typing import Any, Protocol

import cgfm


class Detector(Protocol):
    def detect(self, frame: cgfm.RgbdView, hint: list[Any] | None) -> list[Any]: ...


class SimulatedDetector:
    """Stands in for a model: the simulator's detections for this frame."""

    needs_hint = True

    def detect(self, frame: cgfm.RgbdView, hint: list[Any] | None) -> list[Any]:
        return list(hint or [])


class PerceptionStage(cgfm.Stage):
    outputs = ["perception/detections"]

    def __init__(self, detector: Detector) -> None:
        self.detector = detector
        needs_hint = getattr(detector, "needs_hint", False)
        self.inputs = ["sensor/rgbd", "perception/raw_detections"] if needs_hint else ["sensor/rgbd"]
        self.hints: dict[int, list[Any]] = {}
        self.waiting: cgfm.RgbdView | None = None
        self.published = 0
        self.last_seq: int | None = None

    def handle(self, msg: cgfm.Input, out: cgfm.Outbox) -> None:
        if msg.channel == "perception/raw_detections":
            self.hints[msg.value["frame_seq"]] = msg.value["detections"]
        elif msg.frame is not None:
            # Keeps the sample (and so the shared memory) until its hint arrives.
            self.waiting = msg.frame
        frame = self.waiting
        if frame is None or frame.seq == self.last_seq:
            return
        if "perception/raw_detections" in self.inputs and frame.seq not in self.hints:
            return
        hint = self.hints.pop(frame.seq, None)
        for old in [seq for seq in self.hints if seq < frame.seq]:
            del self.hints[old]
        detections = self.detector.detect(frame, hint)
        out.publish(
            "perception/detections",
            {"frame_seq": frame.seq, "stamp_ns": frame.stamp_ns, "detections": detections},
        )
        self.last_seq = frame.seq
        self.waiting = None
        self.published += 1

    def gauges(self) -> dict[str, float]:
        return {"batches": float(self.published)}


if __name__ == "__main__":
    sys.exit(cgfm.run_main(lambda _options: PerceptionStage(SimulatedDetector()), "perception", 20.0))
