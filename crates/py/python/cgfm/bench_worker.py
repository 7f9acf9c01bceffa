"""The Python subscriber of ``cgfm bench bus --python PY``: the protocol of
``cgfm bench bus-worker`` (prints ``ready``, then one JSON report line) on iceoryx2's
Python bindings, with the same service settings as ``cgfm_bus::bench``.

*Available* is the moment a numpy array over the sample's shared memory exists (no
copy); *read* is after numpy has checked every filler byte.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import sys
import time

import iceoryx2 as iox2
import numpy as np

from .stage import MAX_NODES, iceoryx_config

HEADER_BYTES = 16
END_SEQ = (1 << 64) - 1
BENCH_BUFFER = 4
IDLE_TIMEOUT_S = 5.0


def now_ns() -> int:
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--domain", required=True)
    parser.add_argument("--endpoint", required=True)
    parser.add_argument("--subscribers", type=int, default=1)
    parser.add_argument("--warmup", type=int, default=0)
    args = parser.parse_args(argv)

    node = (
        iox2.NodeBuilder.new()
        .name(iox2.NodeName.new(f"{args.domain}/bench-py-{os.getpid()}"))
        .config(iceoryx_config())
        .create(iox2.ServiceType.Ipc)
    )
    name = iox2.ServiceName.new(f"{args.domain}/{args.endpoint}")
    subscribers = max(args.subscribers, 1)
    service = (
        node.service_builder(name)
        .publish_subscribe(iox2.Slice[ctypes.c_uint8])
        .enable_safe_overflow(True)
        .subscriber_max_buffer_size(BENCH_BUFFER)
        .subscriber_max_borrowed_samples(1)
        .history_size(0)
        .max_publishers(1)
        .max_subscribers(subscribers)
        .max_nodes(MAX_NODES)
        .open_or_create()
    )
    event = (
        node.service_builder(name)
        .event()
        .max_notifiers(1)
        .max_listeners(subscribers)
        .max_nodes(MAX_NODES)
        .open_or_create()
    )
    subscriber = service.subscriber_builder().buffer_size(BENCH_BUFFER).create()
    listener = event.listener_builder().create()
    print("ready", flush=True)

    report: dict[str, object] = {"available_ns": [], "read_ns": [], "corrupt": 0, "ended": False}
    available_all: list[int] = report["available_ns"]  # type: ignore[assignment]
    read_all: list[int] = report["read_ns"]  # type: ignore[assignment]
    corrupt = 0
    last_activity = time.monotonic()
    while True:
        took_any = False
        while (sample := subscriber.receive()) is not None:
            payload = sample.payload()
            length = payload.len()
            view = np.ctypeslib.as_array((ctypes.c_uint8 * length).from_address(payload.as_ptr()))
            available = now_ns()
            if length < HEADER_BYTES:
                sample.delete()
                continue
            head = view[:HEADER_BYTES].view("<u8")
            seq, stamp_ns = int(head[0]), int(head[1])
            intact = not bool(np.any(view[HEADER_BYTES:] != (seq & 0xFF)))
            read = now_ns()
            del view, head
            sample.delete()
            if seq == END_SEQ:
                report["ended"] = True
                report["corrupt"] = corrupt
                print(json.dumps(report), flush=True)
                return 0
            took_any = True
            if seq >= args.warmup:
                corrupt += int(not intact)
                available_all.append(max(available - stamp_ns, 0))
                read_all.append(max(read - stamp_ns, 0))
        if took_any:
            last_activity = time.monotonic()
        elif time.monotonic() - last_activity >= IDLE_TIMEOUT_S:
            report["corrupt"] = corrupt
            print(json.dumps(report), flush=True)
            return 0
        listener.timed_wait(iox2.Duration.from_secs_f64(IDLE_TIMEOUT_S))


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
