//! [`RecorderStage`]: subscribes to the chosen channels and writes them to an MCAP file.
//!
//! `handle` only copies the message into a bounded queue; a writer thread turns each
//! entry into its raw record and viewer records, compresses chunks (zstd) and writes the
//! file. When the queue is full the entry is dropped and counted per channel, so the
//! recorder never makes a lossless writer wait. Frames and grids arrive latest-only
//! anyway: frames the recorder never saw are counted from the gaps in their sequence
//! numbers. The counts go into the file's `cgfm.recorder` metadata record when it closes.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::thread::JoinHandle;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use cgfm_stage::{Input, Outbox, Stage, StageError};
use cgfm_wire::Channel;
use cgfm_wire::map::OCCUPANCY;
use cgfm_wire::sensor::RGBD;

use crate::RecordError;
use crate::raw::{self, MESSAGE_ENCODING, META_SCHEMA_ID, META_SCHEMA_VERSION, RawSchema};
use crate::viewer::{ViewerState, ViewerTopic};

/// What to record, where, and for how long.
#[derive(Clone, Debug)]
pub struct RecorderConfig {
    pub path: PathBuf,
    /// The raw channels; each also feeds the viewer channels made from it.
    pub channels: Vec<Channel>,
    /// Also write colour and depth images on the viewer channels.
    pub images: bool,
    /// Stop after this long (`None`: until told to stop).
    pub duration: Option<Duration>,
    /// Entries the queue to the writer holds before the recorder drops.
    pub queue_len: usize,
}

impl RecorderConfig {
    pub const DEFAULT_QUEUE_LEN: usize = 512;
}

struct Entry {
    channel: Channel,
    log_time_ns: u64,
    bytes: Vec<u8>,
}

/// What the writer thread reports when it closes the file.
#[derive(Debug)]
struct Written {
    messages: u64,
}

pub struct RecorderStage {
    channels: Vec<Channel>,
    queue: Option<SyncSender<Entry>>,
    writer: Option<JoinHandle<Result<Written, RecordError>>>,
    duration: Option<Duration>,
    now: Duration,
    /// Entries dropped because the writer fell behind, per channel.
    dropped: BTreeMap<&'static str, u64>,
    /// Frames published that the recorder never saw (latest-only skipped them).
    frames_skipped: u64,
    last_frame_seq: Option<u64>,
    queued: u64,
    path: PathBuf,
}

fn wall_clock_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

impl RecorderStage {
    /// Creates the file and starts the writer thread.
    pub fn new(config: RecorderConfig) -> Result<Self, RecordError> {
        let io = |source| RecordError::Io {
            path: config.path.display().to_string(),
            source,
        };
        if let Some(parent) = config.path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(io)?;
        }
        let file = File::create(&config.path).map_err(io)?;
        let writer = McapOut::create(file, &config.path, &config.channels, config.images)?;
        let (queue, entries) = sync_channel(config.queue_len.max(1));
        let writer = std::thread::Builder::new()
            .name("mcap-writer".to_owned())
            .spawn(move || writer.run(entries))
            .map_err(io)?;
        Ok(Self {
            channels: config.channels,
            queue: Some(queue),
            writer: Some(writer),
            duration: config.duration,
            now: Duration::ZERO,
            dropped: BTreeMap::new(),
            frames_skipped: 0,
            last_frame_seq: None,
            queued: 0,
            path: config.path,
        })
    }

    fn enqueue(&mut self, channel: Channel, bytes: Vec<u8>) -> Result<(), StageError> {
        let Some(queue) = &self.queue else {
            return Ok(());
        };
        let entry = Entry {
            channel,
            log_time_ns: wall_clock_ns(),
            bytes,
        };
        match queue.try_send(entry) {
            Ok(()) => {
                self.queued += 1;
                Ok(())
            }
            Err(TrySendError::Full(_)) => {
                *self.dropped.entry(channel.name).or_default() += 1;
                Ok(())
            }
            Err(TrySendError::Disconnected(_)) => {
                self.queue = None;
                Err(self.writer_error().into())
            }
        }
    }

    /// Closes the queue and waits for the writer to finish the file.
    fn close(&mut self) -> Result<Option<Written>, RecordError> {
        self.queue = None;
        let Some(writer) = self.writer.take() else {
            return Ok(None);
        };
        match writer.join() {
            Ok(result) => result.map(Some),
            Err(_) => Err(RecordError::WriterGone("the writer thread panicked".into())),
        }
    }

    fn writer_error(&mut self) -> RecordError {
        match self.close() {
            Err(error) => error,
            Ok(_) => RecordError::WriterGone("it stopped early".into()),
        }
    }

    fn dropped_total(&self) -> u64 {
        self.dropped.values().sum()
    }
}

