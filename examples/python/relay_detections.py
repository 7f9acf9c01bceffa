"""A Python stage between the detector and mapping: reads ``DetectionBatch``es from
``perception/raw_detections`` (the simulator's ``--raw-detections``) and publishes each,
decoded and encoded again, on ``perception/detections``.

The bytes it publishes are the bytes it received (the codec round-trips exactly), so a
lock-step demo with this relay in the graph gives the report it gives without it
(tests/python_stage.rs). A real filter would drop or edit ``msg.value["detections"]``.

    [[stage]]
    name = "relay"
    command = "python3"            # the project venv's python (scripts/setup.sh)
    args = ["examples/python/relay_detections.py"]
"""

from __future__ import annotations

import sys

import cgfm


class RelayDetections(cgfm.Stage):
    inputs = ["perception/raw_detections"]
    outputs = ["perception/detections"]

    def __init__(self) -> None:
        self.relayed = 0

    def handle(self, msg: cgfm.Input, out: cgfm.Outbox) -> None:
        out.publish("perception/detections", msg.value)
        self.relayed += 1

    def gauges(self) -> dict[str, float]:
        return {"relayed": float(self.relayed)}


if __name__ == "__main__":
    sys.exit(cgfm.run_main(lambda _options: RelayDetections(), "relay", 20.0))
