"""The Python stage runtime: the Rust runtime's contract (``cgfm_stage::run``) on top of
iceoryx2's Python bindings.

A stage declares the channels it reads (``inputs``) and writes (``outputs``); the runtime
opens them with exactly the service settings the Rust bus uses, hands every input to
``handle(msg, out)``, calls ``tick(now_s, out)`` at ``CGFM_RATE_HZ``, publishes a
``status/heartbeat`` every ``CGFM_HEARTBEAT_MS`` with the counters ``ctl status`` shows,
and stops on SIGTERM/SIGINT, on the launcher's ``Shutdown`` event, when ``done()`` says
so, or when its parent (the launcher) dies. ``BadInput`` raised by ``handle``/``tick``,
and messages that do not decode, are counted as ``rejected_inputs`` and skipped; any
other exception stops the stage with exit code 1.
"""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import sys
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import iceoryx2 as iox2

from . import _native
from .frames import GridView, OccupancyGrid, RgbdFrame, RgbdView

log = logging.getLogger("cgfm.stage")

RGBD = "sensor/rgbd"
OCCUPANCY = "map/occupancy"
HEARTBEAT = "status/heartbeat"
LAUNCHER_EVENTS = "launcher/events"

# The bus crate's limits (crates/bus/src/lib.rs, message.rs): services must be opened
# with the same settings as the Rust side or iceoryx2 refuses the mismatch.
MAX_PUBLISHERS = 8
MAX_SUBSCRIBERS = 8
MAX_HEARTBEAT_PUBLISHERS = 64
MAX_NODES = 80
LATEST_ONLY_MESSAGE_BUFFER = 4
INITIAL_SLICE_BYTES = 4096
RATE_WINDOW_S = 2.0
MAX_FRAME_AGE_S = 60.0

CHANNELS: dict[str, Any] = _native.channels()
TYPE_OF_CHANNEL: dict[str, str] = {name: info["type_name"] for name, info in CHANNELS.items()}


class StageError(Exception):
    """A stage cannot go on (bad options, a port that cannot open, a failing stage)."""


class BadInput(Exception):
    """Raised by ``handle``/``tick`` to refuse one input; counted, the stage goes on."""


@dataclass
class Options:
    """What the launcher tells a stage, from the same environment variables as Rust's
    ``StageOptions::from_env``."""

    domain: str
    name: str
    rate_hz: float
    heartbeat_interval_s: float

    @staticmethod
    def from_env(default_name: str, default_rate_hz: float) -> Options:
        domain = os.environ.get("CGFM_DOMAIN", "cgfm")
        name = os.environ.get("CGFM_STAGE", default_name)
        for key, value in (("CGFM_DOMAIN", domain), ("CGFM_STAGE", name)):
            ok = 0 < len(value) <= 64 and all(c.isascii() and (c.isalnum() or c in "-_") for c in value)
            if not ok:
                raise StageError(f"{key}: `{value}`: use 1 to 64 ASCII letters, digits, '-' or '_'")
        text = os.environ.get("CGFM_RATE_HZ")
        try:
            rate_hz = default_rate_hz if text is None else float(text)
        except ValueError:
            raise StageError(f"CGFM_RATE_HZ: `{text}` is not a number") from None
        if not (0.0 < rate_hz <= 10_000.0):
            raise StageError(f"CGFM_RATE_HZ: {rate_hz} must be in (0, 10000]")
        text = os.environ.get("CGFM_HEARTBEAT_MS")
        try:
            heartbeat_ms = 100 if text is None else int(text.strip())
        except ValueError:
            heartbeat_ms = 0
        if not 1 <= heartbeat_ms <= 60_000:
            raise StageError(f"CGFM_HEARTBEAT_MS: `{text}` must be an integer in 1..=60000")
        if os.environ.get("CGFM_HEAP_RESERVE_MIB") is not None:
            raise StageError(
                "CGFM_HEAP_RESERVE_MIB: a graph file's heap_reserve_mib reserves glibc's heap of a"
                " Rust stage; a Python stage cannot keep CPython's heap that way: remove the key"
                " from this stage"
            )
        return Options(domain, name, rate_hz, heartbeat_ms / 1000.0)


@dataclass
class Input:
    """One input. Variable messages carry ``type_name``, the decoded ``value`` and the
    enveloped ``bytes``; frames carry ``frame`` (an ``RgbdView`` over shared memory, valid
    during ``handle`` only) and grids ``grid``."""

    channel: str
    type_name: str | None = None
    value: Any = None
    bytes: bytes | None = None
    frame: RgbdView | None = None
    grid: GridView | None = None


