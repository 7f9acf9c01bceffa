//! The bus adapter around a [`Stage`]: opens its ports, runs the event loop, counts
//! messages, publishes heartbeats and forwards launcher events.

use std::ops::ControlFlow;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use cgfm_bus::{
    Bus, BusError, BytesPublisher, BytesSubscriber, FramePublisher, FrameSubscriber, LoopExit,
    RequestClient, RequestServer, Wake, Wakeable, event_loop,
};
use cgfm_wire::launcher::LauncherEvent;
use cgfm_wire::map::{OCCUPANCY, OccupancyGrid};
use cgfm_wire::sensor::{RGBD, RgbdFrame};
use cgfm_wire::status::Heartbeat;
use cgfm_wire::{Channel, Message};

use crate::metrics::{Counters, HeartbeatBuilder};
use crate::{StageError, StageOptions};

/// One message handed to [`Stage::handle`]. Frames and grids are borrowed straight from
/// shared memory; variable messages are enveloped bytes to decode with
/// [`cgfm_wire::decode`].
pub enum Input<'a> {
    Frame(&'a RgbdFrame),
    Grid(&'a OccupancyGrid),
    Message { channel: Channel, bytes: &'a [u8] },
}

/// Where a stage puts what it produces. The bus implements it; tests and the in-process
/// mode can implement it over plain memory.
pub trait Outbox {
    /// Fills the next `sensor/rgbd` frame in place and publishes it.
    fn frame(&mut self, write: &mut dyn FnMut(&mut RgbdFrame)) -> Result<(), StageError>;
    /// Fills the next `map/occupancy` grid in place and publishes it.
    fn grid(&mut self, write: &mut dyn FnMut(&mut OccupancyGrid)) -> Result<(), StageError>;
    /// Publishes an enveloped message on `channel`.
    fn bytes(&mut self, channel: Channel, bytes: &[u8]) -> Result<(), StageError>;
    /// Sends `request` to the servers of `service` (declared in [`Stage::clients`]) and
    /// waits at most `timeout` for the answer; `Ok(None)` when no server answered in time
    /// (none running, it died, or it declined). The default, for in-memory outboxes that
    /// have no servers, answers `Ok(None)` at once.
    fn request(
        &mut self,
        _service: &str,
        _request: &[u8],
        _timeout: Duration,
    ) -> Result<Option<Vec<u8>>, StageError> {
        Ok(None)
    }
}

impl dyn Outbox + '_ {
    /// Encodes and publishes `message` on its channel.
    pub fn message<M: Message>(&mut self, message: &M) -> Result<(), StageError> {
        let bytes = cgfm_wire::encode(message).map_err(|e| StageError::Failed {
            stage: String::new(),
            reason: format!("encoding for {}: {e}", M::CHANNEL.name),
        })?;
        self.bytes(M::CHANNEL, &bytes)
    }
}

/// A transport-free stage: state in fields, inputs through `handle`, time through `tick`.
pub trait Stage {
    /// Channels the stage reads.
    fn inputs(&self) -> Vec<Channel> {
        Vec::new()
    }
    /// Channels the stage writes.
    fn outputs(&self) -> Vec<Channel> {
        Vec::new()
    }
    /// Request-response services the stage answers (e.g. `graph/snapshot`), through
    /// [`Stage::serve`].
    fn services(&self) -> Vec<&'static str> {
        Vec::new()
    }
    /// Services the stage calls through [`Outbox::request`].
    fn clients(&self) -> Vec<&'static str> {
        Vec::new()
    }
    /// Answers one request to `service`. [`StageError::BadInput`] declines it (the client
    /// gets no answer; the stage keeps running); any other error stops the stage.
    fn serve(&mut self, service: &str, _request: &[u8]) -> Result<Vec<u8>, StageError> {
        Err(StageError::Failed {
            stage: String::new(),
            reason: format!("declares service `{service}` but does not implement serve()"),
        })
    }
    /// One input message. [`StageError::BadInput`] rejects it: the runtime logs and counts
    /// it and hands over the next input. Any other error stops the stage (failure exit).
    fn handle(&mut self, _input: Input<'_>, _out: &mut dyn Outbox) -> Result<(), StageError> {
        Ok(())
    }
    /// Called at the stage's rate; `now` is the time since the stage started.
    /// [`StageError::BadInput`] (e.g. a queued input found unusable only now) is logged and
    /// counted like one from [`Stage::handle`], and the next tick comes; any other error
    /// stops the stage.
    fn tick(&mut self, _now: Duration, _out: &mut dyn Outbox) -> Result<(), StageError> {
        Ok(())
    }
    /// Stage-specific values for the heartbeat, read at every heartbeat (e.g.
    /// `("graph_nodes", 42.0)`); `ctl status --json` shows them.
    fn gauges(&self) -> Vec<(&'static str, f64)> {
        Vec::new()
    }
    /// Another stage of the graph was (re)started: resend state, forget sequence numbers.
    fn peer_restarted(&mut self, _peer: &str, _out: &mut dyn Outbox) -> Result<(), StageError> {
        Ok(())
    }
    /// The stage has nothing more to do (a recording's time is up, a replay's last frame
    /// was acted on): the runtime stops it as on the launcher's shutdown. Asked after
    /// every input and tick.
    fn done(&self) -> bool {
        false
    }
    /// Hand over the inputs already queued when a stop is requested, before
    /// [`Stage::finish`] (a recorder's last messages); other stages drop them.
    fn drains_on_stop(&self) -> bool {
        false
    }
    /// Called once after a clean stop (signal, shutdown, [`Stage::done`]): write what is
    /// buffered, close files.
    fn finish(&mut self) -> Result<(), StageError> {
        Ok(())
    }
}

