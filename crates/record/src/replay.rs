//! [`ReplayStage`]: publishes a recording's robot inputs (`task/goal`,
//! `perception/detections`, `sensor/odometry`, `sensor/rgbd`) again, so that mapping,
//! field, reasoning and planner run on recorded input.
//!
//! - Timed: every message at its recorded time (scaled by `speed`) from the start.
//! - Lock-step: frame by frame, as the lock-step simulator sends them (the new goal, the
//!   frame's detections, odometry, then the frame), the next only after the planner's
//!   action for the current one; each action is compared with the recorded one. Frames
//!   sent again by the recorded simulator (its re-sends) are published once.
//!
//! A recording cut short (a killed recorder, a copy cut mid-chunk) is read up to its last
//! whole chunk; [`RecordingEnd::Truncated`] says where it ends.

use std::path::{Path, PathBuf};
use std::time::Duration;

use cgfm_stage::{Input, Outbox, Stage, StageError};
use cgfm_wire::nav::{Action, NavAction};
use cgfm_wire::perception::DetectionBatch;
use cgfm_wire::sensor::{ODOMETRY, Odometry, RGBD};
use cgfm_wire::task::{Goal, SubtaskResult};
use cgfm_wire::{Channel, Message, decode};

use crate::RecordError;
use crate::raw::{
    self, MESSAGE_ENCODING, META_SCHEMA_ID, META_SCHEMA_VERSION, REPLAYABLE, unpack_frame,
    unpack_frame_header,
};

/// How a replay runs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ReplayMode {
    /// At the recorded pace times `speed` (2.0: twice as fast).
    Timed { speed: f64 },
    /// The next frame after the action for the current one.
    Lockstep,
}

#[derive(Clone, Debug)]
pub struct ReplayConfig {
    pub path: PathBuf,
    /// The channels to publish (a subset of [`REPLAYABLE`]).
    pub channels: Vec<Channel>,
    pub mode: ReplayMode,
    /// Lock-step: publish the current goal and frame again after this long without an
    /// action (stages that start after the replay still get them).
    pub resend_after: Duration,
    /// Lock-step: give up when no action for the current frame came this long.
    pub give_up_after: Duration,
}

impl ReplayConfig {
    pub fn new(path: PathBuf, mode: ReplayMode) -> Self {
        Self {
            path,
            channels: REPLAYABLE.to_vec(),
            mode,
            resend_after: Duration::from_secs(1),
            give_up_after: Duration::from_secs(120),
        }
    }
}

/// Where the readable part of a recording ends.
#[derive(Clone, Debug, PartialEq)]
pub enum RecordingEnd {
    /// The file is whole (it ends with its footer and magic).
    Complete,
    /// The file ends inside a record: everything after the last whole chunk is lost.
    Truncated {
        file_bytes: u64,
        whole_messages: u64,
        /// Seconds from the first to the last whole message.
        last_message_s: f64,
        reason: String,
    },
}

impl std::fmt::Display for RecordingEnd {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RecordingEnd::Complete => write!(f, "complete"),
            RecordingEnd::Truncated {
                file_bytes,
                whole_messages,
                last_message_s,
                reason,
            } => write!(
                f,
                "truncated: the file ({file_bytes} bytes) ends inside a record ({reason}); \
                 {whole_messages} whole messages, the last {last_message_s:.2} s into the \
                 recording"
            ),
        }
    }
}

/// One recorded message of a channel the replay uses.
#[derive(Clone, Debug)]
struct Recorded {
    channel: Channel,
    log_time_ns: u64,
    data: Vec<u8>,
}

/// The replay-relevant part of a recording.
pub struct Recording {
    messages: Vec<Recorded>,
    pub end: RecordingEnd,
    /// Raw channels found in the file, by topic.
    pub topics: Vec<String>,
}