def channel_info(channel: str) -> tuple[bool, int, int]:
    """``(lossless, queue_len, max_block_ms)`` of a variable-message channel."""
    info = CHANNELS.get(channel)
    if info is None:
        known = ", ".join(sorted([*CHANNELS, RGBD, OCCUPANCY]))
        raise StageError(f"unknown channel `{channel}`; known: {known}")
    return bool(info["lossless"]), int(info["queue_len"]), int(info["max_block_ms"])


def iceoryx_config() -> Any:
    """The configuration every cgfm process uses (``cgfm_bus::config``): no machine-wide
    dead-node sweeps on node creation/destruction (the launcher cleans per domain)."""
    config = iox2.config.default()
    node = config.global_cfg.node
    node.cleanup_dead_nodes_on_creation = False
    node.cleanup_dead_nodes_on_destruction = False
    return config


class _Channel:
    """Both iceoryx2 services of one channel: data (publish-subscribe) and wake-up (event)."""

    def __init__(self, node: Any, domain: str, channel: str) -> None:
        self.channel = channel
        self.service_name = f"{domain}/{channel}"
        name = iox2.ServiceName.new(self.service_name)
        self.fixed: type[ctypes.Structure] | None = {RGBD: RgbdFrame, OCCUPANCY: OccupancyGrid}.get(channel)
        builder = node.service_builder(name)
        if self.fixed is not None:
            self.lossless, self.buffer = False, 1
            pubsub = builder.publish_subscribe(self.fixed)
        else:
            self.lossless, queue_len, _ = channel_info(channel)
            self.buffer = max(queue_len, 1) if self.lossless else LATEST_ONLY_MESSAGE_BUFFER
            pubsub = builder.publish_subscribe(iox2.Slice[ctypes.c_uint8])
        max_publishers = MAX_HEARTBEAT_PUBLISHERS if channel == HEARTBEAT else MAX_PUBLISHERS
        self.data = (
            pubsub.enable_safe_overflow(not self.lossless)
            .subscriber_max_buffer_size(self.buffer)
            .subscriber_max_borrowed_samples(2)
            .history_size(0)
            .max_publishers(max_publishers)
            .max_subscribers(MAX_SUBSCRIBERS)
            .max_nodes(MAX_NODES)
            .open_or_create()
        )
        self.wakeup = (
            node.service_builder(name)
            .event()
            .max_notifiers(MAX_HEARTBEAT_PUBLISHERS)
            .max_listeners(MAX_SUBSCRIBERS)
            .max_nodes(MAX_NODES)
            .open_or_create()
        )


class Reader:
    """A subscriber and its wake-up listener."""

    def __init__(self, port: _Channel) -> None:
        self.port = port
        self.subscriber = port.data.subscriber_builder().buffer_size(port.buffer).create()
        self.listener = port.wakeup.listener_builder().create()

    def drain_wakeups(self) -> None:
        self.listener.try_wait()

    def receive(self) -> Any:
        """The next sample, or None."""
        return self.subscriber.receive()


class Writer:
    """A publisher and its wake-up notifier."""

    def __init__(self, port: _Channel) -> None:
        self.port = port
        builder = port.data.publisher_builder()
        if port.fixed is None:
            builder = builder.initial_max_slice_len(INITIAL_SLICE_BYTES).allocation_strategy(
                iox2.AllocationStrategy.PowerOfTwo
            )
        # No bounded-blocking handler in the Python bindings: a lossless send to a full
        # reader is dropped for that reader at once (never blocks, never hangs).
        builder = builder.backpressure_strategy(iox2.BackpressureStrategy.DiscardData)
        self.publisher = builder.create()
        self.notifier = port.wakeup.notifier_builder().create()

    def send_bytes(self, data: bytes) -> None:
        sample = self.publisher.loan_slice_uninit(len(data))
        ctypes.memmove(sample.payload_ptr, data, len(data))
        sample.assume_init().send()
        self.notifier.notify()

    def send_fixed(self, fill: Callable[[Any], None]) -> None:
        assert self.port.fixed is not None
        sample = self.publisher.loan_uninit()
        size = ctypes.sizeof(self.port.fixed)
        ctypes.memset(sample.payload_ptr, 0, size)
        view: Any
        if self.port.fixed is RgbdFrame:
            view = _writable_rgbd(sample.payload_ptr)
        else:
            view = _writable_grid(sample.payload_ptr)
        fill(view)
        sample.assume_init().send()
        self.notifier.notify()


