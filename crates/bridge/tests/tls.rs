//! Two bridges over Zenoh TLS with mutual authentication on 127.0.0.1 (multicast
//! scouting off): the test makes its own CA and host certificates with `rcgen`; a
//! message crosses between hosts of the same CA, and a peer whose certificate another CA
//! signed is refused by the listener (nothing it sends is published).

#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

use std::net::{IpAddr, Ipv4Addr};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use cgfm_bridge::{BridgeConfig, BridgeStage};
use cgfm_stage::{Input, Outbox, Stage, StageError};
use cgfm_wire::map::OccupancyGrid;
use cgfm_wire::nav::{ACTION, Action, NavAction};
use cgfm_wire::sensor::RgbdFrame;
use cgfm_wire::{Channel, encode};
use rcgen::{
    BasicConstraints, Certificate, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa,
    KeyPair, KeyUsagePurpose, SanType,
};

#[derive(Default)]
struct Recorder {
    actions: Vec<Vec<u8>>,
}

impl Outbox for Recorder {
    fn frame(&mut self, _write: &mut dyn FnMut(&mut RgbdFrame)) -> Result<(), StageError> {
        Ok(())
    }
    fn grid(&mut self, _write: &mut dyn FnMut(&mut OccupancyGrid)) -> Result<(), StageError> {
        Ok(())
    }
    fn bytes(&mut self, channel: Channel, bytes: &[u8]) -> Result<(), StageError> {
        assert_eq!(channel, ACTION);
        self.actions.push(bytes.to_vec());
        Ok(())
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

struct Ca {
    cert: Certificate,
    key: KeyPair,
}

fn make_ca(name: &str) -> Ca {
    let key = KeyPair::generate().unwrap();
    let mut params = CertificateParams::new(Vec::<String>::new()).unwrap();
    params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    params.distinguished_name.push(DnType::CommonName, name);
    params.key_usages = vec![
        KeyUsagePurpose::KeyCertSign,
        KeyUsagePurpose::CrlSign,
        KeyUsagePurpose::DigitalSignature,
    ];
    let cert = params.self_signed(&key).unwrap();
    Ca { cert, key }
}

/// A host certificate for 127.0.0.1 signed by `ca`, good for both ends of a link; writes
/// `<name>.pem` and `<name>.key` into `dir`.
fn host_files(dir: &Path, ca: &Ca, name: &str) -> (PathBuf, PathBuf) {
    let key = KeyPair::generate().unwrap();
    let mut params = CertificateParams::new(vec!["localhost".to_owned()]).unwrap();
    params
        .subject_alt_names
        .push(SanType::IpAddress(IpAddr::V4(Ipv4Addr::LOCALHOST)));
    params.distinguished_name.push(DnType::CommonName, name);
    params.extended_key_usages = vec![
        ExtendedKeyUsagePurpose::ServerAuth,
        ExtendedKeyUsagePurpose::ClientAuth,
    ];
    let cert = params.signed_by(&key, &ca.cert, &ca.key).unwrap();
    let (cert_path, key_path) = (
        dir.join(format!("{name}.pem")),
        dir.join(format!("{name}.key")),
    );
    std::fs::write(&cert_path, cert.pem()).unwrap();
    std::fs::write(&key_path, key.serialize_pem()).unwrap();
    (cert_path, key_path)
}

fn config(
    endpoint: &str,
    ca: &Path,
    (cert, key): &(PathBuf, PathBuf),
    route: &str,
) -> BridgeConfig {
    BridgeConfig::parse(&format!(
        r#"robot = "r1"
{endpoint}
[tls]
ca_certificate = {ca:?}
certificate = {cert:?}
private_key = {key:?}
{route}
"#
    ))
    .unwrap()
}

fn action(seq: u64) -> Vec<u8> {
    encode(&NavAction {
        seq,
        frame_seq: seq,
        action: Action::MoveForward,
    })
    .unwrap()
}

/// Sends `seq` from `sender` until `receiver` published it or `timeout` passed; whether
/// it did. Other arrivals (samples of an earlier sender still in flight) are ignored.
fn crosses(
    sender: &mut BridgeStage,
    receiver: &mut BridgeStage,
    seq: u64,
    timeout: Duration,
) -> bool {
    let mut sink = Recorder::default();
    let mut out = Recorder::default();
    let bytes = action(seq);
    let started = Instant::now();
    while started.elapsed() < timeout {
        sender
            .handle(
                Input::Message {
                    channel: ACTION,
                    bytes: &bytes,
                },
                &mut sink,
            )
            .unwrap();
        receiver.tick(Duration::ZERO, &mut out).unwrap();
        if out.actions.iter().any(|got| got == &bytes) {
            return true;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    false
}

#[test]
fn mutual_tls_joins_hosts_of_one_ca_and_refuses_a_certificate_of_another() {
    let dir = std::env::temp_dir().join(format!("cgfm-bridge-tls-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let ca = make_ca("cgfm test CA");
    let rogue_ca = make_ca("someone else's CA");
    let ca_path = dir.join("ca.pem");
    std::fs::write(&ca_path, ca.cert.pem()).unwrap();
    let host_a = host_files(&dir, &ca, "host-a");
    let host_b = host_files(&dir, &ca, "host-b");
    let rogue = host_files(&dir, &rogue_ca, "rogue");

    let port = free_port();
    let listen = format!("listen = [\"tls/127.0.0.1:{port}\"]");
    let connect = format!("connect = [\"tls/127.0.0.1:{port}\"]");
    let mut receiver = BridgeStage::open(config(
        &listen,
        &ca_path,
        &host_a,
        "[[in]]\nchannel = \"nav/action\"",
    ))
    .unwrap();
    let out_route = "[[out]]\nchannel = \"nav/action\"";
    {
        let mut sender = BridgeStage::open(config(&connect, &ca_path, &host_b, out_route)).unwrap();
        assert!(
            crosses(&mut sender, &mut receiver, 1, Duration::from_secs(15)),
            "nothing crossed the TLS link between two hosts of one CA"
        );
    }
    // The rogue trusts our CA (so it would accept the listener) but its own certificate
    // is another CA's: the listener's mutual authentication must refuse it. Opening may
    // fail outright (no peer reachable) or succeed with nothing getting through.
    match BridgeStage::open(config(&connect, &ca_path, &rogue, out_route)) {
        Err(error) => eprintln!("the rogue could not even open: {error}"),
        Ok(mut intruder) => assert!(
            !crosses(&mut intruder, &mut receiver, 2, Duration::from_secs(4)),
            "a peer with another CA's certificate got a message through"
        ),
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn tls_endpoints_need_certificates_and_plain_tcp_stays_on_loopback() {
    let error = BridgeConfig::parse(
        "robot = \"r\"\nlisten = [\"tls/127.0.0.1:7447\"]\n[[out]]\nchannel = \"graph/delta\"\n",
    )
    .unwrap_err()
    .to_string();
    assert!(error.contains("needs the `[tls]` certificates"), "{error}");
    let error = BridgeConfig::parse(
        "robot = \"r\"\nconnect = [\"tcp/10.1.2.3:7447\"]\n[[out]]\nchannel = \"graph/delta\"\n",
    )
    .unwrap_err()
    .to_string();
    assert!(error.contains("not a loopback address"), "{error}");
    let error = BridgeConfig::parse(
        "robot = \"r\"\nlisten = [\"tls/127.0.0.1:7447\"]\n[tls]\nca_certificate = \"/no/ca.pem\"\n\
         certificate = \"/no/c.pem\"\nprivate_key = \"/no/k.pem\"\n[[out]]\nchannel = \"graph/delta\"\n",
    )
    .unwrap_err()
    .to_string();
    assert!(error.contains("tls.ca_certificate"), "{error}");
}