enum InputPort {
    Frame(FrameSubscriber<RgbdFrame>),
    Grid(FrameSubscriber<OccupancyGrid>),
    Bytes(BytesSubscriber),
}

impl InputPort {
    fn open(bus: &Bus, channel: Channel) -> Result<Self, BusError> {
        Ok(if channel == RGBD {
            InputPort::Frame(bus.frame_subscriber()?)
        } else if channel == OCCUPANCY {
            InputPort::Grid(bus.frame_subscriber()?)
        } else {
            InputPort::Bytes(bus.bytes_subscriber(channel)?)
        })
    }

    fn wakeable(&self) -> &dyn Wakeable {
        match self {
            InputPort::Frame(port) => port,
            InputPort::Grid(port) => port,
            InputPort::Bytes(port) => port,
        }
    }
}

impl Counters {
    /// Absorbs a [`StageError::BadInput`] (logged and counted); other results pass through.
    fn absorb_bad_input(
        &mut self,
        stage: &str,
        result: Result<(), StageError>,
    ) -> Result<(), StageError> {
        match result {
            Err(StageError::BadInput { channel, reason }) => {
                self.totals.rejected_inputs += 1;
                tracing::warn!(stage, channel, "rejected input: {reason}");
                Ok(())
            }
            other => other,
        }
    }
}

struct BusOutbox {
    frame: Option<FramePublisher<RgbdFrame>>,
    grid: Option<FramePublisher<OccupancyGrid>>,
    bytes: Vec<BytesPublisher>,
    clients: Vec<(&'static str, RequestClient)>,
    counters: Counters,
    stage: String,
}

impl BusOutbox {
    fn open(
        bus: &Bus,
        stage: &str,
        channels: &[Channel],
        clients: &[&'static str],
        counters: Counters,
    ) -> Result<Self, BusError> {
        let mut outbox = BusOutbox {
            frame: None,
            grid: None,
            bytes: Vec::new(),
            clients: Vec::new(),
            counters,
            stage: stage.to_owned(),
        };
        for service in clients {
            outbox.clients.push((service, bus.request_client(service)?));
        }
        for channel in channels {
            if *channel == RGBD {
                outbox.frame = Some(bus.frame_publisher()?);
            } else if *channel == OCCUPANCY {
                outbox.grid = Some(bus.frame_publisher()?);
            } else {
                outbox.bytes.push(bus.bytes_publisher(*channel)?);
            }
        }
        Ok(outbox)
    }

    fn undeclared(&self, channel: &str) -> StageError {
        StageError::Failed {
            stage: self.stage.clone(),
            reason: format!("publishes on `{channel}`, which is not in its outputs()"),
        }
    }
}

impl Outbox for BusOutbox {
    fn frame(&mut self, write: &mut dyn FnMut(&mut RgbdFrame)) -> Result<(), StageError> {
        let publisher = self
            .frame
            .as_ref()
            .ok_or_else(|| self.undeclared(RGBD.name))?;
        publisher.publish_with(write)?;
        self.counters.published(RGBD);
        Ok(())
    }

