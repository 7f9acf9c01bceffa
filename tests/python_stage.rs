//! Python stages (crates/py, docs/python.md) against the Rust side:
//!
//! - every wire message type, random instances generated from its own serde shape, goes
//!   Rust → Python → Rust and comes back byte for byte; Python's decode errors name the
//!   type and the problem;
//! - a lock-step demo with the Python relay (examples/python/relay_detections.py)
//!   between the simulator's detections and mapping gives the in-process run's
//!   per-subtask results bit for bit (which tests/lockstep.rs shows the plain graph
//!   gives);
//! - in a shorter demo a Python stage publishes malformed batches, which mapping refuses
//!   and counts, and a kill -9 of the relay is respawned within a second; the episode
//!   completes;
//! - `cgfm bench bus --python` gives a Python subscriber row.
//!
//! Needs the `cgfm` Python package and the project venv (scripts/setup.sh builds them).

#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

use std::io::Write;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use cgfm_launch::control::StageStatus;
use cgfm_sim_stage::EpisodeResult;
use cgfm_system_tests::{
    Scratch, assert_same_outcomes, binary, ctl_status, in_process_outcomes, kill_9, unique_domain,
};
use cgfm_wire::Message;
use proptest::strategy::{Strategy, ValueTree};
use proptest::test_runner::TestRunner;
use serde::Serialize;
use serde::de::DeserializeOwned;

fn workspace_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ sits in the workspace")
        .to_path_buf()
}

/// The project venv's Python, with the worktree's `cgfm` package first on its path.
fn python() -> Command {
    let root = workspace_root();
    let venv_python = root.join(".venv/bin/python");
    assert!(
        venv_python.is_file(),
        "{} is missing: run scripts/setup.sh",
        venv_python.display()
    );
    let mut command = Command::new(venv_python);
    command.env("PYTHONPATH", root.join("crates/py/python"));
    command
}

/// A source of arbitrary values of any `Deserialize` type: each primitive, length,
/// `Option` and enum variant the type's serde shape asks for is drawn from a seeded
/// generator (splitmix64), so every message type gets random instances without a
/// hand-written strategy per type. Floats are finite or infinite (never NaN: its payload
/// is not a value the codec promises to keep).
mod arbitrary {
    use serde::de::{self, DeserializeSeed, IntoDeserializer, Visitor};

    pub struct Gen {
        state: u64,
        depth: u32,
    }

    #[derive(Debug)]
    pub struct Unsupported(String);