class _WritableRgbd:
    """A frame being written: ``header`` (ctypes) and ``resize(w, h)`` → ``rgb``, ``depth_m``."""

    def __init__(self, address: int) -> None:
        self._address = address
        self.header = RgbdFrame.from_address(address).header
        self.view: RgbdView | None = None

    def resize(self, width: int, height: int) -> RgbdView:
        self.header.width, self.header.height = width, height
        self.view = RgbdView.from_address(self, self._address)
        return self.view


def _writable_rgbd(address: int) -> _WritableRgbd:
    return _WritableRgbd(address)


def _writable_grid(address: int) -> Any:
    return OccupancyGrid.from_address(address)


class _RateWindow:
    def __init__(self) -> None:
        self.samples: deque[tuple[float, int]] = deque()

    def rate_hz(self, now: float, total: int) -> float:
        self.samples.append((now, total))
        while len(self.samples) > 1 and self.samples[1][0] <= now - RATE_WINDOW_S:
            self.samples.popleft()
        then, total_then = self.samples[0]
        elapsed = now - then
        return 0.0 if elapsed < 1e-3 else max(total - total_then, 0) / elapsed


class Outbox:
    """Where a stage puts what it produces."""

    def __init__(self, runtime: _Runtime) -> None:
        self._runtime = runtime

    def publish(self, channel: str, value: Any) -> None:
        """Encodes ``value`` as the channel's message type and publishes it."""
        type_name = TYPE_OF_CHANNEL.get(channel)
        if type_name is None:
            raise StageError(f"`{channel}` carries no variable message")
        self.publish_bytes(channel, _native.encode(type_name, value))

    def publish_bytes(self, channel: str, data: bytes) -> None:
        """Publishes already-enveloped bytes (e.g. an input, relayed unchanged)."""
        writer = self._runtime.writer(channel)
        writer.send_bytes(data)
        self._runtime.published(channel)

    def frame(self, fill: Callable[[Any], None]) -> None:
        """Loans a zeroed ``sensor/rgbd`` sample, lets ``fill`` write it, publishes it."""
        self._runtime.writer(RGBD).send_fixed(fill)
        self._runtime.published(RGBD)

    def grid(self, fill: Callable[[Any], None]) -> None:
        """As ``frame`` for ``map/occupancy`` (``fill`` gets the ctypes ``OccupancyGrid``)."""
        self._runtime.writer(OCCUPANCY).send_fixed(fill)
        self._runtime.published(OCCUPANCY)


class Stage:
    """Subclass and override what the stage needs; state lives in fields."""

    #: Channels the stage reads, e.g. ``["perception/detections"]``.
    inputs: Sequence[str] = ()
    #: Channels the stage writes.
    outputs: Sequence[str] = ()

    def handle(self, msg: Input, out: Outbox) -> None:
        """One input message."""

    def tick(self, now_s: float, out: Outbox) -> None:
        """Called at the stage's rate; ``now_s`` is the time since the stage started."""

    def gauges(self) -> dict[str, float]:
        """Stage-specific values for the heartbeat (``ctl status --json`` shows them)."""
        return {}

    def peer_restarted(self, peer: str, out: Outbox) -> None:
        """Another stage of the graph was (re)started."""

    def done(self) -> bool:
        """True when the stage has nothing more to do; asked after every input and tick."""
        return False

    def finish(self) -> None:
        """Called once after a clean stop."""


