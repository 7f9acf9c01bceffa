//! Bad input into the mapping stage, fed by the simulator stage's frames: a frame with an
//! impossible size, a frame whose checksum lies, undecodable messages and detections at
//! NaN positions each get a typed `BadInput` error or are counted, and the good frames
//! around them are integrated as if nothing happened. NaN and infinite depth are
//! counted, never written. In lock-step, mapping integrates frame N + 1 only once
//! reasoning's verdicts for frame N are in (the verdict gate), and a verdict sent again is
//! not recorded twice.

// Helpers outside `#[test]` functions are test code too; clippy.toml's allow-*-in-tests
// covers only the test functions themselves.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

use cgfm_agent::AgentConfig;
use cgfm_agent::mapping::MapBuilder;
use cgfm_embed::{EmbedderOptions, ModelPaths, TextEmbedder};
use cgfm_sim_stage::{SimStage, SimStageConfig, demo_episode};
use cgfm_stage::{Input, Outbox, Stage, StageError};
use cgfm_stages::{MappingStage, MappingStageConfig};
use cgfm_wire::graph::{DELTA, GraphDeltaBatch};
use cgfm_wire::map::{MAX_CELLS, OccupancyGrid, OccupancyHeader};
use cgfm_wire::nav::{ACTION, Action, NavAction};
use cgfm_wire::perception::{DETECTIONS, DetectionBatch};
use cgfm_wire::reason::{VERDICT, Verdict};
use cgfm_wire::sensor::{MAX_PIXELS, ODOMETRY, Odometry, RgbdFrame, RgbdHeader};
use cgfm_wire::{Channel, decode, encode};
use std::sync::Arc;
use std::time::Duration;

/// Keeps the last frame and every message published.
struct Recorder {
    frame: Box<RgbdFrame>,
    grid: Box<OccupancyGrid>,
    grids: usize,
    messages: Vec<(Channel, Vec<u8>)>,
}

impl Recorder {
    fn new() -> Self {
        Self {
            frame: Box::new(RgbdFrame {
                header: RgbdHeader::default(),
                rgb: [0; 3 * MAX_PIXELS],
                depth_m: [0.0; MAX_PIXELS],
            }),
            grid: Box::new(OccupancyGrid {
                header: OccupancyHeader::default(),
                cells: [0; MAX_CELLS],
            }),
            grids: 0,
            messages: Vec::new(),
        }
    }

    fn take(&mut self, channel: Channel) -> Vec<Vec<u8>> {
        let (taken, kept) = std::mem::take(&mut self.messages)
            .into_iter()
            .partition(|(c, _)| *c == channel);
        self.messages = kept;
        taken.into_iter().map(|(_, b)| b).collect()
    }
}

impl Outbox for Recorder {
    fn frame(&mut self, write: &mut dyn FnMut(&mut RgbdFrame)) -> Result<(), StageError> {
        write(&mut self.frame);
        Ok(())
    }
    fn grid(&mut self, write: &mut dyn FnMut(&mut OccupancyGrid)) -> Result<(), StageError> {
        write(&mut self.grid);
        self.grids += 1;
        Ok(())
    }
    fn bytes(&mut self, channel: Channel, bytes: &[u8]) -> Result<(), StageError> {
        self.messages.push((channel, bytes.to_vec()));
        Ok(())
    }
}

fn message<'a>(channel: Channel, bytes: &'a [u8]) -> Input<'a> {
    Input::Message { channel, bytes }
}

fn is_bad_input(result: &Result<(), StageError>) -> bool {
    matches!(result, Err(StageError::BadInput { .. }))
}

#[test]
fn bad_frames_and_messages_are_refused_and_counted_good_ones_integrate() {
    on_a_big_stack(run);
}

/// The demo simulator of seed 1 (one subtask) and a mapping stage with `config`.
fn sim_and_mapping(config: MappingStageConfig) -> (SimStage, MappingStage) {
    let embedder = Arc::new(
        TextEmbedder::new(
            &ModelPaths::discover().expect("text embedder (scripts/setup.sh installs it)"),
            EmbedderOptions {
                max_batch: 1,
                ..EmbedderOptions::default()
            },
        )
        .expect("embedder"),
    );
    let demo = demo_episode(1, (1, 1), 50).expect("episode");
    let sim = SimStage::new(
        demo.scene,
        demo.episode,
        demo.run.sim,
        SimStageConfig::default(),
    )
    .expect("sim");
    let mapping = MappingStage::new(MapBuilder::new(AgentConfig::default(), embedder), config)
        .expect("mapping");
    (sim, mapping)
}

