//! `cgfm bench bridge`: 640×480 RGB-D frames and graph deltas across a Zenoh link on
//! loopback, next to iceoryx2 for the same messages in the same run.
//!
//! Two bus domains stand for two hosts, joined only by two `cgfm-bridge` processes over
//! `tcp/127.0.0.1:PORT` (multicast scouting off). This process publishes each message once
//! on domain A, stamped with CLOCK_MONOTONIC just before it is published (one clock for
//! the whole machine), and receives it twice: on domain A straight from iceoryx2, and on
//! domain B after the bridges carried it. This binary does not use zenoh itself (only
//! `cgfm-bridge` may; tests/architecture.rs): the bridges are child processes.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, ensure};
use cgfm_bus::Bus;
use cgfm_core::graph::{GraphDelta, NodeId, SceneNode};
use cgfm_core::grid::CellRect;
use cgfm_wire::graph::GraphDeltaBatch;
use cgfm_wire::sensor::{MAX_HEIGHT, MAX_WIDTH, RgbdFrame};
use serde::Serialize;

use crate::bench_bus::percentile_us;
use crate::soak::read_proc;

/// Clock ticks per second of /proc/<pid>/stat times (USER_HZ).
const USER_HZ: f64 = 100.0;
/// How long the first frame may take to cross (sessions connecting, pages faulting in).
const LINK_TIMEOUT: Duration = Duration::from_secs(20);
/// Scene-graph nodes per delta batch (a busy mapping step).
const NODES_PER_BATCH: u64 = 8;
/// How often the bridge publishes what arrived from Zenoh (its stage rate).
const BRIDGE_RATE_HZ: u32 = 1000;

#[derive(clap::Args)]
pub struct Args {
    /// Publishing rates, frames (and graph deltas) per second.
    #[arg(long, value_delimiter = ',', default_value = "15,30")]
    rates_hz: Vec<f64>,
    /// Measured seconds per rate.
    #[arg(long, default_value_t = 20.0)]
    duration_s: f64,
    /// Seconds sent first and left out of the statistics.
    #[arg(long, default_value_t = 2.0)]
    warmup_s: f64,
    /// The `cgfm-bridge` binary [default: next to this one].
    #[arg(long)]
    bridge: Option<PathBuf>,
    /// Write the rows as JSON to this file.
    #[arg(long)]
    json: Option<PathBuf>,
}

/// One channel over one transport at one rate.
#[derive(Debug, Serialize)]
pub struct Row {
    pub channel: &'static str,
    pub transport: &'static str,
    pub rate_hz: f64,
    pub bytes: usize,
    pub sent: u64,
    pub received: u64,
    pub lost: u64,
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
    /// CPU of both bridge processes (sender + receiver), percent of one core; none for
    /// iceoryx2, which runs no process of its own.
    pub bridge_cpu_percent: Option<f64>,
}

/// Latencies of one channel on one transport.
#[derive(Default)]
struct Arrivals {
    seen: BTreeSet<u64>,
    latency_ns: Vec<u64>,
}

impl Arrivals {
    fn record(&mut self, seq: u64, stamp_ns: u64, now_ns: u64, first_measured: u64) {
        if seq >= first_measured && self.seen.insert(seq) {
            self.latency_ns.push(now_ns.saturating_sub(stamp_ns));
        }
    }
}

/// A `cgfm-bridge` child process, killed when dropped.
struct BridgeProcess {
    child: Child,
}

impl BridgeProcess {
    fn start(binary: &Path, domain: &str, config: &Path) -> anyhow::Result<Self> {
        let child = Command::new(binary)
            .arg("--config")
            .arg(config)
            .env("CGFM_DOMAIN", domain)
            .env("CGFM_STAGE", "bridge")
            .env("CGFM_RATE_HZ", BRIDGE_RATE_HZ.to_string())
            .env("CGFM_LOG", "warn")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .spawn()
            .with_context(|| format!("starting {}", binary.display()))?;
        Ok(Self { child })
    }

    fn cpu_ticks(&self) -> Option<u64> {
        read_proc(self.child.id()).map(|r| r.ticks)
    }
}

impl Drop for BridgeProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn free_port() -> anyhow::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

