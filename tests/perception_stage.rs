//! The perception stage as a launched process with the tiny ONNX chain: the test is the
//! camera (it publishes RGB-D frames with a red square at a known depth on
//! `sensor/rgbd`), the stage detects, segments and lifts it, and the test reads the
//! batches on `perception/detections` and the stage's status file.

use std::path::Path;
use std::time::{Duration, Instant};

use cgfm_core::camera::{PinholeIntrinsics, t_world_camera};
use cgfm_system_tests::{Launcher, Scratch, binary, unique_domain, wait_until};
use cgfm_wire::perception::{DETECTIONS, DetectionBatch};
use cgfm_wire::sensor::{Intrinsics, RgbdFrame};

const W: u32 = 640;
const H: u32 = 480;
/// The red square: pixels [288, 384) × [176, 272), on the tiny detector's 32 px grid.
const SQUARE: (u32, u32, u32) = (288, 176, 96);
const SQUARE_DEPTH_M: f32 = 2.0;

fn tiny(name: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../crates/perception/testdata/tiny")
        .join(name)
        .display()
        .to_string()
}

fn write_frame(
    frame: &mut RgbdFrame,
    seq: u64,
    k: &PinholeIntrinsics,
    pose: &nalgebra::Isometry3<f64>,
) {
    frame.header.seq = seq;
    frame.header.stamp_ns = seq * 50_000_000;
    frame.header.width = W;
    frame.header.height = H;
    let t = pose.translation.vector;
    frame.header.t_world_camera_xyz_m = [t.x, t.y, t.z];
    let q = pose.rotation.quaternion();
    frame.header.t_world_camera_quat_xyzw = [q.i, q.j, q.k, q.w];
    frame.header.intrinsics = Intrinsics {
        fx: k.fx,
        fy: k.fy,
        cx: k.cx,
        cy: k.cy,
    };
    let (x0, y0, side) = SQUARE;
    let rgb = frame.rgb_used_mut();
    for v in 0..H {
        for u in 0..W {
            let i = 3 * (v * W + u) as usize;
            let inside = (x0..x0 + side).contains(&u) && (y0..y0 + side).contains(&v);
            rgb[i..i + 3].copy_from_slice(if inside {
                &[255, 0, 0]
            } else {
                &[128, 128, 128]
            });
        }
    }
    let depth = frame.depth_used_m_mut();
    for v in 0..H {
        for u in 0..W {
            let inside = (x0..x0 + side).contains(&u) && (y0..y0 + side).contains(&v);
            depth[(v * W + u) as usize] = if inside { SQUARE_DEPTH_M } else { 4.0 };
        }
    }
    frame.seal();
}