impl Stage for RecorderStage {
    fn inputs(&self) -> Vec<Channel> {
        self.channels.clone()
    }

    fn handle(&mut self, input: Input<'_>, _out: &mut dyn Outbox) -> Result<(), StageError> {
        match input {
            Input::Frame(frame) => {
                let seq = frame.header.seq;
                if let Some(last) = self.last_frame_seq.filter(|last| seq > *last) {
                    self.frames_skipped += seq - last - 1;
                }
                self.last_frame_seq = Some(seq);
                self.enqueue(RGBD, raw::pack_frame(frame))
            }
            Input::Grid(grid) => self.enqueue(OCCUPANCY, raw::pack_grid(grid)),
            Input::Message { channel, bytes } => self.enqueue(channel, bytes.to_vec()),
        }
    }

    fn tick(&mut self, now: Duration, _out: &mut dyn Outbox) -> Result<(), StageError> {
        self.now = now;
        if self.writer.as_ref().is_some_and(JoinHandle::is_finished) {
            return Err(self.writer_error().into());
        }
        Ok(())
    }

    fn gauges(&self) -> Vec<(&'static str, f64)> {
        vec![
            ("recorded", self.queued as f64),
            ("dropped", self.dropped_total() as f64),
            ("frames_skipped", self.frames_skipped as f64),
        ]
    }

    fn done(&self) -> bool {
        self.duration.is_some_and(|d| self.now >= d)
    }

    fn drains_on_stop(&self) -> bool {
        true
    }

    fn finish(&mut self) -> Result<(), StageError> {
        if let Some(queue) = &self.queue {
            let mut counts: Vec<(String, String)> = self
                .dropped
                .iter()
                .map(|(channel, n)| (format!("dropped {channel}"), n.to_string()))
                .collect();
            counts.push(("frames_skipped".into(), self.frames_skipped.to_string()));
            counts.push(("queued".into(), self.queued.to_string()));
            // The writer turns this entry into the metadata record.
            let _ = queue.send(Entry {
                channel: STATS,
                log_time_ns: wall_clock_ns(),
                bytes: encode_stats(&counts),
            });
        }
        let written = self.close()?;
        tracing::info!(
            path = %self.path.display(),
            messages = written.map_or(0, |w| w.messages),
            dropped = self.dropped_total(),
            frames_skipped = self.frames_skipped,
            "recording closed"
        );
        Ok(())
    }
}

/// The pseudo-channel of the final statistics entry (never a bus channel).
const STATS: Channel = Channel {
    name: "cgfm.recorder",
    delivery: cgfm_wire::Delivery::LatestOnly,
};

fn encode_stats(counts: &[(String, String)]) -> Vec<u8> {
    counts
        .iter()
        .map(|(k, v)| format!("{k}\t{v}\n"))
        .collect::<String>()
        .into_bytes()
}

fn decode_stats(bytes: &[u8]) -> BTreeMap<String, String> {
    String::from_utf8_lossy(bytes)
        .lines()
        .filter_map(|line| line.split_once('\t'))
        .map(|(k, v)| (k.to_owned(), v.to_owned()))
        .collect()
}