    impl std::fmt::Display for Unsupported {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.write_str(&self.0)
        }
    }
    impl std::error::Error for Unsupported {}
    impl de::Error for Unsupported {
        fn custom<T: std::fmt::Display>(msg: T) -> Self {
            Unsupported(msg.to_string())
        }
    }

    impl Gen {
        pub fn new(seed: u64) -> Self {
            Gen {
                state: seed,
                depth: 0,
            }
        }
        fn next(&mut self) -> u64 {
            self.state = self.state.wrapping_add(0x9e37_79b9_7f4a_7c15);
            let mut z = self.state;
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            z ^ (z >> 31)
        }
        fn below(&mut self, n: u64) -> u64 {
            self.next() % n.max(1)
        }
        /// Small values half the time (lengths, ids), the full range otherwise.
        fn int(&mut self) -> u64 {
            match self.below(4) {
                0 => self.below(4),
                1 => self.below(1000),
                _ => self.next(),
            }
        }
        fn f64(&mut self) -> f64 {
            match self.below(6) {
                0 => 0.0,
                1 => -0.0,
                2 => (self.below(2001) as f64 - 1000.0) / 8.0,
                3 => [f64::INFINITY, f64::NEG_INFINITY, f64::MIN_POSITIVE / 4.0]
                    [self.below(3) as usize],
                _ => loop {
                    let v = f64::from_bits(self.next());
                    if !v.is_nan() {
                        break v;
                    }
                },
            }
        }
        fn f32(&mut self) -> f32 {
            match self.below(3) {
                0 => self.f64() as f32,
                _ => loop {
                    let v = f32::from_bits(self.next() as u32);
                    if !v.is_nan() {
                        break v;
                    }
                },
            }
        }
        fn len(&mut self) -> usize {
            if self.depth > 4 {
                0
            } else {
                self.below(4) as usize
            }
        }
        fn string(&mut self) -> String {
            const CHARS: &[char] = &[
                'a', 'z', 'Q', '0', ' ', '_', '/', 'é', 'ß', '猫', '🙂', '"', '\\',
            ];
            (0..self.below(8))
                .map(|_| CHARS[self.below(CHARS.len() as u64) as usize])
                .collect()
        }
    }

    struct Items<'a> {
        generator: &'a mut Gen,
        left: usize,
    }

    impl<'de> de::SeqAccess<'de> for Items<'_> {
        type Error = Unsupported;
        fn next_element_seed<T: DeserializeSeed<'de>>(
            &mut self,
            seed: T,
        ) -> Result<Option<T::Value>, Unsupported> {
            if self.left == 0 {
                return Ok(None);
            }
            self.left -= 1;
            seed.deserialize(&mut *self.generator).map(Some)
        }
        fn size_hint(&self) -> Option<usize> {
            Some(self.left)
        }
    }

    impl<'de> de::MapAccess<'de> for Items<'_> {
        type Error = Unsupported;
        fn next_key_seed<K: DeserializeSeed<'de>>(
            &mut self,
            seed: K,
        ) -> Result<Option<K::Value>, Unsupported> {
            if self.left == 0 {
                return Ok(None);
            }
            self.left -= 1;
            seed.deserialize(&mut *self.generator).map(Some)
        }
        fn next_value_seed<V: DeserializeSeed<'de>>(
            &mut self,
            seed: V,
        ) -> Result<V::Value, Unsupported> {
            seed.deserialize(&mut *self.generator)
        }
    }

    struct Variant<'a> {
        generator: &'a mut Gen,
        count: usize,
    }

    impl<'de, 'a> de::EnumAccess<'de> for Variant<'a> {
        type Error = Unsupported;
        type Variant = &'a mut Gen;
        fn variant_seed<V: DeserializeSeed<'de>>(
            self,
            seed: V,
        ) -> Result<(V::Value, &'a mut Gen), Unsupported> {
            let index = self.generator.below(self.count as u64) as u32;
            let deserializer: de::value::U32Deserializer<Unsupported> = index.into_deserializer();
            let value = seed.deserialize(deserializer)?;
            Ok((value, self.generator))
        }
    }

    impl<'de> de::VariantAccess<'de> for &mut Gen {
        type Error = Unsupported;
        fn unit_variant(self) -> Result<(), Unsupported> {
            Ok(())
        }
        fn newtype_variant_seed<T: DeserializeSeed<'de>>(
            self,
            seed: T,
        ) -> Result<T::Value, Unsupported> {
            seed.deserialize(self)
        }
        fn tuple_variant<V: Visitor<'de>>(
            self,
            len: usize,
            visitor: V,
        ) -> Result<V::Value, Unsupported> {
            de::Deserializer::deserialize_tuple(self, len, visitor)
        }
        fn struct_variant<V: Visitor<'de>>(
            self,
            fields: &'static [&'static str],
            visitor: V,
        ) -> Result<V::Value, Unsupported> {
            de::Deserializer::deserialize_tuple(self, fields.len(), visitor)
        }
    }

    impl Gen {
        fn nested<'de, V: Visitor<'de>>(
            &mut self,
            left: usize,
            visit: impl FnOnce(Items<'_>) -> Result<V::Value, Unsupported>,
        ) -> Result<V::Value, Unsupported> {
            self.depth += 1;
            let result = visit(Items {
                generator: self,
                left,
            });
            self.depth -= 1;
            result
        }
    }

    macro_rules! ints {
        ($de:lifetime; $($method:ident => $visit:ident as $ty:ty),*) => {$(
            fn $method<V: Visitor<$de>>(self, visitor: V) -> Result<V::Value, Unsupported> {
                visitor.$visit(self.int() as $ty)
            }
        )*};
    }

    impl<'de> de::Deserializer<'de> for &mut Gen {
        type Error = Unsupported;

        ints!('de; deserialize_u8 => visit_u8 as u8, deserialize_u16 => visit_u16 as u16,
              deserialize_u32 => visit_u32 as u32, deserialize_u64 => visit_u64 as u64,
              deserialize_i8 => visit_i8 as i8, deserialize_i16 => visit_i16 as i16,
              deserialize_i32 => visit_i32 as i32, deserialize_i64 => visit_i64 as i64);

        fn deserialize_any<V: Visitor<'de>>(self, _: V) -> Result<V::Value, Unsupported> {
            Err(Unsupported(
                "self-describing types are not on the wire".into(),
            ))
        }
        fn deserialize_bool<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Unsupported> {
            visitor.visit_bool(self.next() & 1 == 1)
        }
        fn deserialize_f32<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Unsupported> {
            visitor.visit_f32(self.f32())
        }
        fn deserialize_f64<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Unsupported> {
            visitor.visit_f64(self.f64())
        }
        fn deserialize_char<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Unsupported> {
            visitor.visit_char(self.string().chars().next().unwrap_or('x'))
        }
        fn deserialize_str<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Unsupported> {
            visitor.visit_string(self.string())
        }
        fn deserialize_string<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Unsupported> {
            visitor.visit_string(self.string())
        }
        fn deserialize_bytes<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Unsupported> {
            let n = self.len();
            visitor.visit_byte_buf((0..n).map(|_| self.next() as u8).collect())
        }
        fn deserialize_byte_buf<V: Visitor<'de>>(
            self,
            visitor: V,
        ) -> Result<V::Value, Unsupported> {
            self.deserialize_bytes(visitor)
        }
        fn deserialize_option<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Unsupported> {
            if self.next() & 1 == 0 {
                visitor.visit_none()
            } else {
                visitor.visit_some(self)
            }
        }
        fn deserialize_unit<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Unsupported> {
            visitor.visit_unit()
        }
        fn deserialize_unit_struct<V: Visitor<'de>>(
            self,
            _: &'static str,
            visitor: V,
        ) -> Result<V::Value, Unsupported> {
            visitor.visit_unit()
        }
        fn deserialize_newtype_struct<V: Visitor<'de>>(
            self,
            _: &'static str,
            visitor: V,
        ) -> Result<V::Value, Unsupported> {
            visitor.visit_newtype_struct(self)
        }
        fn deserialize_seq<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Unsupported> {
            let n = self.len();
            self.nested::<V>(n, |items| visitor.visit_seq(items))
        }
        fn deserialize_tuple<V: Visitor<'de>>(
            self,
            len: usize,
            visitor: V,
        ) -> Result<V::Value, Unsupported> {
            self.nested::<V>(len, |items| visitor.visit_seq(items))
        }
        fn deserialize_tuple_struct<V: Visitor<'de>>(
            self,
            _: &'static str,
            len: usize,
            visitor: V,
        ) -> Result<V::Value, Unsupported> {
            self.deserialize_tuple(len, visitor)
        }
        fn deserialize_map<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Unsupported> {
            let n = self.len();
            self.nested::<V>(n, |items| visitor.visit_map(items))
        }
        fn deserialize_struct<V: Visitor<'de>>(
            self,
            _: &'static str,
            fields: &'static [&'static str],
            visitor: V,
        ) -> Result<V::Value, Unsupported> {
            self.deserialize_tuple(fields.len(), visitor)
        }
        fn deserialize_enum<V: Visitor<'de>>(
            self,
            _: &'static str,
            variants: &'static [&'static str],
            visitor: V,
        ) -> Result<V::Value, Unsupported> {
            visitor.visit_enum(Variant {
                generator: self,
                count: variants.len(),
            })
        }
        fn deserialize_identifier<V: Visitor<'de>>(
            self,
            visitor: V,
        ) -> Result<V::Value, Unsupported> {
            visitor.visit_u32(0)
        }
        fn deserialize_ignored_any<V: Visitor<'de>>(
            self,
            visitor: V,
        ) -> Result<V::Value, Unsupported> {
            visitor.visit_unit()
        }
        fn is_human_readable(&self) -> bool {
            false
        }
    }
}