#[test]
fn launched_stage_detects_and_lifts_what_the_camera_shows() {
    let domain = unique_domain("perception");
    let scratch = Scratch::new(&domain);
    let models = scratch.write(
        "models.toml",
        &format!(
            "[detector]\nkind = \"yolov8\"\nmodel = \"{}\"\nvocabulary = [\"mug\", \"plant\"]\n\
             [segmenter]\nencoder = \"{}\"\ndecoder = \"{}\"\n",
            tiny("yolov8.onnx"),
            tiny("sam_encoder.onnx"),
            tiny("sam_decoder.onnx"),
        ),
    );
    let stage_config = scratch.write(
        "stage.toml",
        &format!("chain = \"onnx\"\nmodels = \"{}\"\n", models.display()),
    );
    let status_path = scratch.path("status.json");
    let graph = scratch.write(
        "graph.toml",
        &format!(
            "[[stage]]\nname = \"perception\"\ncommand = \"{}\"\nargs = [\"--config\", \"{}\", \"--status\", \"{}\"]\n\
             rate_hz = 20\nhealth_timeout_ms = 5000\nstartup_timeout_ms = 10000\n",
            binary("cgfm-perception").display(),
            stage_config.display(),
            status_path.display(),
        ),
    );
    let launcher = Launcher::start(&graph, &domain, &[]);

    let bus = cgfm_bus::Bus::open(&domain, "test-camera").expect("bus");
    let camera = bus
        .frame_publisher::<RgbdFrame>()
        .expect("camera publisher");
    let detections = bus
        .bytes_subscriber(DETECTIONS)
        .expect("detections subscriber");
    let k = PinholeIntrinsics::from_hfov(W, H, 70f64.to_radians());
    let pose = t_world_camera(1.0, 2.0, std::f64::consts::FRAC_PI_2, 1.2);

    let started = Instant::now();
    let mut batches: Vec<DetectionBatch> = Vec::new();
    let mut seq = 0;
    while started.elapsed() < Duration::from_secs(20) && batches.len() < 5 {
        camera
            .publish_with(|frame| write_frame(frame, seq, &k, &pose))
            .expect("publish frame");
        seq += 1;
        std::thread::sleep(Duration::from_millis(50));
        detections
            .receive_all(|bytes| {
                batches.push(cgfm_wire::decode::<DetectionBatch>(bytes).expect("decodable batch"))
            })
            .expect("receive");
    }
    assert!(
        batches.len() >= 5,
        "only {} batches\n{}",
        batches.len(),
        launcher.log_text()
    );
    assert!(batches.windows(2).all(|w| w[0].frame_seq < w[1].frame_seq));

    // The square's centre back-projected at its depth: the expected world centroid.
    let (x0, y0, side) = SQUARE;
    let centre_u = f64::from(x0) + f64::from(side) / 2.0;
    let centre_v = f64::from(y0) + f64::from(side) / 2.0;
    let d = f64::from(SQUARE_DEPTH_M);
    let expected = pose
        * nalgebra::Point3::new(
            (centre_u - k.cx) / k.fx * d,
            (centre_v - k.cy) / k.fy * d,
            d,
        );
    for batch in &batches {
        assert_eq!(batch.detections.len(), 1, "{batch:?}");
        let mug = &batch.detections[0];
        assert_eq!(mug.category, "mug");
        assert_eq!(mug.view.bbox_px, [288, 176, 384, 272]);
        assert!(
            (mug.centroid_world - expected).norm() < 0.01,
            "{} vs {expected}",
            mug.centroid_world
        );
        assert_eq!(batch.stamp_ns, batch.frame_seq * 50_000_000);
    }

    let status: serde_json::Value = wait_until(Duration::from_secs(5), "a status file", || {
        let bytes = std::fs::read(&status_path).ok()?;
        serde_json::from_slice::<serde_json::Value>(&bytes)
            .ok()
            .filter(|s| s["frames_processed"].as_u64() >= Some(5))
    });
    assert_eq!(status["chain"], "onnx");
    assert_eq!(status["chain_errors"], 0);
    assert_eq!(status["frames_corrupt"], 0);
    assert!(
        status["latency_ms_p50"].as_f64().is_some_and(|ms| ms > 0.0),
        "{status}"
    );
    let received = status["frames_received"].as_u64().unwrap_or(0);
    let processed = status["frames_processed"].as_u64().unwrap_or(0);
    let stale = status["dropped_stale"].as_u64().unwrap_or(0);
    assert!(
        processed + stale <= received && received <= processed + stale + 1,
        "{status}"
    );

    // Dropping the launcher takes the stage down.
}

