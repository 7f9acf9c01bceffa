//! `cgfm bench bus`: one-way latency of the bus against a Unix domain socket in the same
//! run. For every payload size and transport, this process publishes and N subscriber
//! processes (this binary again, `cgfm bench bus-worker`) receive; each sample carries a
//! CLOCK_MONOTONIC stamp taken just before send (one clock for the whole machine), and
//! the subscribers report when it was (a) available and (b) fully read and checked.
//! The iceoryx2 loops live in `cgfm_bus::bench`; this module orchestrates, runs the socket
//! baseline and computes statistics. With `--python PY` a third row per size has Python
//! subscribers (`PY -m cgfm.bench_worker`, iceoryx2's Python bindings): "available" there
//! is a numpy array over the sample's shared memory, "read" numpy's check of every byte.

use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, bail, ensure};
use cgfm_bus::bench::{
    BENCH_HEADER_BYTES, BenchArrival, BenchPublisher, BenchSubscriber, END_SEQ, WaitMode,
    check_bench_payload, fill_bench_payload,
};
use serde::{Deserialize, Serialize};

/// A subscriber that heard nothing for this long gives up (the publisher died).
const IDLE_TIMEOUT: Duration = Duration::from_secs(5);

#[derive(clap::Args, Clone)]
pub struct Args {
    /// `sizes`: one channel at a time, per size (the options below). `mixed`: a robot's
    /// load, all at once — one 640×480 RGB-D channel at 30 Hz to 3 subscribers and three
    /// small channels (256 B) at 100 Hz with one subscriber each, for `--duration-s`;
    /// iceoryx2, then the Unix socket.
    #[arg(long, default_value = "sizes", value_parser = ["sizes", "mixed"])]
    profile: String,
    /// With `--profile mixed`: measured seconds per transport.
    #[arg(long, default_value_t = 10.0)]
    duration_s: f64,
    /// Payload sizes, e.g. `1KiB,64KiB,1MiB,6MiB` (B, KiB, MiB; at least 16 bytes).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "1KiB,16KiB,256KiB,1MiB,2MiB,6MiB"
    )]
    sizes: Vec<String>,
    /// Messages per second the publisher sends.
    #[arg(long, default_value_t = 100.0)]
    rate_hz: f64,
    /// Measured messages per size and transport.
    #[arg(long, default_value_t = 1000)]
    count: u64,
    /// Messages sent first and left out of the statistics (page faults, connection setup).
    #[arg(long, default_value_t = 20)]
    warmup: u64,
    /// Subscriber processes per run.
    #[arg(long, default_value_t = 1)]
    subscribers: usize,
    /// Subscribers spin on receive instead of blocking on an event (one core each).
    #[arg(long)]
    busy_poll: bool,
    /// Also measure Python subscribers run by this interpreter (one with the `cgfm`
    /// package: the project's `.venv/bin/python`); transport `iceoryx2-python`.
    #[arg(long, env = "CGFM_BENCH_PYTHON")]
    python: Option<PathBuf>,
    /// Write the rows as JSON to this file.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Write the rows as CSV to this file.
    #[arg(long)]
    csv: Option<PathBuf>,
}

/// `cgfm bench bus-worker`: one subscriber process (started by `cgfm bench bus`).
#[derive(clap::Args)]
pub struct WorkerArgs {
    /// `iceoryx2` or `unix-socket`.
    #[arg(long)]
    transport: String,
    #[arg(long)]
    domain: String,
    /// iceoryx2 service name, or the socket path.
    #[arg(long)]
    endpoint: String,
    #[arg(long)]
    size_bytes: usize,
    #[arg(long)]
    subscribers: usize,
    #[arg(long)]
    busy_poll: bool,
    /// Arrivals with a lower sequence number are warm-up and not reported.
    #[arg(long)]
    warmup: u64,
}

/// What a worker prints as its last line.
#[derive(Debug, Default, Serialize, Deserialize)]
struct WorkerReport {
    available_ns: Vec<u64>,
    read_ns: Vec<u64>,
    corrupt: u64,
    ended: bool,
}