/// Frames are 2 MiB values: runs `test` on a thread with room for them.
fn on_a_big_stack(test: fn()) {
    std::thread::Builder::new()
        .stack_size(64 << 20)
        .spawn(test)
        .expect("spawn")
        .join()
        .expect("test passed");
}

fn run() {
    let (mut sim, mut mapping) = sim_and_mapping(MappingStageConfig::default());
    let mut sim_out = Recorder::new();
    let mut map_out = Recorder::new();
    sim.tick(Duration::ZERO, &mut sim_out).expect("first frame");
    let good = sim_out.frame.header;

    // 1. An impossible size: refused with a typed error, nothing integrated.
    sim_out.frame.header.width = 100_000;
    let first = mapping.handle(Input::Frame(&sim_out.frame), &mut map_out);
    assert!(is_bad_input(&first), "impossible size: {first:?}");
    assert_eq!(map_out.grids, 0);

    // 2. A checksum that lies (a flipped depth byte after sealing): refused.
    sim_out.frame.header = good;
    sim_out.frame.depth_m[10] += 1.0;
    let result = mapping.handle(Input::Frame(&sim_out.frame), &mut map_out);
    assert!(is_bad_input(&result), "checksum: {result:?}");
    sim_out.frame.depth_m[10] -= 1.0;

    // 3. Undecodable messages on every input channel: typed errors.
    for channel in [
        DETECTIONS,
        ODOMETRY,
        cgfm_wire::reason::VERDICT,
        cgfm_wire::task::GOAL,
    ] {
        let result = mapping.handle(message(channel, &[0xde, 0xad, 0xbe, 0xef]), &mut map_out);
        assert!(is_bad_input(&result), "{}: {result:?}", channel.name);
    }

    // 4. The good frame, with NaN and infinite depth in it and one detection at a NaN
    // position: integrated; the bad pixels and the detection are counted.
    let n = (good.width * good.height) as usize;
    for i in (0..n).step_by(7) {
        sim_out.frame.depth_m[i] = if i % 2 == 0 { f32::NAN } else { f32::INFINITY };
    }
    sim_out.frame.seal();
    let mut detections = DetectionBatch {
        frame_seq: good.seq,
        stamp_ns: good.stamp_ns,
        detections: Vec::new(),
    };
    for bytes in sim_out.take(DETECTIONS) {
        detections = decode(&bytes).expect("detections");
    }
    let total = detections.detections.len();
    assert!(total > 0, "the first view sees objects");
    detections.detections[0].centroid_world.x = f64::NAN;
    let bytes = encode(&detections).expect("encode");
    mapping
        .handle(message(DETECTIONS, &bytes), &mut map_out)
        .expect("detections");
    let odometry: Vec<Odometry> = sim_out
        .take(ODOMETRY)
        .iter()
        .map(|b| decode(b).expect("odometry"))
        .collect();
    mapping
        .handle(
            message(ODOMETRY, &encode(&odometry[0]).expect("encode")),
            &mut map_out,
        )
        .expect("odometry");
    mapping
        .handle(Input::Frame(&sim_out.frame), &mut map_out)
        .expect("the good frame integrates");
    assert_eq!(map_out.grids, 1, "one grid published");
    let batches: Vec<GraphDeltaBatch> = map_out
        .take(DELTA)
        .iter()
        .map(|b| decode(b).expect("batch"))
        .collect();
    assert_eq!(batches.len(), 1);
    assert_eq!(batches[0].seq, 1);
    assert_eq!(batches[0].assignments.len(), total - 1);
    assert!(mapping.graph().node_count() > 0);
    let counters = mapping.counters();
    let counter = |name: &str| {
        counters
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, v)| *v)
            .unwrap_or(-1.0)
    };
    assert_eq!(counter("rejected_frames"), 2.0);
    assert_eq!(counter("rejected_detections"), 1.0);
    // Mapping reads every second pixel each way (DepthMapConfig::pixel_stride 2).
    assert!(
        counter("non_finite_depth_px") >= 0.9 * (n / 28) as f64,
        "non-finite depth counted: {counters:?}"
    );
    // No cell of the grid holds an invalid byte.
    let grid = map_out.grid.to_core().expect("the published grid is valid");
    assert!(!grid.is_empty());
}

#[test]
fn lockstep_mapping_waits_for_the_verdicts_of_the_previous_frame() {
    on_a_big_stack(verdict_gate);
}