/// Reads the raw channels a replay uses (the replayable ones, `nav/action` and
/// `task/result`) from `path`, up to its last whole chunk. Raw channels recorded with a
/// schema id or version this build does not read are an error naming them.
/// The bytes of the MCAP file at `path`, refused unless they start with MCAP's magic.
pub(crate) fn read_mcap(path: &Path) -> Result<Vec<u8>, RecordError> {
    let bytes = std::fs::read(path).map_err(|source| RecordError::Io {
        path: path.display().to_string(),
        source,
    })?;
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(RecordError::Mcap {
            path: path.display().to_string(),
            source: mcap::McapError::BadMagic,
        });
    }
    Ok(bytes)
}

/// The messages of an MCAP file's bytes, in order; a file without its end (cut, or its
/// writer killed) is read up to where it stops.
pub(crate) fn message_stream<'a>(
    path: &Path,
    bytes: &'a [u8],
) -> Result<mcap::MessageStream<'a>, RecordError> {
    mcap::MessageStream::new_with_options(bytes, mcap::read::Options::IgnoreEndMagic.into())
        .map_err(|source| RecordError::Mcap {
            path: path.display().to_string(),
            source,
        })
}

pub fn read_recording(path: &Path) -> Result<Recording, RecordError> {
    let display = path.display().to_string();
    let bytes = read_mcap(path)?;
    let stream = message_stream(path, &bytes)?;
    let wanted: Vec<Channel> = REPLAYABLE
        .iter()
        .copied()
        .chain([NavAction::CHANNEL, SubtaskResult::CHANNEL])
        .collect();
    let mut messages = Vec::new();
    let mut topics: Vec<String> = Vec::new();
    let mut whole: u64 = 0;
    let (mut first_ns, mut last_ns) = (None, 0u64);
    let mut end = RecordingEnd::Complete;
    for (count, message) in (1_u64..).zip(stream) {
        let message = match message {
            Ok(message) => message,
            Err(error) => {
                end = RecordingEnd::Truncated {
                    file_bytes: bytes.len() as u64,
                    whole_messages: whole,
                    last_message_s: first_ns
                        .map_or(0.0, |first| last_ns.saturating_sub(first) as f64 * 1e-9),
                    reason: error.to_string(),
                };
                break;
            }
        };
        whole = count;
        first_ns.get_or_insert(message.log_time);
        last_ns = last_ns.max(message.log_time);
        let channel = &message.channel;
        if channel.message_encoding != MESSAGE_ENCODING {
            continue;
        }
        if !topics.contains(&channel.topic) {
            topics.push(channel.topic.clone());
        }
        let Some(wire) = wanted.iter().find(|c| c.name == channel.topic).copied() else {
            continue;
        };
        let schema = raw::schema_named(wire.name)?;
        let recorded = (
            channel.metadata.get(META_SCHEMA_ID).map(String::as_str),
            channel
                .metadata
                .get(META_SCHEMA_VERSION)
                .map(String::as_str),
        );
        let expected = (schema.schema_id.to_string(), schema.version.to_string());
        if recorded != (Some(expected.0.as_str()), Some(expected.1.as_str())) {
            return Err(RecordError::BadRecord {
                path: display,
                topic: channel.topic.clone(),
                reason: format!(
                    "recorded as schema id {:?} version {:?}; this build reads id {} version {}",
                    recorded.0, recorded.1, expected.0, expected.1
                ),
            });
        }
        messages.push(Recorded {
            channel: wire,
            log_time_ns: message.log_time,
            data: message.data.into_owned(),
        });
    }
    Ok(Recording {
        messages,
        end,
        topics,
    })
}

/// The inputs of one lock-step frame, in the order the simulator sends them.
#[derive(Clone, Debug, Default)]
struct FrameInputs {
    seq: u64,
    /// The goal, when this frame starts a subtask.
    goal: Option<Vec<u8>>,
    detections: Option<Vec<u8>>,
    odometry: Option<Vec<u8>>,
    frame: Option<Vec<u8>>,
    recorded_action: Option<Action>,
}