/// One line of the result table.
#[derive(Debug, Clone, Serialize)]
struct Row {
    /// The channel of a mixed run (`rgbd`, `small-1` …); `None` in a sizes run.
    #[serde(skip_serializing_if = "Option::is_none")]
    channel: Option<&'static str>,
    transport: &'static str,
    size_bytes: usize,
    mode: &'static str,
    subscribers: usize,
    rate_hz: f64,
    /// Measured messages sent (warm-up excluded).
    sent: u64,
    /// Measured messages some subscriber did not get (summed over subscribers).
    lost: u64,
    corrupt: u64,
    // (a) stamp → available to the reader
    p50_us: f64,
    p90_us: f64,
    p99_us: f64,
    p999_us: f64,
    max_us: f64,
    // (b) stamp → every byte read and checked
    read_p50_us: f64,
    read_p90_us: f64,
    read_p99_us: f64,
    read_p999_us: f64,
    read_max_us: f64,
    /// Publisher's cost per send (iceoryx2: send + notify; socket: writes to every reader).
    pub_p50_us: f64,
    pub_p99_us: f64,
}

fn parse_size(text: &str) -> anyhow::Result<usize> {
    let text = text.trim();
    let (number, unit) = text
        .find(|c: char| !c.is_ascii_digit())
        .map_or((text, ""), |i| text.split_at(i));
    let scale = match unit.trim() {
        "" | "B" => 1,
        "KiB" | "K" | "k" => 1 << 10,
        "MiB" | "M" => 1 << 20,
        other => bail!("size `{text}`: unknown unit `{other}` (use B, KiB or MiB)"),
    };
    let bytes = number
        .parse::<usize>()
        .with_context(|| format!("size `{text}`"))?
        .checked_mul(scale)
        .with_context(|| format!("size `{text}` overflows"))?;
    ensure!(
        (BENCH_HEADER_BYTES..=cgfm_bus::MAX_REQUEST_RESPONSE_BYTES).contains(&bytes),
        "size `{text}` must be between {BENCH_HEADER_BYTES} bytes and 16 MiB"
    );
    Ok(bytes)
}

/// Nearest-rank percentile of sorted nanoseconds, in microseconds.
pub(crate) fn percentile_us(sorted_ns: &[u64], p: f64) -> f64 {
    cgfm_core::quantile::nearest_rank(sorted_ns, p).map_or(f64::NAN, |ns| ns as f64 / 1e3)
}

/// A subscriber process, killed if still running when dropped.
struct Worker {
    child: Child,
    stdout: BufReader<ChildStdout>,
}

impl Worker {
    fn start(args: &[String]) -> anyhow::Result<Self> {
        let exe = std::env::current_exe().context("locating the cgfm binary")?;
        let mut command = Command::new(exe);
        command.args(["bench", "bus-worker"]).args(args);
        Self::spawn(command)
    }

    /// `python -m cgfm.bench_worker` with the iceoryx2 worker's arguments.
    fn start_python(python: &Path, args: &[String]) -> anyhow::Result<Self> {
        let mut command = Command::new(python);
        command.args(["-m", "cgfm.bench_worker"]);
        // The Python worker takes the iceoryx2 worker's arguments, less transport/size.
        let mut rest = args.iter();
        while let Some(arg) = rest.next() {
            match arg.as_str() {
                "--transport" | "--size-bytes" => {
                    rest.next();
                }
                "--busy-poll" => {}
                _ => {
                    command.arg(arg);
                }
            }
        }
        Self::spawn(command).with_context(|| format!("running {}", python.display()))
    }

    fn spawn(mut command: Command) -> anyhow::Result<Self> {
        let mut child = command
            .stdout(Stdio::piped())
            .spawn()
            .context("starting a bench subscriber")?;
        let stdout = BufReader::new(child.stdout.take().context("subscriber stdout")?);
        Ok(Self { child, stdout })
    }

    fn wait_ready(&mut self) -> anyhow::Result<()> {
        let mut line = String::new();
        self.stdout.read_line(&mut line)?;
        ensure!(
            line.trim() == "ready",
            "subscriber said {line:?} instead of ready"
        );
        Ok(())
    }