    fn grid(&mut self, write: &mut dyn FnMut(&mut OccupancyGrid)) -> Result<(), StageError> {
        let publisher = self
            .grid
            .as_ref()
            .ok_or_else(|| self.undeclared(OCCUPANCY.name))?;
        publisher.publish_with(write)?;
        self.counters.published(OCCUPANCY);
        Ok(())
    }

    fn bytes(&mut self, channel: Channel, bytes: &[u8]) -> Result<(), StageError> {
        let publisher = self
            .bytes
            .iter()
            .find(|p| p.channel() == channel)
            .ok_or_else(|| self.undeclared(channel.name))?;
        match publisher.publish(bytes) {
            Ok(()) => {
                self.counters.published(channel);
                Ok(())
            }
            // The lossless policy's report: count and log, keep running.
            Err(error @ BusError::Undelivered { .. }) => {
                self.counters.totals.undelivered += 1;
                tracing::warn!(stage = %self.stage, "{error}");
                Ok(())
            }
            Err(error) => Err(error.into()),
        }
    }

    fn request(
        &mut self,
        service: &str,
        request: &[u8],
        timeout: Duration,
    ) -> Result<Option<Vec<u8>>, StageError> {
        let (_, client) = self
            .clients
            .iter()
            .find(|(name, _)| *name == service)
            .ok_or_else(|| StageError::Failed {
                stage: self.stage.clone(),
                reason: format!("requests `{service}`, which is not in its clients()"),
            })?;
        Ok(client.request(request, timeout)?)
    }
}

/// Runs `stage` on the bus until SIGTERM/SIGINT, the launcher's shutdown event, or a
/// stage error. Dropping the node on return removes this process's iceoryx2 resources.
pub fn run<S: Stage>(stage: &mut S, options: &StageOptions) -> Result<(), StageError> {
    // A stage run by its own `main` (a viewer, a recorder) reserves here, after building.
    reserve_heap_once(options)?;
    let started = Instant::now();
    let bus = Bus::open(&options.domain, &options.name)?;
    let heartbeat = bus.publisher::<Heartbeat>()?;
    let events = bus.subscriber::<LauncherEvent>()?;
    let inputs = stage
        .inputs()
        .into_iter()
        .map(|channel| InputPort::open(&bus, channel))
        .collect::<Result<Vec<_>, _>>()?;
    let servers = stage
        .services()
        .into_iter()
        .map(|service| Ok((service, bus.request_server(service)?)))
        .collect::<Result<Vec<_>, BusError>>()?;
    let (input_channels, output_channels) = (stage.inputs(), stage.outputs());
    let counters = Counters::new(&input_channels, &output_channels);
    let mut outbox = BusOutbox::open(
        &bus,
        &options.name,
        &output_channels,
        &stage.clients(),
        counters,
    )?;

    let mut beats = HeartbeatBuilder::new(&options.name, started);
    let mut trim = HeapUpkeep::new(started, options.heap_reserve_bytes);
    let gauges = |stage: &S, trim: &HeapUpkeep| {
        let mut gauges = stage.gauges();
        gauges.extend(options.startup_ms.map(|ms| ("startup_ms", ms)));
        gauges.extend(trim.gauges());
        gauges
    };
    heartbeat.publish(&beats.beat(&outbox.counters, gauges(stage, &trim), Instant::now()))?;
    tracing::info!(stage = %options.name, domain = %options.domain, rate_hz = options.rate_hz, "stage running");

    let mut wakeables: Vec<&dyn Wakeable> = vec![&events];
    wakeables.extend(inputs.iter().map(InputPort::wakeable));
    wakeables.extend(servers.iter().map(|(_, server)| server as &dyn Wakeable));
    let timers = [options.tick_period(), options.heartbeat_interval];
    let mut failure: Option<StageError> = None;
    let exit = event_loop(&wakeables, &timers, |wake| {
        let step = match wake {
            Wake::Input(0) => on_launcher_events(&events, stage, &mut outbox, &options.name),
            Wake::Input(index) if index <= inputs.len() => {
                on_input(index - 1, &inputs[index - 1], stage, &mut outbox)
            }
            Wake::Input(index) => match servers.get(index - 1 - inputs.len()) {
                Some((service, server)) => {
                    on_requests(service, server, stage, &mut outbox.counters, &options.name)
                }
                None => Ok(ControlFlow::Continue(())),
            },
            Wake::Timer(0) => {
                outbox.counters.totals.ticks += 1;
                let ticked = stage.tick(started.elapsed(), &mut outbox);
                outbox
                    .counters
                    .absorb_bad_input(&options.name, ticked)
                    .map(|()| ControlFlow::Continue(()))
            }
            Wake::Timer(_) => {
                trim.when_due(Instant::now());
                heartbeat
                    .publish(&beats.beat(&outbox.counters, gauges(stage, &trim), Instant::now()))
                    .map(|()| ControlFlow::Continue(()))
                    .map_err(StageError::from)
            }
        };
        match step {
            Ok(_) if stage.done() => ControlFlow::Break(()),
            Ok(flow) => flow,
            Err(error) => {
                failure = Some(error);
                ControlFlow::Break(())
            }
        }
    })?;
    if let Some(error) = failure {
        return Err(error);
    }
    let reason = match exit {
        _ if stage.done() => "done",
        LoopExit::TerminationRequested => "termination signal",
        LoopExit::Stopped => "launcher shutdown",
    };
    tracing::info!(stage = %options.name, reason, "stage stopping");
    if stage.drains_on_stop() {
        for (index, port) in inputs.iter().enumerate() {
            let _ = on_input(index, port, stage, &mut outbox)?;
        }
    }
    stage.finish()
}

/// Reserves the heap as `options.heap_reserve_bytes` asks ([`cgfm_bus::reserve_heap`]),
/// once per process: [`run_main`] does it before building the stage, [`run`] for a stage
/// with its own `main`.
fn reserve_heap_once(options: &StageOptions) -> Result<(), StageError> {
    static RESERVED: std::sync::Once = std::sync::Once::new();
    let Some(bytes) = options.heap_reserve_bytes else {
        return Ok(());
    };
    let mut result = Ok(());
    RESERVED.call_once(|| {
        let reserving = Instant::now();
        result = cgfm_bus::reserve_heap(bytes)
            .map(|stats| {
                tracing::info!(
                    reserve_mib = bytes >> 20,
                    held_mib = stats.held_bytes >> 20,
                    ms = reserving.elapsed().as_secs_f64() * 1e3,
                    "heap reserved"
                );
            })
            .map_err(|e| StageError::Option {
                key: crate::options::ENV_HEAP_RESERVE_MIB,
                reason: e.to_string(),
            });
    });
    result
}

/// The stage's C heap, looked after once every [`HeapUpkeep::PERIOD`]. Without a
/// reservation the stage hands its allocator's free pages back to the kernel
/// ([`cgfm_bus::release_free_heap`]): a stage's heap is flat from episode to episode, but
/// glibc keeps the pages a larger house or a burst of frames freed, so resident memory
/// rose in steps over an hour without any leak. With one (`heap_reserve_mib`,
/// [`cgfm_bus::reserve_heap`] in [`run_main`]) the heap is prefaulted and kept, and
/// nothing is trimmed. Either way the heartbeat says what the heap holds and what is in
/// use, the number a leak moves (docs/drills.md, "Soak").
struct HeapUpkeep {
    last: Instant,
    /// The reservation's size, when the heap is reserved.
    reserved_bytes: Option<u64>,
    stats: Option<cgfm_bus::HeapStats>,
    trims: u64,
    last_ms: f64,
    max_ms: f64,
}

impl HeapUpkeep {
    const PERIOD: Duration = Duration::from_secs(10);