impl FrameInputs {
    fn slot(&mut self, channel: Channel) -> Option<&mut Option<Vec<u8>>> {
        if channel == DetectionBatch::CHANNEL {
            Some(&mut self.detections)
        } else if channel == ODOMETRY {
            Some(&mut self.odometry)
        } else if channel == RGBD {
            Some(&mut self.frame)
        } else {
            None
        }
    }
}

fn frame_seq_of(recorded: &Recorded) -> Result<u64, String> {
    let channel = recorded.channel;
    if channel == RGBD {
        unpack_frame_header(&recorded.data).map(|(h, _)| h.seq)
    } else if channel == ODOMETRY {
        decode::<Odometry>(&recorded.data)
            .map(|o| o.frame_seq)
            .map_err(|e| e.to_string())
    } else {
        decode::<DetectionBatch>(&recorded.data)
            .map(|d| d.frame_seq)
            .map_err(|e| e.to_string())
    }
}

/// The recording's lock-step frames, each with every channel in `channels` that the
/// recording has; a last frame missing one (cut off) is left out. Each subtask's goal
/// goes with the first frame whose odometry names that subtask (the recorder may have
/// logged a goal just after that frame's other inputs); without odometry, with the first
/// frame logged after it.
fn lockstep_frames(
    recording: &Recording,
    channels: &[Channel],
    path: &str,
) -> Result<Vec<FrameInputs>, RecordError> {
    let bad = |recorded: &Recorded, reason: String| RecordError::BadRecord {
        path: path.to_owned(),
        topic: recorded.channel.name.to_owned(),
        reason,
    };
    let mut frames: Vec<FrameInputs> = Vec::new();
    // Each subtask's goal once, in order, with the number of frames logged before it.
    let mut goals: Vec<(u32, Vec<u8>, usize)> = Vec::new();
    let mut goal_key: Option<(String, u32)> = None;
    let mut subtasks: Vec<Option<u32>> = Vec::new();
    for recorded in &recording.messages {
        let channel = recorded.channel;
        if channel == NavAction::CHANNEL {
            let action =
                decode::<NavAction>(&recorded.data).map_err(|e| bad(recorded, e.to_string()))?;
            if let Some(frame) = frames.iter_mut().rev().find(|f| f.seq == action.frame_seq) {
                frame.recorded_action.get_or_insert(action.action);
            }
            continue;
        }
        if !channels.contains(&channel) {
            continue;
        }
        if channel == Goal::CHANNEL {
            let goal = decode::<Goal>(&recorded.data).map_err(|e| bad(recorded, e.to_string()))?;
            let key = (goal.episode_id, goal.subtask_index);
            if goal_key.as_ref() != Some(&key) {
                goals.push((key.1, recorded.data.clone(), frames.len()));
                goal_key = Some(key);
            }
            continue;
        }
        let seq = frame_seq_of(recorded).map_err(|e| bad(recorded, e))?;
        let last_seq = frames.last().map(|f| f.seq);
        if last_seq.is_none_or(|last| seq > last) {
            frames.push(FrameInputs {
                seq,
                ..FrameInputs::default()
            });
            subtasks.push(None);
        } else if last_seq != Some(seq) {
            // A re-send of a frame already acted on.
            continue;
        }
        if channel == ODOMETRY
            && let Some(subtask) = subtasks.last_mut()
        {
            *subtask = decode::<Odometry>(&recorded.data)
                .ok()
                .map(|o| o.subtask_index);
        }
        if let Some(slot) = frames.last_mut().and_then(|f| f.slot(channel)) {
            slot.get_or_insert_with(|| recorded.data.clone());
        }
    }
    let mut goals = goals.into_iter().peekable();
    let mut previous: Option<u32> = None;
    for (index, (frame, subtask)) in frames.iter_mut().zip(&subtasks).enumerate() {
        let starts = match subtask {
            Some(subtask) => previous != Some(*subtask),
            None => goals.peek().is_some_and(|(_, _, before)| *before <= index),
        };
        if starts && let Some((goal_subtask, bytes, _)) = goals.next() {
            frame.goal = Some(bytes);
            previous = Some(subtask.unwrap_or(goal_subtask));
        }
    }
    let present: Vec<Channel> = channels
        .iter()
        .copied()
        .filter(|c| *c != Goal::CHANNEL)
        .filter(|c| recording.topics.iter().any(|t| t == c.name))
        .collect();
    while let Some(last) = frames.last_mut() {
        if present
            .iter()
            .all(|c| last.slot(*c).is_some_and(|s| s.is_some()))
        {
            break;
        }
        tracing::warn!(
            frame = last.seq,
            "the recording's last frame is incomplete; left out"
        );
        frames.pop();
    }
    // A lock-step graph waits for every input of a frame: one missing would stall it.
    for frame in &mut frames {
        if let Some(missing) = present
            .iter()
            .find(|c| frame.slot(**c).is_none_or(|s| s.is_none()))
        {
            return Err(RecordError::BadRecord {
                path: path.to_owned(),
                topic: missing.name.to_owned(),
                reason: format!(
                    "frame {} was not recorded on it (the recorder dropped it: see the file's \
                     cgfm.recorder metadata); a lock-step replay cannot skip it",
                    frame.seq
                ),
            });
        }
    }
    Ok(frames)
}