    fn finish(mut self) -> anyhow::Result<WorkerReport> {
        let mut text = String::new();
        self.stdout.read_to_string(&mut text)?;
        let status = self.child.wait()?;
        ensure!(status.success(), "bench subscriber failed: {status}");
        let last = text
            .lines()
            .last()
            .context("subscriber printed no report")?;
        serde_json::from_str(last).context("subscriber report")
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        if matches!(self.child.try_wait(), Ok(None)) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Sends `warmup + count` messages at `rate_hz` through `send(seq)`, then the end marker;
/// returns the publisher cost of each measured send.
fn paced_sends(
    args: &Args,
    mut send: impl FnMut(u64) -> anyhow::Result<Duration>,
) -> anyhow::Result<Vec<u64>> {
    let period = Duration::from_secs_f64(1.0 / args.rate_hz);
    let started = Instant::now();
    let mut costs = Vec::with_capacity(args.count as usize);
    for seq in 0..args.warmup + args.count {
        let due = started + period.mul_f64(seq as f64);
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        let cost = send(seq)?;
        if seq >= args.warmup {
            costs.push(cost.as_nanos() as u64);
        }
    }
    // The end marker, after a pause so it cannot overwrite the last sample.
    std::thread::sleep(period.max(Duration::from_millis(5)));
    send(END_SEQ)?;
    Ok(costs)
}

fn run_iceoryx2(
    args: &Args,
    size: usize,
    row: usize,
    python: Option<&Path>,
) -> anyhow::Result<(Vec<u64>, Vec<Worker>)> {
    let domain = format!("bench-bus-{}", std::process::id());
    let service = format!("bench/row{row}");
    let mut workers = Vec::new();
    for _ in 0..args.subscribers {
        let worker_args = worker_args(args, "iceoryx2", &domain, &service, size);
        let mut worker = match python {
            Some(python) => Worker::start_python(python, &worker_args)?,
            None => Worker::start(&worker_args)?,
        };
        worker.wait_ready()?;
        workers.push(worker);
    }
    let bus = cgfm_bus::Bus::open(&domain, &format!("bench-pub-{row}"))?;
    let publisher = BenchPublisher::open(&bus, &service, args.subscribers, size)?;
    // Let the subscribers' ports connect before the first sample.
    std::thread::sleep(Duration::from_millis(50));
    let costs = paced_sends(args, |seq| Ok(publisher.send(seq, size)?))?;
    Ok((costs, workers))
}

fn run_socket(args: &Args, size: usize, row: usize) -> anyhow::Result<(Vec<u64>, Vec<Worker>)> {
    let path = std::env::temp_dir().join(format!("cgfm-bench-{}-{row}.sock", std::process::id()));
    let _ = std::fs::remove_file(&path);
    let listener =
        UnixListener::bind(&path).with_context(|| format!("binding {}", path.display()))?;
    let endpoint = path.display().to_string();
    let mut workers = Vec::new();
    let mut streams = Vec::new();
    for _ in 0..args.subscribers {
        let mut worker = Worker::start(&worker_args(args, "unix-socket", "-", &endpoint, size))?;
        let (stream, _) = listener.accept().context("accepting a subscriber")?;
        worker.wait_ready()?;
        streams.push(stream);
        workers.push(worker);
    }
    let mut message = vec![0u8; size];
    let costs = paced_sends(args, |seq| {
        fill_bench_payload(&mut message, seq);
        let started = Instant::now();
        message[8..16].copy_from_slice(&cgfm_bus::monotonic_now_ns().to_le_bytes());
        for stream in &mut streams {
            stream.write_all(&message).context("socket write")?;
        }
        Ok(started.elapsed())
    })?;
    drop(streams);
    let _ = std::fs::remove_file(&path);
    Ok((costs, workers))
}

fn worker_args(
    args: &Args,
    transport: &str,
    domain: &str,
    endpoint: &str,
    size: usize,
) -> Vec<String> {
    let mut list = vec![
        "--transport".into(),
        transport.into(),
        "--domain".into(),
        domain.into(),
        "--endpoint".into(),
        endpoint.into(),
        "--size-bytes".into(),
        size.to_string(),
        "--subscribers".into(),
        args.subscribers.to_string(),
        "--warmup".into(),
        args.warmup.to_string(),
    ];
    if args.busy_poll {
        list.push("--busy-poll".into());
    }
    list
}

fn measure(args: &Args, transport: &'static str, size: usize, row: usize) -> anyhow::Result<Row> {
    let (mut costs, workers) = match transport {
        "iceoryx2" => run_iceoryx2(args, size, row, None)?,
        "iceoryx2-python" => {
            let python = args.python.as_deref().context("--python is not set")?;
            run_iceoryx2(args, size, row, Some(python))?
        }
        _ => run_socket(args, size, row)?,
    };
    let (mut available, mut read, mut lost, mut corrupt) = (Vec::new(), Vec::new(), 0, 0);
    for worker in workers {
        let report = worker.finish()?;
        ensure!(
            report.ended,
            "a {transport} subscriber never saw the end of the run"
        );
        lost += args.count.saturating_sub(report.available_ns.len() as u64);
        corrupt += report.corrupt;
        available.extend(report.available_ns);
        read.extend(report.read_ns);
    }
    available.sort_unstable();
    read.sort_unstable();
    costs.sort_unstable();
    Ok(Row {
        channel: None,
        transport,
        size_bytes: size,
        // Python subscribers always wait on the event.
        mode: if args.busy_poll && transport != "iceoryx2-python" {
            "busy-poll"
        } else {
            "event"
        },
        subscribers: args.subscribers,
        rate_hz: args.rate_hz,
        sent: args.count,
        lost,
        corrupt,
        p50_us: percentile_us(&available, 0.5),
        p90_us: percentile_us(&available, 0.9),
        p99_us: percentile_us(&available, 0.99),
        p999_us: percentile_us(&available, 0.999),
        max_us: percentile_us(&available, 1.0),
        read_p50_us: percentile_us(&read, 0.5),
        read_p90_us: percentile_us(&read, 0.9),
        read_p99_us: percentile_us(&read, 0.99),
        read_p999_us: percentile_us(&read, 0.999),
        read_max_us: percentile_us(&read, 1.0),
        pub_p50_us: percentile_us(&costs, 0.5),
        pub_p99_us: percentile_us(&costs, 0.99),
    })
}

fn size_label(bytes: usize) -> String {
    if bytes >= 1 << 20 && bytes.is_multiple_of(1 << 20) {
        format!("{} MiB", bytes >> 20)
    } else if bytes >= 1 << 10 && bytes.is_multiple_of(1 << 10) {
        format!("{} KiB", bytes >> 10)
    } else {
        format!("{bytes} B")
    }
}

fn print_table(rows: &[Row]) {
    println!(
        "{:<15} {:>8} {:<9} {:>4} {:>6} {:>5} {:>8} {:>8} {:>8} {:>8} {:>8} | {:>8} {:>8} | {:>7} {:>7}",
        "transport",
        "size",
        "mode",
        "subs",
        "sent",
        "lost",
        "p50_us",
        "p90_us",
        "p99_us",
        "p99.9_us",
        "max_us",
        "rd_p50",
        "rd_p99",
        "pub_p50",
        "pub_p99"
    );
    for r in rows {
        println!(
            "{:<15} {:>8} {:<9} {:>4} {:>6} {:>5} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>8.1} | {:>8.1} {:>8.1} | {:>7.1} {:>7.1}",
            r.transport,
            size_label(r.size_bytes),
            r.mode,
            r.subscribers,
            r.sent,
            r.lost,
            r.p50_us,
            r.p90_us,
            r.p99_us,
            r.p999_us,
            r.max_us,
            r.read_p50_us,
            r.read_p99_us,
            r.pub_p50_us,
            r.pub_p99_us
        );
    }
    println!(
        "latency = stamp before send → (p*) sample available / (rd_*) every byte read and checked; \
         pub = publisher time per send; µs"
    );
}

/// The targets, checked on this run's rows (only those the run can answer).
fn print_targets(rows: &[Row]) {
    let ipc: Vec<&Row> = rows.iter().filter(|r| r.transport == "iceoryx2").collect();
    let socket = |size| {
        rows.iter()
            .find(|r| r.transport == "unix-socket" && r.size_bytes == size)
    };
    let verdict = |ok: bool| if ok { "met" } else { "NOT met" };
    if let Some(big) = ipc
        .iter()
        .find(|r| r.size_bytes == 6 << 20 && r.mode == "event")
    {
        println!(
            "target: iceoryx2 6 MiB event-driven p99 ≤ 200 µs: {:.1} µs, {}",
            big.p99_us,
            verdict(big.p99_us <= 200.0)
        );
    }
    for r in &ipc {
        if let Some(s) = socket(r.size_bytes) {
            let ratio = s.p50_us / r.p50_us;
            println!(
                "target: p50 ≥ 20× lower than the socket's at {}: {ratio:.1}×, {}",
                size_label(r.size_bytes),
                verdict(ratio >= 20.0)
            );
        }
    }
    let p50s: Vec<f64> = ipc.iter().map(|r| r.p50_us).collect();
    if p50s.len() >= 2 {
        let (lo, hi) = p50s.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), v| {
            (lo.min(*v), hi.max(*v))
        });
        println!(
            "target: iceoryx2 p50 within 3× across sizes: {:.2}× ({lo:.1}–{hi:.1} µs), {}",
            hi / lo,
            verdict(hi / lo <= 3.0)
        );
    }
    let lost: u64 = ipc.iter().map(|r| r.lost).sum();
    println!(
        "lost on iceoryx2 at {} Hz with {} subscriber(s): {lost}",
        rows.first().map_or(0.0, |r| r.rate_hz),
        rows.first().map_or(0, |r| r.subscribers)
    );
}