const CASES_PER_TYPE: usize = 48;

/// `CASES_PER_TYPE` encoded random values of `M` (seeds drawn by proptest's runner),
/// each as `(type name, seed, bytes)`; values the type's own `Deserialize` refuses (an
/// invariant it checks) are skipped, and most must be accepted.
fn random_messages<M: Message + DeserializeOwned + Serialize>(
    runner: &mut TestRunner,
    name: &'static str,
    out: &mut Vec<(&'static str, u64, Vec<u8>)>,
) {
    let seeds = proptest::num::u64::ANY;
    let mut made = 0;
    for _ in 0..CASES_PER_TYPE * 4 {
        if made == CASES_PER_TYPE {
            break;
        }
        let seed = seeds.new_tree(runner).expect("seed").current();
        let Ok(value) = M::deserialize(&mut arbitrary::Gen::new(seed)) else {
            continue;
        };
        let Ok(bytes) = cgfm_wire::encode(&value) else {
            continue;
        };
        out.push((name, seed, bytes));
        made += 1;
    }
    assert_eq!(
        made, CASES_PER_TYPE,
        "{name}: too few random values generated"
    );
}

/// Decodes then re-encodes every `name hex` line in Python; prints `name hex` back.
const PYTHON_REENCODE: &str = r#"
import sys, cgfm
for line in sys.stdin:
    name, hexed = line.split()
    decoded_name, value = cgfm.decode(bytes.fromhex(hexed))
    assert decoded_name == name, (decoded_name, name)
    print(name, cgfm.encode(name, value).hex())
"#;

#[test]
fn every_message_type_round_trips_rust_python_rust_byte_for_byte() {
    use cgfm_wire::*;
    let mut runner = TestRunner::default();
    let mut cases = Vec::new();
    macro_rules! all {
        ($($ty:ty => $name:literal),* $(,)?) => {{
            $(random_messages::<$ty>(&mut runner, $name, &mut cases);)*
            let names: &[&str] = &[$($name),*];
            names
        }};
    }
    let names = all! {
        perception::DetectionBatch => "DetectionBatch",
        sensor::Odometry => "Odometry",
        reason::Verdict => "Verdict",
        reason::Decision => "Decision",
        field::FieldFrame => "FieldFrame",
        control::VelocityCommand => "VelocityCommand",
        control::EStop => "EStop",
        launcher::LauncherEvent => "LauncherEvent",
        nav::NavAction => "NavAction",
        nav::NavDestination => "NavDestination",
        nav::NavStatus => "NavStatus",
        nav::RoutePath => "RoutePath",
        graph::GraphDeltaBatch => "GraphDeltaBatch",
        graph::SnapshotRequest => "SnapshotRequest",
        graph::GraphSnapshot => "GraphSnapshot",
        status::Heartbeat => "Heartbeat",
        task::Goal => "Goal",
        task::GoalCommand => "GoalCommand",
        task::GoalReply => "GoalReply",
        task::GoalStatus => "GoalStatus",
        task::SubtaskResult => "SubtaskResult",
        sim::SimTruth => "SimTruth",
        task::GoalQueryMessage => "GoalQueryMessage",
        embed::EmbedRequest => "EmbedRequest",
        embed::EmbedReply => "EmbedReply",
    };
    // The Python package knows exactly these types, by the same names.
    let output = python()
        .args([
            "-c",
            "import cgfm; print(' '.join(sorted(cgfm.message_types())))",
        ])
        .output()
        .expect("run python");
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let mut sorted: Vec<&str> = names.to_vec();
    sorted.sort_unstable();
    assert_eq!(
        String::from_utf8_lossy(&output.stdout).trim(),
        sorted.join(" ")
    );

    let mut child = python()
        .args(["-c", PYTHON_REENCODE])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run python");
    let mut input = String::new();
    for (name, _, bytes) in &cases {
        input.push_str(&format!("{name} {}\n", hex(bytes)));
    }
    let mut stdin = child.stdin.take().expect("stdin");
    let writer = std::thread::spawn(move || stdin.write_all(input.as_bytes()));
    let output = child.wait_with_output().expect("python output");
    writer.join().expect("writer").expect("write cases");
    assert!(
        output.status.success(),
        "python re-encoding failed:\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let text = String::from_utf8(output.stdout).expect("utf-8");
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), cases.len(), "one answer per case");
    for ((name, seed, bytes), line) in cases.iter().zip(lines) {
        let (back_name, back_hex) = line.split_once(' ').expect("name and bytes");
        assert_eq!(back_name, *name);
        assert_eq!(
            back_hex,
            hex(bytes),
            "{name} (generator seed {seed:#x}): Python's bytes differ from Rust's"
        );
    }
    eprintln!(
        "{} values of {} message types round-tripped byte for byte",
        cases.len(),
        names.len()
    );
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Malformed input from Python is an exception naming the type and the problem.
#[test]
fn python_decode_errors_name_the_type_and_the_problem() {
    let good = cgfm_wire::encode(&cgfm_wire::sensor::Odometry {
        frame_seq: 7,
        subtask_index: 1,
        x_m: 1.5,
        y_m: -2.0,
        yaw_rad: 0.25,
    })
    .expect("encode");
    let script = format!(
        r#"
import cgfm
good = bytes.fromhex("{}")
assert cgfm.decode(good) == ("Odometry", {{"frame_seq": 7, "subtask_index": 1, "x_m": 1.5, "y_m": -2.0, "yaw_rad": 0.25}})
for bad, words in [(good[:-1], "Odometry: body length"), (good, "DetectionBatch: wrong schema"),
                   (b"XXXX" + good[4:], "bad magic")]:
    try:
        cgfm.decode(bad, "DetectionBatch" if bad is good else "Odometry")
    except cgfm.DecodeError as error:
        assert words in str(error), (words, str(error))
    else:
        raise SystemExit(f"accepted {{bad!r}}")
try:
    cgfm.encode("Odometry", {{"frame_seq": 1}})
except cgfm.EncodeError as error:
    assert "Odometry" in str(error) and "subtask_index" in str(error), str(error)
else:
    raise SystemExit("encoded an incomplete Odometry")
print("ok")
"#,
        hex(&good)
    );
    let output = python().args(["-c", &script]).output().expect("run python");
    assert!(
        output.status.success() && String::from_utf8_lossy(&output.stdout).trim() == "ok",
        "{}{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
}

const SUBTASKS: usize = 2;
const MAX_STEPS: u32 = 80;

/// config/sim.toml with the perception stage's detections on `perception/raw_detections`
/// and the Python relay (plus `extra` stages) in between it and mapping.
fn relay_graph(scratch: &Scratch, extra: &str) -> PathBuf {
    let root = workspace_root();
    let base = std::fs::read_to_string(root.join("config/sim.toml")).expect("config/sim.toml");
    let base = base.replacen(
        "args = [\"--sim-truth\"]",
        "args = [\"--sim-truth\", \"--raw-detections\"]",
        1,
    );
    assert!(
        base.contains("--raw-detections"),
        "config/sim.toml changed shape"
    );
    let python = root.join(".venv/bin/python");
    let relay = root.join("examples/python/relay_detections.py");
    let graph = format!(
        "{base}\n[[stage]]\nname = \"relay\"\ncommand = \"{}\"\nargs = [\"{}\"]\nrate_hz = 20\nrestart = \"on-failure\"\nrestart_delay_ms = 50\nhealth_timeout_ms = 10000\nstartup_timeout_ms = 20000\nenv = {{ PYTHONPATH = \"{}\" }}\n{extra}",
        python.display(),
        relay.display(),
        root.join("crates/py/python").display()
    );
    scratch.write("relay.toml", &graph)
}

fn poll_status(
    domain: &str,
    within: Duration,
    what: &str,
    done: impl Fn(&[StageStatus]) -> bool,
) -> (Vec<StageStatus>, Instant) {
    let started = Instant::now();
    loop {
        if let Some(stages) = ctl_status(domain)
            && done(&stages)
        {
            return (stages, Instant::now());
        }
        assert!(
            started.elapsed() < within,
            "timed out after {within:?} waiting for {what}; status {:?}",
            ctl_status(domain)
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A running `cgfm demo`, sent SIGTERM (which stops its graph) if the test ends early.
struct Demo(std::process::Child);

impl Drop for Demo {
    fn drop(&mut self) {
        if matches!(self.0.try_wait(), Ok(None)) {
            let pid = nix::unistd::Pid::from_raw(self.0.id() as i32);
            let _ = nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGTERM);
            let _ = self.0.wait();
        }
    }
}

fn stage<'a>(stages: &'a [StageStatus], name: &str) -> &'a StageStatus {
    stages
        .iter()
        .find(|s| s.name == name)
        .unwrap_or_else(|| panic!("no stage {name} in {stages:?}"))
}

/// `cgfm demo` with `graph`, in the background: its domain is `demo-<its pid>`.
fn start_demo(
    scratch: &Scratch,
    graph: &std::path::Path,
    seed: u64,
    subtasks: usize,
    max_steps: u32,
) -> Demo {
    let child = Command::new(binary("cgfm"))
        .args(["demo", "--seed", &seed.to_string()])
        .args(["--min-subtasks", &subtasks.to_string()])
        .args(["--max-subtasks", &subtasks.to_string()])
        .args(["--max-steps", &max_steps.to_string()])
        .arg("--config")
        .arg(graph)
        .arg("--out")
        .arg(scratch.path("demo"))
        .args(["--timeout-s", "300"])
        .env("CGFM_LOG", "warn")
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(scratch.path("demo.stderr")).expect("stderr file"))
        .spawn()
        .expect("run cgfm demo");
    Demo(child)
}

/// Waits for the demo to end well; its `result.json`.
fn finish_demo(mut demo: Demo, scratch: &Scratch) -> EpisodeResult {
    let status = demo.0.wait().expect("cgfm demo");
    assert!(
        status.success(),
        "cgfm demo with Python stages failed ({status}):\n{}",
        std::fs::read_to_string(scratch.path("demo.stderr")).unwrap_or_default()
    );
    let text = std::fs::read_to_string(scratch.path("demo/result.json")).expect("result.json");
    serde_json::from_str(&text).expect("result.json parses")
}

/// The lock-step demo (seed 1, two subtasks) with the Python relay between the
/// simulator's detections and mapping gives the in-process run's per-subtask results bit
/// for bit (tests/lockstep.rs shows the graph without the relay gives them too).
#[test]
fn lock_step_demo_with_the_python_relay_matches_the_in_process_run() {
    let seed = 1u64;
    let scratch = Scratch::new(&unique_domain("py-relay"));
    let graph = relay_graph(&scratch, "");
    let started = Instant::now();
    let demo = start_demo(&scratch, &graph, seed, SUBTASKS, MAX_STEPS);
    let result = finish_demo(demo, &scratch);
    eprintln!(
        "lock-step demo through the Python relay: {:?}",
        started.elapsed()
    );
    assert_eq!(result.outcomes.len(), SUBTASKS);
    assert_same_outcomes(
        &result.outcomes,
        &in_process_outcomes(seed, SUBTASKS, MAX_STEPS),
        &format!("seed {seed}, Python relay"),
    );
}

/// A short demo through the relay with a Python stage publishing malformed batches on
/// `perception/detections`: mapping refuses and counts them; a kill -9 of the relay
/// mid-episode is respawned within a second and the episode completes.
#[test]
fn killed_python_relay_is_respawned_within_a_second_and_malformed_bytes_are_counted() {
    let scratch = Scratch::new(&unique_domain("py-kill"));
    let root = workspace_root();
    let malformed = format!(
        "\n[[stage]]\nname = \"malformed\"\ncommand = \"{}\"\nargs = [\"{}\"]\nrate_hz = 10\nrestart = \"on-failure\"\nhealth_timeout_ms = 10000\nstartup_timeout_ms = 20000\nenv = {{ PYTHONPATH = \"{}\" }}\n",
        root.join(".venv/bin/python").display(),
        root.join("crates/py/tests/stages/malformed_detections.py")
            .display(),
        root.join("crates/py/python").display()
    );
    let graph = relay_graph(&scratch, &malformed);
    let demo = start_demo(&scratch, &graph, 2, 1, 60);
    let domain = format!("demo-{}", demo.0.id());

    let (stages, _) = poll_status(
        &domain,
        Duration::from_secs(90),
        "the relay relaying and mapping refusing",
        |stages| {
            stages
                .iter()
                .any(|s| s.name == "relay" && s.metrics.counters.messages_out >= 3)
                && stages
                    .iter()
                    .any(|s| s.name == "mapping" && s.metrics.counters.rejected_inputs >= 1)
        },
    );
    let rejected = stage(&stages, "mapping").metrics.counters.rejected_inputs;
    eprintln!("mapping refused {rejected} malformed batches from Python (and kept running)");
    let old_pid = stage(&stages, "relay").pid.expect("relay runs");

    let killed_at = Instant::now();
    kill_9(old_pid);
    let (stages, seen_at) = poll_status(
        &domain,
        Duration::from_secs(5),
        "the relay respawned",
        |stages| {
            stages
                .iter()
                .any(|s| s.name == "relay" && s.pid.is_some_and(|p| p != old_pid))
        },
    );
    let respawn = seen_at.duration_since(killed_at);
    let relay = stage(&stages, "relay");
    eprintln!("kill -9 of the Python relay: new process in ctl status after {respawn:?}");
    assert_eq!(relay.restarts, 1, "{relay:?}");
    assert!(
        relay
            .last_exit
            .as_deref()
            .is_some_and(|e| e.contains("signal: 9")),
        "{relay:?}"
    );
    assert!(
        respawn <= Duration::from_secs(1),
        "respawn took {respawn:?}"
    );

    let result = finish_demo(demo, &scratch);
    assert_eq!(result.outcomes.len(), 1);
    assert!(result.outcomes[0].actions > 0, "{:?}", result.outcomes[0]);
}

/// `cgfm bench bus --python`: a Python subscriber row next to the Rust one, 6 MiB frames,
/// nothing lost or corrupted.
#[test]
fn bench_bus_has_a_python_subscriber_row() {
    let scratch = Scratch::new(&unique_domain("py-bench"));
    let json = scratch.path("bus.json");
    let root = workspace_root();
    let output = Command::new(binary("cgfm"))
        .args(["bench", "bus", "--sizes", "6MiB", "--count", "30"])
        .args(["--warmup", "5", "--rate-hz", "50", "--subscribers", "1"])
        .arg("--python")
        .arg(root.join(".venv/bin/python"))
        .arg("--json")
        .arg(&json)
        .env("PYTHONPATH", root.join("crates/py/python"))
        .output()
        .expect("run cgfm bench bus");
    let stdout = String::from_utf8_lossy(&output.stdout);
    println!("{stdout}");
    assert!(
        output.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let rows: Vec<serde_json::Value> =
        serde_json::from_slice(&std::fs::read(&json).expect("json file")).expect("JSON rows");
    let transports: Vec<&str> = rows
        .iter()
        .filter_map(|r| r["transport"].as_str())
        .collect();
    assert_eq!(transports, ["iceoryx2", "unix-socket", "iceoryx2-python"]);
    for row in &rows {
        assert_eq!(row["size_bytes"], 6 << 20, "{row}");
        assert_eq!(row["lost"], 0, "{row}");
        assert_eq!(row["corrupt"], 0, "{row}");
        let p50 = row["p50_us"].as_f64().expect("p50");
        let read = row["read_p50_us"].as_f64().expect("read p50");
        assert!(p50 > 0.0 && read >= p50, "{row}");
    }
}