/// The same stage with the simulated detector: the test renders a procedural house and
/// publishes the frames; the stage (given the scene file) must report what the simulated
/// detector reports in-process for that frame.
#[test]
fn launched_stage_runs_the_simulated_detector_on_rendered_frames() {
    use cgfm_sim::generate::{GeneratorConfig, generate_house};
    use cgfm_sim::perception::{DetectorConfig, DetectorInput, SimulatedDetector};
    use cgfm_sim::render::{CameraConfig, LabelImage, Renderer, RgbdImage};

    let domain = unique_domain("perception-sim");
    let scratch = Scratch::new(&domain);
    let scene = generate_house(&GeneratorConfig {
        seed: 5,
        target_objects: Some(60),
        ..Default::default()
    });
    let scene_path = scratch.write("scene.json", &scene.to_json());
    let stage_config = scratch.write(
        "stage.toml",
        &format!(
            "chain = \"simulated\"\n[simulated]\nscene = \"{}\"\n[simulated.detector]\n\
             miss_rate = 0.0\nfalse_positive_rate = 0.0\nlabel_confusion_rate = 0.0\n\
             min_mask_px = 40\nmax_range_m = 6.0\ncrops = true\nseed = 0\n",
            scene_path.display()
        ),
    );
    let status_path = scratch.path("status.json");
    let graph = scratch.write(
        "graph.toml",
        &format!(
            "[[stage]]\nname = \"perception\"\ncommand = \"{}\"\nargs = [\"--config\", \"{}\", \"--status\", \"{}\"]\n\
             rate_hz = 20\nhealth_timeout_ms = 5000\nstartup_timeout_ms = 10000\n",
            binary("cgfm-perception").display(),
            stage_config.display(),
            status_path.display(),
        ),
    );
    let launcher = Launcher::start(&graph, &domain, &[]);

    // A view across the first room, rendered once and published repeatedly.
    let camera = CameraConfig::default();
    let renderer = Renderer::new(&scene, camera);
    let room = &scene.rooms[0];
    let (x, y) = (room.min_m[0] + 0.5, room.min_m[1] + 0.5);
    let yaw = ((room.max_m[1] - y) / 2.0).atan2((room.max_m[0] - x) / 2.0);
    let (mut image, mut labels) = (RgbdImage::new(1, 1), LabelImage::new(1, 1));
    renderer.render(x, y, yaw, &mut image, &mut labels);
    let pose = t_world_camera(x, y, yaw, camera.height_m);
    let k = camera.intrinsics();
    let mut reference = SimulatedDetector::new(&scene, DetectorConfig::perfect());
    let mut expected = reference.detect(&DetectorInput {
        frame_seq: 0,
        t_world_camera: &pose,
        intrinsics: &k,
        image: &image,
        labels: &labels,
    });
    assert!(!expected.is_empty(), "the test view sees objects");
    let key = |d: &cgfm_core::detection::Detection| (d.category.clone(), d.view.bbox_px);
    expected.sort_by_key(key);

    let bus = cgfm_bus::Bus::open(&domain, "test-sim-camera").expect("bus");
    let publisher = bus
        .frame_publisher::<RgbdFrame>()
        .expect("camera publisher");
    let detections = bus
        .bytes_subscriber(DETECTIONS)
        .expect("detections subscriber");
    let started = Instant::now();
    let mut batches: Vec<DetectionBatch> = Vec::new();
    let mut seq = 0u64;
    while started.elapsed() < Duration::from_secs(20) && batches.len() < 3 {
        publisher
            .publish_with(|frame| {
                frame.header.seq = seq;
                frame.header.width = k.width;
                frame.header.height = k.height;
                let t = pose.translation.vector;
                frame.header.t_world_camera_xyz_m = [t.x, t.y, t.z];
                let q = pose.rotation.quaternion();
                frame.header.t_world_camera_quat_xyzw = [q.i, q.j, q.k, q.w];
                frame.header.intrinsics = Intrinsics {
                    fx: k.fx,
                    fy: k.fy,
                    cx: k.cx,
                    cy: k.cy,
                };
                frame.rgb_used_mut().copy_from_slice(&image.rgb);
                frame.depth_used_m_mut().copy_from_slice(&image.depth_m);
                frame.seal();
            })
            .expect("publish frame");
        seq += 1;
        std::thread::sleep(Duration::from_millis(60));
        detections
            .receive_all(|bytes| {
                batches.push(cgfm_wire::decode::<DetectionBatch>(bytes).expect("decodable batch"))
            })
            .expect("receive");
    }
    assert!(
        batches.len() >= 3,
        "only {} batches\n{}",
        batches.len(),
        launcher.log_text()
    );
    for batch in &batches {
        let mut got = batch.detections.clone();
        got.sort_by_key(key);
        assert_eq!(got.len(), expected.len(), "frame {}", batch.frame_seq);
        for (g, e) in got.iter().zip(&expected) {
            assert_eq!((&g.category, g.view.bbox_px), (&e.category, e.view.bbox_px));
            assert!((g.centroid_world - e.centroid_world).norm() < 1e-9);
            assert!((g.extent_world_m - e.extent_world_m).norm() < 1e-9);
            assert_eq!(g.view.frame_seq, batch.frame_seq);
        }
    }
    let status: serde_json::Value = wait_until(Duration::from_secs(5), "a status file", || {
        let bytes = std::fs::read(&status_path).ok()?;
        serde_json::from_slice::<serde_json::Value>(&bytes)
            .ok()
            .filter(|s| s["frames_processed"].as_u64() >= Some(3))
    });
    assert_eq!(status["chain"], "simulated");
    assert_eq!(status["chain_errors"], 0);
}