    fn new(now: Instant, reserved_bytes: Option<u64>) -> Self {
        Self {
            last: now,
            reserved_bytes,
            stats: cgfm_bus::heap_stats(),
            trims: 0,
            last_ms: 0.0,
            max_ms: 0.0,
        }
    }

    fn when_due(&mut self, now: Instant) {
        if now.saturating_duration_since(self.last) < Self::PERIOD {
            return;
        }
        self.last = now;
        if self.reserved_bytes.is_none() {
            let began = Instant::now();
            cgfm_bus::release_free_heap();
            let ms = began.elapsed().as_secs_f64() * 1e3;
            self.trims += 1;
            self.last_ms = ms;
            self.max_ms = self.max_ms.max(ms);
        }
        self.stats = cgfm_bus::heap_stats();
    }

    /// `heap_trims`, `heap_trim_ms` (the last), `heap_trim_ms_max`; `heap_reserved_kib`
    /// (0: not reserved); `heap_in_use_kib` and `heap_held_kib` where the allocator says.
    fn gauges(&self) -> Vec<(&'static str, f64)> {
        let kib = |bytes: u64| (bytes / 1024) as f64;
        let mut gauges = vec![
            ("heap_trims", self.trims as f64),
            ("heap_trim_ms", self.last_ms),
            ("heap_trim_ms_max", self.max_ms),
            ("heap_reserved_kib", kib(self.reserved_bytes.unwrap_or(0))),
        ];
        if let Some(stats) = self.stats {
            gauges.push(("heap_in_use_kib", kib(stats.in_use_bytes)));
            gauges.push(("heap_held_kib", kib(stats.held_bytes)));
        }
        gauges
    }
}

fn on_launcher_events<S: Stage>(
    events: &cgfm_bus::MessageSubscriber<LauncherEvent>,
    stage: &mut S,
    outbox: &mut BusOutbox,
    own_name: &str,
) -> Result<ControlFlow<()>, StageError> {
    let mut pending = Vec::new();
    events.receive_all(|event| pending.push(event))?;
    for event in pending {
        match event {
            Ok(LauncherEvent::PeerRestarted { stage: peer, .. }) if peer != own_name => {
                stage.peer_restarted(&peer, outbox)?;
            }
            Ok(LauncherEvent::PeerRestarted { .. }) => {}
            Ok(LauncherEvent::Shutdown) => return Ok(ControlFlow::Break(())),
            Err(error) => tracing::warn!("undecodable launcher event: {error}"),
        }
    }
    Ok(ControlFlow::Continue(()))
}

/// Hands one input to the stage, timing it (`last_latency_ms`) and absorbing bad input.
fn handle_timed<S: Stage>(
    stage: &mut S,
    input: Input<'_>,
    outbox: &mut BusOutbox,
) -> Result<(), StageError> {
    let started = Instant::now();
    let handled = stage.handle(input, outbox);
    outbox.counters.last_latency = Some(started.elapsed());
    outbox.counters.absorb_bad_input(&outbox.stage, handled)
}

fn on_input<S: Stage>(
    index: usize,
    port: &InputPort,
    stage: &mut S,
    outbox: &mut BusOutbox,
) -> Result<ControlFlow<()>, StageError> {
    match port {
        InputPort::Frame(subscriber) => {
            if let Some(frame) = subscriber.latest()? {
                outbox.counters.received(index, 1);
                outbox
                    .counters
                    .frame_stamped(frame.header.stamp_ns, cgfm_bus::monotonic_now_ns());
                handle_timed(stage, Input::Frame(&frame), outbox)?;
            }
        }
        InputPort::Grid(subscriber) => {
            if let Some(grid) = subscriber.latest()? {
                outbox.counters.received(index, 1);
                handle_timed(stage, Input::Grid(&grid), outbox)?;
            }
        }
        InputPort::Bytes(subscriber) => {
            let channel = subscriber.channel();
            // After a fatal error the remaining pending messages are taken but not handled.
            let mut result = Ok(());
            let received = subscriber.receive_all(|bytes| {
                if result.is_ok() {
                    result = handle_timed(stage, Input::Message { channel, bytes }, outbox);
                }
            })?;
            outbox.counters.received(index, received as u64);
            result?;
        }
    }
    Ok(ControlFlow::Continue(()))
}

/// Answers every pending request to `service` through [`Stage::serve`].
fn on_requests<S: Stage>(
    service: &str,
    server: &RequestServer,
    stage: &mut S,
    counters: &mut Counters,
    stage_name: &str,
) -> Result<ControlFlow<()>, StageError> {
    let mut failure = Ok(());
    let served = server.serve_pending(|request| {
        if failure.is_err() {
            return None;
        }
        match stage.serve(service, request) {
            Ok(response) => Some(response),
            Err(error) => {
                failure = counters.absorb_bad_input(stage_name, Err(error));
                None
            }
        }
    })?;
    counters.totals.requests_served += served as u64;
    failure?;
    Ok(ControlFlow::Continue(()))
}

/// The whole `main` of a stage binary: logging to stderr (`CGFM_LOG`, default `info`),
/// options from the environment, `build` the stage, [`run`] it; exit code 1 on failure.
pub fn run_main<S: Stage>(
    default_name: &str,
    default_rate_hz: f64,
    build: impl FnOnce(&StageOptions) -> Result<S, StageError>,
) -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("CGFM_LOG")
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    let result = StageOptions::from_env(default_name, default_rate_hz).and_then(|mut options| {
        // Before the stage builds (a model, a checkpoint) and before the bus starts
        // threads: every block afterwards comes from the reserved heap.
        reserve_heap_once(&options)?;
        let building = Instant::now();
        let mut stage = build(&options)?;
        options.startup_ms = Some(building.elapsed().as_secs_f64() * 1e3);
        run(&mut stage, &options)
    });
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            tracing::error!("{error}");
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gauge(upkeep: &HeapUpkeep, name: &str) -> Option<f64> {
        upkeep
            .gauges()
            .into_iter()
            .find(|(n, _)| *n == name)
            .map(|(_, v)| v)
    }