fn write_csv(path: &Path, rows: &[Row]) -> anyhow::Result<()> {
    let mut text = String::from(
        "channel,transport,size_bytes,mode,subscribers,rate_hz,sent,lost,corrupt,p50_us,p90_us,p99_us,p999_us,max_us,read_p50_us,read_p90_us,read_p99_us,read_p999_us,read_max_us,pub_p50_us,pub_p99_us\n",
    );
    for r in rows {
        text.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3}\n",
            r.channel.unwrap_or(""), r.transport, r.size_bytes, r.mode, r.subscribers, r.rate_hz, r.sent, r.lost, r.corrupt,
            r.p50_us, r.p90_us, r.p99_us, r.p999_us, r.max_us, r.read_p50_us, r.read_p90_us,
            r.read_p99_us, r.read_p999_us, r.read_max_us, r.pub_p50_us, r.pub_p99_us
        ));
    }
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// A channel of the mixed profile: name, payload bytes, rate, subscribers.
struct MixedChannel {
    name: &'static str,
    size: usize,
    rate_hz: f64,
    subscribers: usize,
}

/// A 640×480 RGB-D frame's payload (3 bytes colour + 4 bytes depth per pixel).
const RGBD_640X480_BYTES: usize = 640 * 480 * 7;

const MIXED: [MixedChannel; 4] = [
    MixedChannel {
        name: "rgbd",
        size: RGBD_640X480_BYTES,
        rate_hz: 30.0,
        subscribers: 3,
    },
    MixedChannel {
        name: "small-1",
        size: 256,
        rate_hz: 100.0,
        subscribers: 1,
    },
    MixedChannel {
        name: "small-2",
        size: 256,
        rate_hz: 100.0,
        subscribers: 1,
    },
    MixedChannel {
        name: "small-3",
        size: 256,
        rate_hz: 100.0,
        subscribers: 1,
    },
];