/// What a finished replay did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ReplayOutcome {
    /// Lock-step frames (or timed messages) published.
    pub published: u64,
    /// Lock-step frames whose action was compared with a recorded one.
    pub actions_compared: u64,
    /// (frame, recorded action, replayed action) where they differ.
    pub mismatches: Vec<(u64, Action, Action)>,
    /// The recorded subtask results, in order.
    pub results: Vec<SubtaskResult>,
    /// Robot positions per subtask from the recorded odometry, metres.
    pub trajectories: Vec<Vec<[f64; 2]>>,
    pub episode_id: Option<String>,
    /// The frame the replay stopped waiting for (lock-step, gave up).
    pub stalled_at: Option<u64>,
}

enum Plan {
    Timed {
        speed: f64,
        messages: Vec<Recorded>,
        next: usize,
        start_ns: u64,
        started_at: Option<Duration>,
    },
    Lockstep {
        frames: Vec<FrameInputs>,
        /// Index of the frame published and waiting for its action.
        current: Option<usize>,
        goal: Option<Vec<u8>>,
        last_sent: Duration,
        waiting_since: Duration,
    },
}

pub struct ReplayStage {
    plan: Plan,
    channels: Vec<Channel>,
    config: ReplayConfig,
    outcome: ReplayOutcome,
    end: RecordingEnd,
    now: Duration,
    done: bool,
}

impl ReplayStage {
    /// Reads the recording (see [`read_recording`]) and plans the replay.
    pub fn new(config: ReplayConfig) -> Result<Self, RecordError> {
        let recording = read_recording(&config.path)?;
        let path = config.path.display().to_string();
        let channels: Vec<Channel> = config
            .channels
            .iter()
            .copied()
            .filter(|c| recording.topics.iter().any(|t| t == c.name))
            .collect();
        if channels.is_empty() {
            return Err(RecordError::NothingToReplay {
                path,
                found: recording.topics.join(", "),
            });
        }
        let mut outcome = ReplayOutcome::default();
        for recorded in &recording.messages {
            if recorded.channel == SubtaskResult::CHANNEL {
                let result = decode::<SubtaskResult>(&recorded.data).map_err(|e| {
                    RecordError::BadRecord {
                        path: path.clone(),
                        topic: recorded.channel.name.to_owned(),
                        reason: e.to_string(),
                    }
                })?;
                outcome
                    .episode_id
                    .get_or_insert_with(|| result.episode_id.clone());
                outcome.results.push(result);
            }
        }
        let plan = match config.mode {
            ReplayMode::Timed { speed } => {
                let messages: Vec<Recorded> = recording
                    .messages
                    .iter()
                    .filter(|m| channels.contains(&m.channel))
                    .cloned()
                    .collect();
                Plan::Timed {
                    speed,
                    start_ns: messages.first().map_or(0, |m| m.log_time_ns),
                    messages,
                    next: 0,
                    started_at: None,
                }
            }
            ReplayMode::Lockstep => Plan::Lockstep {
                frames: lockstep_frames(&recording, &channels, &path)?,
                current: None,
                goal: None,
                last_sent: Duration::ZERO,
                waiting_since: Duration::ZERO,
            },
        };
        Ok(Self {
            plan,
            channels,
            config,
            outcome,
            end: recording.end,
            now: Duration::ZERO,
            done: false,
        })
    }