fn bridge_binary(args: &Args) -> anyhow::Result<PathBuf> {
    if let Some(path) = &args.bridge {
        return Ok(path.clone());
    }
    let exe = std::env::current_exe().context("locating the cgfm binary")?;
    let path = exe.with_file_name("cgfm-bridge");
    ensure!(
        path.is_file(),
        "{} not found: build it (`cargo build -p cgfm-bridge`) or give --bridge",
        path.display()
    );
    Ok(path)
}

/// A graph delta batch of [`NODES_PER_BATCH`] nodes.
fn delta_batch(seq: u64, stamp_ns: u64) -> GraphDeltaBatch {
    let deltas = (0..NODES_PER_BATCH)
        .map(|i| {
            GraphDelta::UpsertNode(SceneNode {
                id: NodeId(i),
                category: "chair".into(),
                category_votes: [("chair".to_owned(), 0.9)].into(),
                attributes: vec!["wooden".into()],
                position_m: nalgebra::Point3::new(i as f64, 1.0, 0.5),
                extent_m: nalgebra::Vector3::new(0.5, 0.5, 1.0),
                // A CLIP-sized feature: what makes real deltas a few KiB.
                feature: vec![0.03; 512],
                views: Vec::new(),
                observation_count: 3,
                first_seen_seq: 1,
                last_seen_seq: seq,
                verification: Default::default(),
            })
        })
        .collect();
    GraphDeltaBatch {
        seq,
        frame_seq: seq,
        stamp_ns,
        subtask_index: 0,
        reset: false,
        deltas,
        assignments: Vec::new(),
        image_width_px: MAX_WIDTH,
        image_height_px: MAX_HEIGHT,
        changed: CellRect::default(),
        grid_grew: false,
        node_count: NODES_PER_BATCH,
    }
}

fn write_config(dir: &Path, name: &str, text: &str) -> anyhow::Result<PathBuf> {
    let path = dir.join(name);
    std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))?;
    Ok(path)
}