/// Every channel of [`MIXED`] at once on `transport`, each with its own publisher thread
/// and subscriber processes.
fn measure_mixed(
    args: &Args,
    transport: &'static str,
    first_row: usize,
) -> anyhow::Result<Vec<Row>> {
    std::thread::scope(|scope| {
        let runs: Vec<_> = MIXED
            .iter()
            .enumerate()
            .map(|(i, channel)| {
                let mut channel_args = args.clone();
                channel_args.rate_hz = channel.rate_hz;
                channel_args.subscribers = channel.subscribers;
                channel_args.count = (channel.rate_hz * args.duration_s).round().max(1.0) as u64;
                scope.spawn(move || {
                    measure(&channel_args, transport, channel.size, first_row + i).map(|row| Row {
                        channel: Some(channel.name),
                        ..row
                    })
                })
            })
            .collect();
        runs.into_iter()
            .map(|run| {
                run.join()
                    .map_err(|_| anyhow::anyhow!("a mixed-profile publisher thread panicked"))?
            })
            .collect()
    })
}

/// The mixed profile's targets: nothing lost on any channel, RGB-D p99 ≤ 300 µs.
fn print_mixed_targets(rows: &[Row]) {
    let verdict = |ok: bool| if ok { "met" } else { "MISSED" };
    for transport in ["iceoryx2", "unix-socket"] {
        let of: Vec<&Row> = rows.iter().filter(|r| r.transport == transport).collect();
        let lost: u64 = of.iter().map(|r| r.lost).sum();
        let target = if transport == "iceoryx2" {
            "target"
        } else {
            "baseline"
        };
        println!(
            "{target}: {transport} lost 0 on every channel: {lost}, {}",
            verdict(lost == 0)
        );
        if let Some(rgbd) = of.iter().find(|r| r.channel == Some("rgbd")) {
            println!(
                "{target}: {transport} RGB-D p99 ≤ 300 µs: {:.1} µs, {}",
                rgbd.p99_us,
                verdict(rgbd.p99_us <= 300.0)
            );
        }
    }
}