/// Hands everything the simulator published since the last call to mapping.
fn forward(sim_out: &mut Recorder, mapping: &mut MappingStage, map_out: &mut Recorder) {
    for (channel, bytes) in std::mem::take(&mut sim_out.messages) {
        mapping
            .handle(message(channel, &bytes), map_out)
            .unwrap_or_else(|e| panic!("{}: {e}", channel.name));
    }
    mapping
        .handle(Input::Frame(&sim_out.frame), map_out)
        .expect("frame");
}

fn verdict_gate() {
    let (mut sim, mut mapping) = sim_and_mapping(MappingStageConfig {
        lockstep: true,
        ..MappingStageConfig::default()
    });
    let (mut sim_out, mut map_out) = (Recorder::new(), Recorder::new());
    let verdict = |frame_seq: u64| {
        encode(&Verdict {
            frame_seq,
            subtask_index: 0,
            records: Vec::new(),
        })
        .expect("encode")
    };
    let act = |sim: &mut SimStage, sim_out: &mut Recorder, seq: u64, frame_seq: u64| {
        let action = NavAction {
            seq,
            frame_seq,
            action: Action::TurnLeft,
        };
        sim.handle(message(ACTION, &encode(&action).expect("encode")), sim_out)
            .expect("action");
    };

    // Frame 1: nothing to wait for.
    sim.tick(Duration::ZERO, &mut sim_out).expect("first frame");
    let first = sim_out.frame.header.seq;
    forward(&mut sim_out, &mut mapping, &mut map_out);
    assert_eq!(map_out.grids, 1, "the first frame integrates at once");

    // Frame 2 with its detections and odometry, but no verdicts for frame 1 yet: held,
    // also across ticks.
    act(&mut sim, &mut sim_out, 1, first);
    let second = sim_out.frame.header.seq;
    assert!(second > first, "the simulator rendered the next frame");
    forward(&mut sim_out, &mut mapping, &mut map_out);
    mapping
        .tick(Duration::from_millis(50), &mut map_out)
        .expect("tick");
    assert_eq!(map_out.grids, 1, "frame 2 waits for frame 1's verdicts");

    // Frame 1's verdicts (none reached): frame 2 integrates.
    mapping
        .handle(message(VERDICT, &verdict(first)), &mut map_out)
        .expect("verdict");
    assert_eq!(map_out.grids, 2, "frame 2 integrated once its gate opened");

    // Frame 3: frame 1's verdicts sent again (a restarted reasoning) do not open the gate
    // for it; frame 2's do.
    act(&mut sim, &mut sim_out, 2, second);
    forward(&mut sim_out, &mut mapping, &mut map_out);
    mapping
        .handle(message(VERDICT, &verdict(first)), &mut map_out)
        .expect("repeated verdict");
    assert_eq!(
        map_out.grids, 2,
        "an old verdict does not stand for frame 2's"
    );
    mapping
        .handle(message(VERDICT, &verdict(second)), &mut map_out)
        .expect("verdict");
    assert_eq!(map_out.grids, 3);
    let seqs: Vec<u64> = map_out
        .take(DELTA)
        .iter()
        .map(|b| decode::<GraphDeltaBatch>(b).expect("batch").frame_seq)
        .collect();
    assert_eq!(
        seqs,
        vec![first, second, sim_out.frame.header.seq],
        "one batch per frame, in order"
    );

    // Frame 4 waits for frame 3's verdicts; reasoning is killed before it sends them
    // (its order was acted on): the restart opens the gate, or the graph would hold.
    let third = sim_out.frame.header.seq;
    act(&mut sim, &mut sim_out, 3, third);
    forward(&mut sim_out, &mut mapping, &mut map_out);
    assert_eq!(map_out.grids, 3, "frame 4 waits for frame 3's verdicts");
    mapping
        .peer_restarted("planner", &mut map_out)
        .expect("another peer");
    assert_eq!(
        map_out.grids, 3,
        "only a restart of reasoning opens the gate"
    );
    mapping
        .peer_restarted("reasoning", &mut map_out)
        .expect("reasoning restarted");
    assert_eq!(
        map_out.grids, 4,
        "frame 4 integrated without the lost verdicts"
    );
    // The dead reasoning's verdicts for frame 3, still in flight, change nothing.
    mapping
        .handle(message(VERDICT, &verdict(third)), &mut map_out)
        .expect("late verdict");
    assert_eq!(map_out.grids, 4);
}