/// One rate: both channels over both transports.
fn measure(args: &Args, binary: &Path, rate_hz: f64, run: usize) -> anyhow::Result<Vec<Row>> {
    let tag = format!("bench-bridge-{}-{run}", std::process::id());
    let (domain_a, domain_b) = (format!("{tag}-a"), format!("{tag}-b"));
    let dir = std::env::temp_dir().join(&tag);
    std::fs::create_dir_all(&dir)?;
    let port = free_port()?;
    let sender = write_config(
        &dir,
        "sender.toml",
        &format!(
            "robot = \"bench\"\nlisten = [\"tcp/127.0.0.1:{port}\"]\n\
             [[out]]\nchannel = \"sensor/rgbd\"\n[[out]]\nchannel = \"graph/delta\"\n"
        ),
    )?;
    let receiver = write_config(
        &dir,
        "receiver.toml",
        &format!(
            "robot = \"bench\"\nconnect = [\"tcp/127.0.0.1:{port}\"]\n\
             [[in]]\nchannel = \"sensor/rgbd\"\n[[in]]\nchannel = \"graph/delta\"\n"
        ),
    )?;

    let bus_a = Bus::open(&domain_a, "bench-bridge")?;
    let bus_b = Bus::open(&domain_b, "bench-bridge")?;
    let frames_out = bus_a.frame_publisher::<RgbdFrame>()?;
    let deltas_out = bus_a.publisher::<GraphDeltaBatch>()?;
    let frames_local = bus_a.frame_subscriber::<RgbdFrame>()?;
    let deltas_local = bus_a.subscriber::<GraphDeltaBatch>()?;
    let frames_remote = bus_b.frame_subscriber::<RgbdFrame>()?;
    let deltas_remote = bus_b.subscriber::<GraphDeltaBatch>()?;

    let bridges = [
        BridgeProcess::start(binary, &domain_a, &sender)?,
        BridgeProcess::start(binary, &domain_b, &receiver)?,
    ];

    let period = Duration::from_secs_f64(1.0 / rate_hz);
    let warmup = (args.warmup_s * rate_hz).ceil() as u64;
    let measured = (args.duration_s * rate_hz).ceil() as u64;
    let mut arrivals: [Arrivals; 4] = Default::default();
    let mut delta_bytes = 0;
    let mut seq = 0u64;
    // The sequence number sent when the first frame crossed: probes up to it are not
    // counted, the warm-up follows it.
    let mut linked_at: Option<u64> = None;
    let started = Instant::now();
    let mut next_send = Instant::now();
    let mut cpu_start: Option<(Instant, u64)> = None;
    let mut cpu_end: Option<(Instant, u64)> = None;
    let mut last_send: Option<Instant> = None;

    loop {
        let now = Instant::now();
        // Until a frame has crossed, probe at the rate without counting; then send the
        // warm-up and the measured messages.
        let sending = linked_at.is_none_or(|base| seq < base + warmup + measured);
        let first = linked_at.map_or(u64::MAX, |base| base + warmup + 1);
        if sending && now >= next_send {
            seq += 1;
            let mut batch = delta_batch(seq, 0);
            if delta_bytes == 0 {
                delta_bytes = cgfm_wire::encode(&batch)?.len();
            }
            frames_out.publish_with(|frame| {
                let h = &mut frame.header;
                h.seq = seq;
                h.width = MAX_WIDTH;
                h.height = MAX_HEIGHT;
                h.t_world_camera_quat_xyzw = [0.0, 0.0, 0.0, 1.0];
                h.intrinsics.fx = 500.0;
                h.intrinsics.fy = 500.0;
                let shade = seq as u8;
                frame.rgb_used_mut().fill(shade);
                frame
                    .depth_used_m_mut()
                    .fill(1.0 + f32::from(shade) / 255.0);
                frame.seal();
                frame.header.stamp_ns = cgfm_bus::monotonic_now_ns();
            })?;
            // Read the frame's iceoryx2 arrival before the delta is published, so that
            // its latency is the bus's and not this loop's.
            if let Some(frame) = frames_local.latest()? {
                let now_ns = cgfm_bus::monotonic_now_ns();
                arrivals[0].record(frame.header.seq, frame.header.stamp_ns, now_ns, first);
            }
            batch.stamp_ns = cgfm_bus::monotonic_now_ns();
            deltas_out.publish(&batch)?;
            next_send += period;
            if linked_at.is_some_and(|base| seq == base + warmup + 1) {
                let ticks: u64 = bridges.iter().filter_map(BridgeProcess::cpu_ticks).sum();
                cpu_start = Some((now, ticks));
            }
            last_send = Some(now);
        }
        let now_ns = cgfm_bus::monotonic_now_ns();
        if let Some(frame) = frames_local.latest()? {
            arrivals[0].record(frame.header.seq, frame.header.stamp_ns, now_ns, first);
        }
        if let Some(frame) = frames_remote.latest()? {
            if linked_at.is_none() {
                linked_at = Some(seq);
            }
            arrivals[2].record(frame.header.seq, frame.header.stamp_ns, now_ns, first);
        }
        deltas_local.receive_all(|batch| {
            if let Ok(b) = batch {
                arrivals[1].record(b.seq, b.stamp_ns, now_ns, first);
            }
        })?;
        deltas_remote.receive_all(|batch| {
            if let Ok(b) = batch {
                arrivals[3].record(b.seq, b.stamp_ns, now_ns, first);
            }
        })?;
        ensure!(
            linked_at.is_some() || started.elapsed() < LINK_TIMEOUT,
            "no frame crossed the Zenoh link within {LINK_TIMEOUT:?} (bridges on port {port})"
        );
        if !sending {
            if cpu_end.is_none() {
                let ticks: u64 = bridges.iter().filter_map(BridgeProcess::cpu_ticks).sum();
                cpu_end = Some((now, ticks));
            }
            // Stragglers get one second after the last send.
            if last_send.is_some_and(|t| now.duration_since(t) > Duration::from_secs(1)) {
                break;
            }
        }
        std::thread::sleep(Duration::from_micros(200));
    }

    let cpu_percent = match (cpu_start, cpu_end) {
        (Some((t0, c0)), Some((t1, c1))) if t1 > t0 => {
            Some((c1.saturating_sub(c0)) as f64 / USER_HZ / (t1 - t0).as_secs_f64() * 100.0)
        }
        _ => None,
    };
    let frame_bytes =
        3 * MAX_WIDTH as usize * MAX_HEIGHT as usize + 4 * MAX_WIDTH as usize * MAX_HEIGHT as usize;
    let layout = [
        ("sensor/rgbd", "iceoryx2", frame_bytes),
        ("graph/delta", "iceoryx2", delta_bytes),
        ("sensor/rgbd", "zenoh-tcp", frame_bytes),
        ("graph/delta", "zenoh-tcp", delta_bytes),
    ];
    let rows = layout
        .iter()
        .zip(arrivals.iter_mut())
        .map(|((channel, transport, bytes), a)| {
            a.latency_ns.sort_unstable();
            let received = a.latency_ns.len() as u64;
            Row {
                channel,
                transport,
                rate_hz,
                bytes: *bytes,
                sent: measured,
                received,
                lost: measured.saturating_sub(received),
                p50_ms: percentile_us(&a.latency_ns, 0.5) / 1e3,
                p99_ms: percentile_us(&a.latency_ns, 0.99) / 1e3,
                max_ms: percentile_us(&a.latency_ns, 1.0) / 1e3,
                bridge_cpu_percent: (*transport == "zenoh-tcp").then_some(cpu_percent).flatten(),
            }
        })
        .collect();
    drop(bridges);
    let _ = std::fs::remove_dir_all(&dir);
    Ok(rows)
}

