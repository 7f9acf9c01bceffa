//! The stage runtime in a real process: it answers requests through `Stage::serve`,
//! survives inputs the stage rejects as `BadInput` (from `handle` and from `tick`), calls
//! services through `Outbox::request`, and still stops on any other stage error.
//!
//! The stage process is this test binary, re-run with an environment variable that makes
//! the ignored `stage_process` test run the `Tally` stage.

// Helpers outside `#[test]` functions are test code too; clippy.toml's allow-*-in-tests
// covers only the test functions themselves.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

use std::process::{Child, Command};
use std::time::{Duration, Instant};

use cgfm_bus::Bus;
use cgfm_stage::{Input, Outbox, Stage, StageError, StageOptions};
use cgfm_wire::{Channel, Delivery};

const DOMAIN_VAR: &str = "CGFM_STAGE_TEST_DOMAIN";
const NUMBERS: Channel = Channel {
    name: "test/numbers",
    delivery: Delivery::Lossless {
        queue_len: 16,
        max_block_ms: 50,
    },
};
const TALLY: &str = "test/tally";
const ABSENT: &str = "test/absent";
/// The value that makes the stage fail for real (not a rejected input).
const FATAL: u64 = u64::MAX;

/// Sums 8-byte little-endian numbers; anything else is a rejected input.
#[derive(Default)]
struct Tally {
    sum: u64,
    accepted: u64,
    rejected_requests: u64,
    /// Requests to the serverless `test/absent` that came back `None`.
    unanswered: u64,
    /// Ticks so far; every odd one ends in `BadInput`.
    ticks: u64,
}

impl Stage for Tally {
    fn inputs(&self) -> Vec<Channel> {
        vec![NUMBERS]
    }
    fn services(&self) -> Vec<&'static str> {
        vec![TALLY]
    }
    fn clients(&self) -> Vec<&'static str> {
        vec![ABSENT]
    }

    fn handle(&mut self, input: Input<'_>, out: &mut dyn Outbox) -> Result<(), StageError> {
        let Input::Message { channel, bytes } = input else {
            return Ok(());
        };
        let number = <[u8; 8]>::try_from(bytes)
            .map(u64::from_le_bytes)
            .map_err(|_| StageError::bad_input(channel.name, format!("{} bytes", bytes.len())))?;
        if number == FATAL {
            return Err(StageError::Failed {
                stage: "tally".into(),
                reason: "asked to fail".into(),
            });
        }
        if number == 0 {
            let answer = out.request(ABSENT, b"anyone?", Duration::from_millis(100))?;
            self.unanswered += u64::from(answer.is_none());
        }
        self.sum += number;
        self.accepted += 1;
        Ok(())
    }

    fn tick(&mut self, _now: Duration, _out: &mut dyn Outbox) -> Result<(), StageError> {
        self.ticks += 1;
        if self.ticks % 2 == 1 {
            return Err(StageError::bad_input("test/tick", "odd tick"));
        }
        Ok(())
    }

    fn serve(&mut self, service: &str, request: &[u8]) -> Result<Vec<u8>, StageError> {
        if request != b"tally" {
            self.rejected_requests += 1;
            return Err(StageError::bad_input(service, "unknown request"));
        }
        let fields = [
            self.sum,
            self.accepted,
            self.rejected_requests,
            self.unanswered,
            self.ticks,
        ];
        Ok(fields.iter().flat_map(|v| v.to_le_bytes()).collect())
    }
}

#[test]
#[ignore = "the stage half of the runtime request test; run by it"]
fn stage_process() {
    let Ok(domain) = std::env::var(DOMAIN_VAR) else {
        return;
    };
    let options = StageOptions::from_lookup("tally", 10.0, |key| {
        (key == "CGFM_DOMAIN").then(|| domain.clone())
    })
    .expect("options");
    let result = cgfm_stage::run(&mut Tally::default(), &options);
    std::process::exit(if result.is_ok() { 0 } else { 3 });
}

struct StageProcess(Child);