fn run_mixed(args: &Args) -> anyhow::Result<Vec<Row>> {
    ensure!(
        args.duration_s.is_finite() && args.duration_s > 0.0 && args.duration_s <= 3600.0,
        "--duration-s must be in (0, 3600]"
    );
    let mut rows = Vec::new();
    for (index, transport) in ["iceoryx2", "unix-socket"].into_iter().enumerate() {
        eprintln!(
            "{transport}: RGB-D 640×480 at 30 Hz to 3 subscribers + 3 × 256 B at 100 Hz, {} s…",
            args.duration_s
        );
        rows.extend(measure_mixed(args, transport, 100 + index * MIXED.len())?);
    }
    for r in &rows {
        println!(
            "{:<8} {:<12} {:>9} {:>5.0} Hz {} subs: sent {:>5} lost {:>3} | p50 {:>8.1} p99 {:>8.1} max {:>8.1} µs | read p99 {:>8.1} µs | pub p99 {:>8.1} µs",
            r.channel.unwrap_or("-"),
            r.transport,
            size_label(r.size_bytes),
            r.rate_hz,
            r.subscribers,
            r.sent,
            r.lost,
            r.p50_us,
            r.p99_us,
            r.max_us,
            r.read_p99_us,
            r.pub_p99_us
        );
    }
    print_mixed_targets(&rows);
    Ok(rows)
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if args.profile == "mixed" {
        let rows = run_mixed(&args)?;
        if let Some(path) = &args.json {
            std::fs::write(path, serde_json::to_string_pretty(&rows)?)
                .with_context(|| format!("writing {}", path.display()))?;
        }
        if let Some(path) = &args.csv {
            write_csv(path, &rows)?;
        }
        return Ok(());
    }
    ensure!(
        args.rate_hz.is_finite() && args.rate_hz > 0.0 && args.rate_hz <= 100_000.0,
        "--rate-hz must be in (0, 100000]"
    );
    ensure!(args.count > 0, "--count must be positive");
    ensure!(
        (1..=8).contains(&args.subscribers),
        "--subscribers must be 1 to 8"
    );
    let sizes = args
        .sizes
        .iter()
        .map(|s| parse_size(s))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let mut transports = vec!["iceoryx2", "unix-socket"];
    if args.python.is_some() {
        transports.push("iceoryx2-python");
    }
    let mut rows = Vec::new();
    for (index, size) in sizes.iter().enumerate() {
        for (offset, transport) in transports.iter().copied().enumerate() {
            eprintln!(
                "{transport} {}: {} messages at {} Hz to {} subscriber(s)…",
                size_label(*size),
                args.count,
                args.rate_hz,
                args.subscribers
            );
            rows.push(measure(&args, transport, *size, index * 3 + offset)?);
        }
    }
    print_table(&rows);
    print_targets(&rows);
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_string_pretty(&rows)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    if let Some(path) = &args.csv {
        write_csv(path, &rows)?;
    }
    Ok(())
}