class _Runtime:
    def __init__(self, stage: Stage, options: Options) -> None:
        self.stage = stage
        self.options = options
        self.started = time.monotonic()
        node_name = f"{options.domain}/{options.name}"
        self.node = (
            iox2.NodeBuilder.new()
            .name(iox2.NodeName.new(node_name))
            .config(iceoryx_config())
            .signal_handling_mode(iox2.SignalHandlingMode.HandleTerminationRequests)
            .create(iox2.ServiceType.Ipc)
        )
        self.ports: dict[str, _Channel] = {}
        self.heartbeat = Writer(self._port(HEARTBEAT))
        self.events = Reader(self._port(LAUNCHER_EVENTS))
        self.inputs = list(stage.inputs)
        self.outputs = list(stage.outputs)
        self.readers = [Reader(self._port(c)) for c in self.inputs]
        self.writers = {c: Writer(self._port(c)) for c in self.outputs}
        self.counters = {
            "ticks": 0,
            "messages_in": 0,
            "messages_out": 0,
            "undelivered": 0,
            "rejected_inputs": 0,
            "requests_served": 0,
        }
        self.in_counts = [0] * len(self.inputs)
        self.out_counts = {c: 0 for c in self.outputs}
        self.last_latency_ms: float | None = None
        self.last_frame_age_ms: float | None = None
        self.beat_seq = 0
        self.handled_rate = _RateWindow()
        self.channel_rates = [_RateWindow() for _ in self.inputs + self.outputs]
        self.outbox = Outbox(self)
        self.parent = os.getppid()

    def _port(self, channel: str) -> _Channel:
        if channel not in self.ports:
            self.ports[channel] = _Channel(self.node, self.options.domain, channel)
        return self.ports[channel]

    def writer(self, channel: str) -> Writer:
        writer = self.writers.get(channel)
        if writer is None:
            raise StageError(
                f"{self.options.name}: publishes on `{channel}`, which is not in its outputs"
            )
        return writer

    def published(self, channel: str) -> None:
        self.counters["messages_out"] += 1
        self.out_counts[channel] += 1

    def beat(self) -> None:
        now = time.monotonic()
        self.beat_seq += 1
        channels = []
        rates = iter(self.channel_rates)
        for channel, count in zip(self.inputs, self.in_counts):
            channels.append(self._activity(channel, "in", count, next(rates), now))
        for channel in self.outputs:
            count = self.out_counts[channel]
            channels.append(self._activity(channel, "out", count, next(rates), now))
        heartbeat = {
            "stage": self.options.name,
            "pid": os.getpid(),
            "seq": self.beat_seq,
            "uptime_ms": int((now - self.started) * 1000),
            "counters": dict(self.counters),
            "rate_hz": self.handled_rate.rate_hz(now, self.counters["messages_in"]),
            "last_latency_ms": self.last_latency_ms,
            "last_frame_age_ms": self.last_frame_age_ms,
            "channels": channels,
            "gauges": [(k, float(v)) for k, v in self.stage.gauges().items()],
        }
        self.heartbeat.send_bytes(_native.encode("Heartbeat", heartbeat))

    @staticmethod
    def _activity(channel: str, direction: str, count: int, window: _RateWindow, now: float) -> dict[str, Any]:
        lossless = channel not in (RGBD, OCCUPANCY) and channel_info(channel)[0]
        return {
            "channel": channel,
            "direction": direction,
            "lossless": lossless,
            "messages": count,
            "rate_hz": window.rate_hz(now, count),
        }

    def _timed(self, call: Callable[[], None]) -> None:
        started = time.monotonic()
        try:
            call()
        except BadInput as error:
            self.counters["rejected_inputs"] += 1
            log.warning("%s: rejected input: %s", self.options.name, error)
        finally:
            self.last_latency_ms = (time.monotonic() - started) * 1000.0

    def on_input(self, index: int) -> None:
        reader = self.readers[index]
        channel = self.inputs[index]
        reader.drain_wakeups()
        if reader.port.fixed is not None:
            # Release each stale sample before taking the next: the subscriber lends two,
            # and the stage may still hold the previous frame's view.
            latest = reader.receive()
            while latest is not None and reader.subscriber.has_samples():
                latest.delete()
                latest = reader.receive()
            if latest is None:
                return
            self.in_counts[index] += 1
            self.counters["messages_in"] += 1
            try:
                if channel == RGBD:
                    frame = RgbdView.from_address(latest, latest.payload_ptr)
                    stamp_ns = frame.stamp_ns
                    age_s = time.clock_gettime_ns(time.CLOCK_MONOTONIC) - stamp_ns
                    ok = stamp_ns > 0 and 0 <= age_s < MAX_FRAME_AGE_S * 1e9
                    self.last_frame_age_ms = age_s / 1e6 if ok else None
                    msg = Input(channel, frame=frame)
                else:
                    msg = Input(channel, grid=GridView.from_address(latest, latest.payload_ptr))
            except ValueError as error:
                self.counters["rejected_inputs"] += 1
                log.warning("%s: rejected input on %s: %s", self.options.name, channel, error)
                return
            self._timed(lambda: self.stage.handle(msg, self.outbox))
            return
        type_name = TYPE_OF_CHANNEL[channel]
        while (sample := reader.receive()) is not None:
            data = bytes(sample.payload().as_memory_view())
            sample.delete()
            self.in_counts[index] += 1
            self.counters["messages_in"] += 1
            try:
                _, value = _native.decode(data, type_name)
            except _native.DecodeError as error:
                self.counters["rejected_inputs"] += 1
                log.warning("%s: rejected input on %s: %s", self.options.name, channel, error)
                continue
            msg = Input(channel, type_name, value, data)
            self._timed(lambda: self.stage.handle(msg, self.outbox))
            if self.stage.done():
                return

    def on_events(self) -> bool:
        """Hands launcher events to the stage; False on Shutdown."""
        self.events.drain_wakeups()
        while (sample := self.events.receive()) is not None:
            data = bytes(sample.payload().as_memory_view())
            sample.delete()
            try:
                _, event = _native.decode(data, "LauncherEvent")
            except _native.DecodeError as error:
                log.warning("undecodable launcher event: %s", error)
                continue
            if event == "Shutdown":
                return False
            restarted = event.get("PeerRestarted") if isinstance(event, dict) else None
            if restarted and restarted["stage"] != self.options.name:
                self.stage.peer_restarted(restarted["stage"], self.outbox)
        return True

    def run(self) -> str:
        waitset = iox2.WaitSetBuilder.new().signal_handling_mode(
            iox2.SignalHandlingMode.HandleTerminationRequests
        ).create(iox2.ServiceType.Ipc)
        guards = [waitset.attach_notification(self.events.listener)]
        guards += [waitset.attach_notification(r.listener) for r in self.readers]
        tick_period = 1.0 / self.options.rate_hz
        next_tick = time.monotonic() + tick_period
        next_beat = time.monotonic()
        while True:
            now = time.monotonic()
            if now >= next_beat:
                self.beat()
                next_beat = max(next_beat + self.options.heartbeat_interval_s, now)
            if now >= next_tick:
                self.counters["ticks"] += 1
                self._timed(lambda: self.stage.tick(now - self.started, self.outbox))
                next_tick = max(next_tick + tick_period, now)
                if self.stage.done():
                    return "done"
            if os.getppid() != self.parent:
                return "parent died"
            timeout = max(min(next_tick, next_beat) - time.monotonic(), 0.0)
            ids, result = waitset.wait_and_process_with_timeout(iox2.Duration.from_secs_f64(timeout))
            if result in (iox2.WaitSetRunResult.TerminationRequest, iox2.WaitSetRunResult.Interrupt):
                return "termination signal"
            for attachment in ids:
                if attachment.has_event_from(guards[0]):
                    if not self.on_events():
                        return "launcher shutdown"
                for index, guard in enumerate(guards[1:]):
                    if attachment.has_event_from(guard):
                        self.on_input(index)
                        if self.stage.done():
                            return "done"