/// The MCAP writer and the channel ids it registered.
struct McapOut {
    writer: mcap::Writer<BufWriter<File>>,
    path: String,
    raw: BTreeMap<&'static str, u16>,
    viewer: BTreeMap<ViewerTopic, u16>,
    state: ViewerState,
    sequence: u32,
    messages: u64,
}

impl McapOut {
    fn create(
        file: File,
        path: &Path,
        channels: &[Channel],
        images: bool,
    ) -> Result<Self, RecordError> {
        let path = path.display().to_string();
        let mcap = |source| RecordError::Mcap {
            path: path.clone(),
            source,
        };
        let mut writer = mcap::WriteOptions::new()
            .profile("cgfm")
            .library(format!("cgfm-record {}", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Zstd))
            // One core for compression: the graph needs the others.
            .compression_threads(0)
            .create(BufWriter::new(file))
            .map_err(mcap)?;
        let mut raw_ids = BTreeMap::new();
        for channel in channels {
            let schema: RawSchema = raw::schema_named(channel.name)?;
            let schema_id = writer
                .add_schema(
                    schema.name,
                    schema.encoding,
                    schema.description().as_bytes(),
                )
                .map_err(mcap)?;
            let metadata = BTreeMap::from([
                (META_SCHEMA_ID.to_owned(), schema.schema_id.to_string()),
                (META_SCHEMA_VERSION.to_owned(), schema.version.to_string()),
            ]);
            let id = writer
                .add_channel(schema_id, channel.name, MESSAGE_ENCODING, &metadata)
                .map_err(mcap)?;
            raw_ids.insert(channel.name, id);
        }
        let mut viewer_ids = BTreeMap::new();
        for topic in ViewerTopic::ALL {
            let is_image = matches!(topic, ViewerTopic::Color | ViewerTopic::Depth);
            if is_image && !images {
                continue;
            }
            let Some(schema) = topic.schema() else {
                continue;
            };
            let schema_id = writer
                .add_schema(&schema.name, &schema.encoding, &schema.data)
                .map_err(mcap)?;
            let id = writer
                .add_channel(schema_id, topic.topic(), "protobuf", &BTreeMap::new())
                .map_err(mcap)?;
            viewer_ids.insert(topic, id);
        }
        Ok(Self {
            writer,
            path,
            raw: raw_ids,
            viewer: viewer_ids,
            state: ViewerState::new(images),
            sequence: 0,
            messages: 0,
        })
    }

    fn mcap_error(&self, source: mcap::McapError) -> RecordError {
        RecordError::Mcap {
            path: self.path.clone(),
            source,
        }
    }

    fn write(&mut self, channel_id: u16, log_time_ns: u64, data: &[u8]) -> Result<(), RecordError> {
        self.sequence = self.sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: self.sequence,
            log_time: log_time_ns,
            publish_time: log_time_ns,
        };
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(|e| self.mcap_error(e))?;
        self.messages += 1;
        Ok(())
    }

    fn run(mut self, entries: Receiver<Entry>) -> Result<Written, RecordError> {
        for entry in entries {
            if entry.channel == STATS {
                let metadata = mcap::records::Metadata {
                    name: STATS.name.to_owned(),
                    metadata: decode_stats(&entry.bytes),
                };
                self.writer
                    .write_metadata(&metadata)
                    .map_err(|e| self.mcap_error(e))?;
                continue;
            }
            if let Some(id) = self.raw.get(entry.channel.name).copied() {
                self.write(id, entry.log_time_ns, &entry.bytes)?;
            }
            let viewer = self
                .state
                .convert(entry.channel, &entry.bytes, entry.log_time_ns);
            for message in viewer {
                if let Some(id) = self.viewer.get(&message.topic).copied() {
                    self.write(id, entry.log_time_ns, &message.data)?;
                }
            }
        }
        self.writer.finish().map_err(|e| self.mcap_error(e))?;
        Ok(Written {
            messages: self.messages,
        })
    }
}