/// The subscriber process: receive until the end marker, print one JSON report line.
pub fn run_worker(args: WorkerArgs) -> anyhow::Result<()> {
    let mut report = WorkerReport::default();
    let mut record = |arrival: BenchArrival| {
        if arrival.seq < args.warmup {
            return;
        }
        report.corrupt += u64::from(!arrival.intact);
        report.available_ns.push(arrival.available_ns);
        report.read_ns.push(arrival.read_ns);
    };
    let mode = if args.busy_poll {
        WaitMode::BusyPoll
    } else {
        WaitMode::EventDriven
    };
    let ended = match args.transport.as_str() {
        "iceoryx2" => {
            let bus =
                cgfm_bus::Bus::open(&args.domain, &format!("bench-sub-{}", std::process::id()))?;
            let subscriber = BenchSubscriber::open(&bus, &args.endpoint, args.subscribers)?;
            println!("ready");
            std::io::stdout().flush()?;
            subscriber.run(mode, IDLE_TIMEOUT, &mut record)?
        }
        "unix-socket" => {
            let stream = UnixStream::connect(&args.endpoint)
                .with_context(|| format!("connecting to {}", args.endpoint))?;
            println!("ready");
            std::io::stdout().flush()?;
            socket_subscriber(stream, args.size_bytes, mode, &mut record)?
        }
        other => bail!("unknown transport `{other}`"),
    };
    report.ended = ended;
    println!("{}", serde_json::to_string(&report)?);
    Ok(())
}

/// Reads fixed-size messages from the socket; the copy into user memory is the socket's
/// "available" point, the check of every byte its "read" point.
fn socket_subscriber(
    mut stream: UnixStream,
    size: usize,
    mode: WaitMode,
    each: &mut impl FnMut(BenchArrival),
) -> anyhow::Result<bool> {
    stream.set_read_timeout(Some(IDLE_TIMEOUT))?;
    if mode == WaitMode::BusyPoll {
        stream.set_nonblocking(true)?;
    }
    let mut buffer = vec![0u8; size];
    loop {
        let mut filled = 0;
        let mut idle_since = Instant::now();
        while filled < size {
            match stream.read(&mut buffer[filled..]) {
                Ok(0) => return Ok(false),
                Ok(n) => {
                    filled += n;
                    idle_since = Instant::now();
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    if mode == WaitMode::EventDriven || idle_since.elapsed() >= IDLE_TIMEOUT {
                        return Ok(false);
                    }
                    std::hint::spin_loop();
                }
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e).context("socket read"),
            }
        }
        let available = cgfm_bus::monotonic_now_ns();
        let Some((seq, stamp_ns, intact)) = check_bench_payload(&buffer) else {
            bail!("short socket message");
        };
        let read = cgfm_bus::monotonic_now_ns();
        if seq == END_SEQ {
            return Ok(true);
        }
        each(BenchArrival {
            seq,
            available_ns: available.saturating_sub(stamp_ns),
            read_ns: read.saturating_sub(stamp_ns),
            intact,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse_with_units_and_refuse_nonsense() {
        assert_eq!(parse_size("1KiB").ok(), Some(1024));
        assert_eq!(parse_size("6MiB").ok(), Some(6 << 20));
        assert_eq!(parse_size("4096").ok(), Some(4096));
        for bad in ["8", "1GiB", "x", "17MiB", ""] {
            assert!(parse_size(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn percentiles_are_nearest_rank() {
        let ns: Vec<u64> = (1..=1000).map(|i| i * 1000).collect();
        assert_eq!(percentile_us(&ns, 0.5), 500.0);
        assert_eq!(percentile_us(&ns, 0.999), 999.0);
        assert_eq!(percentile_us(&ns, 1.0), 1000.0);
        assert!(percentile_us(&[], 0.5).is_nan());
    }
}