def run(stage: Stage, options: Options) -> str:
    """Runs ``stage`` until a stop; returns why it stopped. Exceptions other than
    ``BadInput`` propagate (the caller exits with failure)."""
    runtime = _Runtime(stage, options)
    log.info("%s: stage running (domain %s, %.1f Hz)", options.name, options.domain, options.rate_hz)
    reason = runtime.run()
    log.info("%s: stage stopping (%s)", options.name, reason)
    stage.finish()
    return reason


def run_main(build: Callable[[Options], Stage], default_name: str, default_rate_hz: float = 10.0) -> int:
    """The whole ``main`` of a Python stage: logging to stderr (``CGFM_LOG``), options
    from the environment, ``build`` the stage, run it; returns the exit code."""
    level = os.environ.get("CGFM_LOG", "info").upper()
    logging.basicConfig(
        stream=sys.stderr,
        level=getattr(logging, level, logging.INFO),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    # A dead launcher's SIGKILL comes through PR_SET_PDEATHSIG, set by the launcher when
    # it spawns any stage; SIGTERM is handled by iceoryx2's wait set (a clean stop).
    signal.signal(signal.SIGPIPE, signal.SIG_DFL)
    try:
        options = Options.from_env(default_name, default_rate_hz)
        run(build(options), options)
    except KeyboardInterrupt:
        return 0
    except Exception as error:  # noqa: BLE001 - the edge: report and fail
        log.error("%s: %s: %s", default_name, type(error).__name__, error)
        return 1
    return 0