    /// Where the recording's readable part ends.
    pub fn end(&self) -> &RecordingEnd {
        &self.end
    }

    pub fn outcome(&self) -> &ReplayOutcome {
        &self.outcome
    }

    /// Lock-step frames (or timed messages) the replay will publish.
    pub fn planned(&self) -> usize {
        match &self.plan {
            Plan::Timed { messages, .. } => messages.len(),
            Plan::Lockstep { frames, .. } => frames.len(),
        }
    }

    fn note_odometry(&mut self, bytes: &[u8]) {
        if let Ok(odometry) = decode::<Odometry>(bytes) {
            let subtask = odometry.subtask_index as usize;
            while self.outcome.trajectories.len() <= subtask {
                self.outcome.trajectories.push(Vec::new());
            }
            if let Some(t) = self.outcome.trajectories.get_mut(subtask) {
                t.push([odometry.x_m, odometry.y_m]);
            }
        }
    }
}

/// Publishes one recorded message on its channel.
fn publish(channel: Channel, bytes: &[u8], out: &mut dyn Outbox) -> Result<(), StageError> {
    if channel == RGBD {
        let mut unpacked = Ok(());
        out.frame(&mut |frame| unpacked = unpack_frame(bytes, frame))?;
        unpacked.map_err(|reason| StageError::bad_input(RGBD.name, reason))
    } else {
        out.bytes(channel, bytes)
    }
}

impl ReplayStage {
    /// Lock-step: publishes frame `index` (and the goal it starts, or on a re-send the
    /// current goal).
    fn send_frame(&mut self, index: usize, out: &mut dyn Outbox) -> Result<(), StageError> {
        let Plan::Lockstep {
            frames,
            current,
            goal,
            last_sent,
            waiting_since,
        } = &mut self.plan
        else {
            return Ok(());
        };
        let Some(frame) = frames.get(index) else {
            return Ok(());
        };
        let first_time = *current != Some(index);
        if let Some(new_goal) = &frame.goal {
            *goal = Some(new_goal.clone());
        }
        if let Some(goal) = goal
            .as_ref()
            .filter(|_| self.channels.contains(&Goal::CHANNEL))
        {
            out.bytes(Goal::CHANNEL, goal)?;
        }
        let mut odometry = None;
        for (channel, bytes) in [
            (DetectionBatch::CHANNEL, &frame.detections),
            (ODOMETRY, &frame.odometry),
            (RGBD, &frame.frame),
        ] {
            if let Some(bytes) = bytes {
                publish(channel, bytes, out)?;
                if channel == ODOMETRY {
                    odometry = Some(bytes.clone());
                }
            }
        }
        *last_sent = self.now;
        if first_time {
            *current = Some(index);
            *waiting_since = self.now;
            self.outcome.published += 1;
            if let Some(bytes) = odometry {
                self.note_odometry(&bytes);
            }
        }
        Ok(())
    }