fn print_table(rows: &[Row]) {
    println!(
        "{:<12} {:<10} {:>5} {:>9} {:>6} {:>6} {:>5} {:>8} {:>8} {:>8} {:>8}",
        "channel",
        "transport",
        "Hz",
        "bytes",
        "sent",
        "recv",
        "lost",
        "p50 ms",
        "p99 ms",
        "max ms",
        "CPU %"
    );
    for r in rows {
        let cpu = r
            .bridge_cpu_percent
            .map_or_else(|| "-".to_owned(), |c| format!("{c:.1}"));
        println!(
            "{:<12} {:<10} {:>5} {:>9} {:>6} {:>6} {:>5} {:>8.3} {:>8.3} {:>8.3} {:>8}",
            r.channel,
            r.transport,
            r.rate_hz,
            r.bytes,
            r.sent,
            r.received,
            r.lost,
            r.p50_ms,
            r.p99_ms,
            r.max_ms,
            cpu
        );
    }
    println!("CPU %: both bridge processes together, percent of one core.");
}

pub fn run(args: Args) -> anyhow::Result<()> {
    ensure!(
        !args.rates_hz.is_empty(),
        "--rates-hz needs at least one rate"
    );
    for rate in &args.rates_hz {
        ensure!(
            rate.is_finite() && *rate > 0.0 && *rate <= 120.0,
            "--rates-hz {rate}: must be in (0, 120]"
        );
    }
    ensure!(
        args.duration_s.is_finite() && args.duration_s > 0.0,
        "--duration-s must be positive"
    );
    ensure!(
        args.warmup_s.is_finite() && args.warmup_s >= 0.0,
        "--warmup-s must not be negative"
    );
    let binary = bridge_binary(&args)?;
    let mut rows = Vec::new();
    for (run, rate) in args.rates_hz.iter().enumerate() {
        eprintln!(
            "{rate} Hz: {} s of 640x480 frames and graph deltas, iceoryx2 and a Zenoh TCP link…",
            args.duration_s
        );
        rows.extend(measure(&args, &binary, *rate, run)?);
    }
    print_table(&rows);
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_string_pretty(&rows)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arrivals_count_each_measured_message_once() {
        let mut a = Arrivals::default();
        a.record(3, 100, 150, 5); // warm-up: not counted
        a.record(5, 100, 130, 5);
        a.record(5, 100, 400, 5); // seen again (latest-only re-read): not counted twice
        a.record(6, 200, 260, 5);
        assert_eq!(a.latency_ns, [30, 60]);
        assert_eq!(a.seen.len(), 2);
    }

    #[test]
    fn a_delta_batch_is_a_few_kib_and_encodes() {
        let bytes = cgfm_wire::encode(&delta_batch(1, 0)).unwrap();
        assert!(bytes.len() > 8 * 512 * 4, "{} bytes", bytes.len());
    }
}