impl Drop for StageProcess {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn tally(client: &cgfm_bus::RequestClient) -> Option<[u64; 5]> {
    let bytes = client
        .request(b"tally", Duration::from_millis(500))
        .expect("request")?;
    let mut fields = [0; 5];
    for (field, chunk) in fields.iter_mut().zip(bytes.chunks_exact(8)) {
        *field = u64::from_le_bytes(chunk.try_into().expect("8 bytes"));
    }
    Some(fields)
}

#[test]
fn runtime_serves_requests_and_survives_rejected_inputs() {
    let domain = format!("stage-rr-{}", std::process::id());
    let mut stage = StageProcess(
        Command::new(std::env::current_exe().expect("test binary"))
            .args(["--exact", "stage_process", "--include-ignored"])
            .env(DOMAIN_VAR, &domain)
            .spawn()
            .expect("start stage process"),
    );
    let bus = Bus::open(&domain, "driver").expect("node");
    let numbers = bus.bytes_publisher(NUMBERS).expect("publisher");
    let client = bus.request_client(TALLY).expect("client");
    let heartbeats = bus
        .subscriber::<cgfm_wire::status::Heartbeat>()
        .expect("heartbeat subscriber");

    let started = Instant::now();
    while tally(&client).is_none() {
        assert!(
            started.elapsed() < Duration::from_secs(10),
            "stage never answered"
        );
        std::thread::sleep(Duration::from_millis(20));
    }

    numbers.publish(&5u64.to_le_bytes()).expect("publish");
    numbers.publish(b"garbage").expect("publish");
    numbers.publish(&7u64.to_le_bytes()).expect("publish");
    numbers.publish(&0u64.to_le_bytes()).expect("publish");
    numbers.publish(&[1, 2, 3]).expect("publish");
    // A declined request gets no answer, and the stage keeps serving.
    assert_eq!(
        client
            .request(b"what?", Duration::from_millis(500))
            .expect("request"),
        None
    );
    let deadline = Instant::now() + Duration::from_secs(5);
    let mut last = None;
    while Instant::now() < deadline {
        last = tally(&client);
        if last.is_some_and(|[sum, accepted, ..]| sum == 12 && accepted == 3) {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    // Sum 12 over 3 accepted numbers: both garbage inputs were skipped, not fatal; one
    // declined request; the serverless `test/absent` call came back `None`.
    assert_eq!(last.map(|f| [f[0], f[1], f[2], f[3]]), Some([12, 3, 1, 1]));
    assert!(stage.0.try_wait().expect("status").is_none(), "stage died");

    // Ticks that end in `BadInput` are survived: more ticks follow (10 Hz), and each one
    // is counted in the heartbeat's `rejected_inputs` with the two bad messages and the
    // declined request.
    let deadline = Instant::now() + Duration::from_secs(10);
    let ticks = loop {
        let ticks = tally(&client).map_or(0, |f| f[4]);
        if ticks >= 5 {
            break ticks;
        }
        assert!(Instant::now() < deadline, "only {ticks} ticks in 10 s");
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(stage.0.try_wait().expect("status").is_none(), "stage died");
    let deadline = Instant::now() + Duration::from_secs(5);
    let rejected = loop {
        let mut newest = None;
        heartbeats
            .receive_all(|beat| {
                if let Ok(beat) = beat
                    && beat.stage == "tally"
                {
                    newest = Some(beat.counters.rejected_inputs);
                }
            })
            .expect("heartbeats");
        // 2 bad messages + 1 declined request + at least 3 odd ticks of the first 5.
        if let Some(rejected) = newest.filter(|&r| r >= 6) {
            break rejected;
        }
        assert!(
            Instant::now() < deadline,
            "heartbeat rejected_inputs {newest:?} after {ticks} ticks"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    eprintln!("{ticks} ticks, {rejected} rejected inputs");

    numbers.publish(&FATAL.to_le_bytes()).expect("publish");
    let deadline = Instant::now() + Duration::from_secs(5);
    let status = loop {
        if let Some(status) = stage.0.try_wait().expect("status") {
            break status;
        }
        assert!(
            Instant::now() < deadline,
            "a fatal stage error must stop the stage"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    assert_eq!(status.code(), Some(3));
}