    fn on_action(&mut self, action: &NavAction, out: &mut dyn Outbox) -> Result<(), StageError> {
        let Plan::Lockstep {
            frames, current, ..
        } = &self.plan
        else {
            return Ok(());
        };
        let Some(index) = *current else {
            return Ok(());
        };
        let Some(frame) = frames.get(index) else {
            return Ok(());
        };
        if frame.seq != action.frame_seq {
            // A repeated action for a frame already acted on.
            return Ok(());
        }
        if let Some(recorded) = frame.recorded_action {
            self.outcome.actions_compared += 1;
            if recorded != action.action {
                if self.outcome.mismatches.is_empty() {
                    tracing::warn!(
                        frame = frame.seq,
                        ?recorded,
                        replayed = ?action.action,
                        "the replayed graph acted differently from the recorded one"
                    );
                }
                self.outcome
                    .mismatches
                    .push((frame.seq, recorded, action.action));
            }
        }
        if index + 1 >= frames.len() {
            self.done = true;
            return Ok(());
        }
        self.send_frame(index + 1, out)
    }
}

impl Stage for ReplayStage {
    fn inputs(&self) -> Vec<Channel> {
        match self.config.mode {
            ReplayMode::Lockstep => vec![NavAction::CHANNEL],
            ReplayMode::Timed { .. } => Vec::new(),
        }
    }

    fn outputs(&self) -> Vec<Channel> {
        self.channels.clone()
    }

    fn handle(&mut self, input: Input<'_>, out: &mut dyn Outbox) -> Result<(), StageError> {
        let Input::Message { channel, bytes } = input else {
            return Ok(());
        };
        if channel != NavAction::CHANNEL || self.done {
            return Ok(());
        }
        let action = decode::<NavAction>(bytes)
            .map_err(|e| StageError::bad_input(NavAction::CHANNEL.name, e))?;
        self.on_action(&action, out)
    }

    fn tick(&mut self, now: Duration, out: &mut dyn Outbox) -> Result<(), StageError> {
        self.now = now;
        if self.done {
            return Ok(());
        }
        match &mut self.plan {
            Plan::Timed {
                speed,
                messages,
                next,
                start_ns,
                started_at,
            } => {
                let started = *started_at.get_or_insert(now);
                let recorded_ns = ((now - started).as_secs_f64() * *speed * 1e9) as u64;
                let mut odometry = Vec::new();
                while let Some(m) = messages.get(*next) {
                    if m.log_time_ns.saturating_sub(*start_ns) > recorded_ns {
                        break;
                    }
                    publish(m.channel, &m.data, out)?;
                    if m.channel == ODOMETRY {
                        odometry.push(m.data.clone());
                    }
                    *next += 1;
                    self.outcome.published += 1;
                }
                if *next >= messages.len() {
                    self.done = true;
                }
                for bytes in odometry {
                    self.note_odometry(&bytes);
                }
                Ok(())
            }
            Plan::Lockstep {
                frames,
                current,
                last_sent,
                waiting_since,
                ..
            } => {
                let Some(index) = *current else {
                    if frames.is_empty() {
                        self.done = true;
                        return Ok(());
                    }
                    return self.send_frame(0, out);
                };
                if now.saturating_sub(*waiting_since) > self.config.give_up_after {
                    let seq = frames.get(index).map_or(0, |f| f.seq);
                    self.outcome.stalled_at = Some(seq);
                    return Err(StageError::Failed {
                        stage: "replay".to_owned(),
                        reason: format!(
                            "no nav/action for frame {seq} after {:.0} s: is the graph \
                             (mapping, field, reasoning, planner) running in this domain?",
                            self.config.give_up_after.as_secs_f64()
                        ),
                    });
                }
                if now.saturating_sub(*last_sent) >= self.config.resend_after {
                    return self.send_frame(index, out);
                }
                Ok(())
            }
        }
    }

    fn done(&self) -> bool {
        self.done
    }

    fn gauges(&self) -> Vec<(&'static str, f64)> {
        vec![
            ("published", self.outcome.published as f64),
            ("mismatches", self.outcome.mismatches.len() as f64),
        ]
    }
}