    #[test]
    fn the_heap_is_trimmed_once_a_period_and_the_gauges_say_so() {
        let start = Instant::now();
        let mut trim = HeapUpkeep::new(start, None);
        trim.when_due(start + Duration::from_secs(9));
        assert_eq!(gauge(&trim, "heap_trims"), Some(0.0));
        trim.when_due(start + HeapUpkeep::PERIOD);
        assert_eq!(gauge(&trim, "heap_trims"), Some(1.0));
        // The period runs from the last trim.
        trim.when_due(start + HeapUpkeep::PERIOD + Duration::from_secs(1));
        assert_eq!(gauge(&trim, "heap_trims"), Some(1.0));
        let (last_ms, max_ms) = (
            gauge(&trim, "heap_trim_ms"),
            gauge(&trim, "heap_trim_ms_max"),
        );
        assert!(last_ms.zip(max_ms).is_some_and(|(l, m)| l >= 0.0 && m >= l));
        assert_eq!(gauge(&trim, "heap_reserved_kib"), Some(0.0));
        #[cfg(all(target_os = "linux", target_env = "gnu"))]
        {
            let in_use = gauge(&trim, "heap_in_use_kib").expect("in use");
            let held = gauge(&trim, "heap_held_kib").expect("held");
            assert!(in_use > 0.0 && held >= in_use, "{in_use} {held}");
        }
    }

    /// A reserved heap is never trimmed; the gauges carry the reservation.
    #[test]
    fn a_reserved_heap_is_not_trimmed() {
        let start = Instant::now();
        let mut upkeep = HeapUpkeep::new(start, Some(48 << 20));
        upkeep.when_due(start + HeapUpkeep::PERIOD);
        upkeep.when_due(start + HeapUpkeep::PERIOD * 2);
        assert_eq!(gauge(&upkeep, "heap_trims"), Some(0.0));
        assert_eq!(gauge(&upkeep, "heap_reserved_kib"), Some(48.0 * 1024.0));
    }
}
