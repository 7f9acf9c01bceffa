//! The adapters end to end through the real ONNX Runtime, with the tiny models of
//! `scripts/make_tiny_models.py` (committed under `testdata/tiny`, same signatures as the
//! real exports). Needs the runtime library from `scripts/setup.sh` (CI runs it first);
//! without it the tests fail with the setup command in the message.

// Helpers outside `#[test]` functions are test code too; clippy.toml's allow-*-in-tests
// covers only the test functions themselves.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use cgfm_core::camera::{PinholeIntrinsics, t_world_camera};
use cgfm_perception::clip::Clip;
use cgfm_perception::config::{
    ClipConfig, DetectorConfig, DetectorKind, PerceptionConfig, RuntimeConfig, SegmenterConfig,
};
use cgfm_perception::image::{
    Filter, Resampling, SAM_PIXEL_MEAN, SAM_PIXEL_STD, clip_preprocess, letterbox, resize_chw,
    sam_preprocess,
};
use cgfm_perception::image_goal::redetect;
use cgfm_perception::lift::DepthView;
use cgfm_perception::sam::SamSegmenter;
use cgfm_perception::yolo::YoloDetector;
use cgfm_perception::{
    Detector, Frame, ImageTextEmbedder, PerceptionChain, PerceptionError, RgbImage, Runtime,
    Segmenter, similarity,
};
use nalgebra::Point3;
use ort::value::Tensor;

fn tiny(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("testdata/tiny")
        .join(name)
}

fn runtime() -> &'static Runtime {
    static RUNTIME: OnceLock<Runtime> = OnceLock::new();
    RUNTIME.get_or_init(|| match Runtime::new(&RuntimeConfig::default()) {
        Ok(runtime) => runtime,
        Err(error) => panic!("the adapter tests need ONNX Runtime: {error}"),
    })
}

fn clip_config() -> ClipConfig {
    ClipConfig {
        image_model: tiny("clip_image.onnx"),
        text_model: Some(tiny("clip_text.onnx")),
        tokenizer: Some(tiny("tokenizer.json")),
        image_size: None,
        mean: cgfm_perception::config::CLIP_MEAN,
        std: cgfm_perception::config::CLIP_STD,
        context_length: None,
        pad_token: "<|endoftext|>".into(),
        attribute_words: Vec::new(),
        attribute_prompt: "a {} object".into(),
        attribute_min_probability: 0.5,
    }
}

fn detector_config(kind: DetectorKind, vocabulary: &[&str]) -> DetectorConfig {
    DetectorConfig {
        kind,
        model: tiny(match kind {
            DetectorKind::Yolov8 => "yolov8.onnx",
            DetectorKind::YoloWorld => "yolo_world.onnx",
        }),
        vocabulary: vocabulary.iter().map(|s| s.to_string()).collect(),
        prompt_template: "{}".into(),
        input_width: None,
        input_height: None,
        score_threshold: 0.25,
        iou_threshold: 0.45,
        max_detections: 100,
        class_agnostic_nms: false,
    }
}

fn segmenter_config() -> SegmenterConfig {
    SegmenterConfig {
        encoder: tiny("sam_encoder.onnx"),
        decoder: tiny("sam_decoder.onnx"),
        long_side: None,
        mask_threshold: 0.0,
    }
}

/// A deterministic pseudo-random RGB image.
fn noise_image(width: u32, height: u32, seed: u32) -> Vec<u8> {
    let mut state = seed.wrapping_mul(2_654_435_761).wrapping_add(1);
    (0..3 * width * height)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            (state >> 24) as u8
        })
        .collect()
}

const GREY: [u8; 3] = [128, 128, 128];
const RED: [u8; 3] = [255, 0, 0];
const GREEN: [u8; 3] = [0, 255, 0];

/// A grey `width` × `height` image with coloured squares at (x0, y0, side).
fn squares(width: u32, height: u32, squares: &[([u8; 3], u32, u32, u32)]) -> Vec<u8> {
    let mut rgb = GREY.repeat((width * height) as usize);
    for &(colour, x0, y0, side) in squares {
        for v in y0..y0 + side {
            for u in x0..x0 + side {
                let i = 3 * (v * width + u) as usize;
                rgb[i..i + 3].copy_from_slice(&colour);
            }
        }
    }
    rgb
}

/// ONNX Runtime's own Resize on the image (planar f32 0..255 in, planar out).
fn reference_resize(model: &str, image: &RgbImage<'_>, out_w: u32, out_h: u32) -> Vec<f32> {
    let (w, h) = (image.width() as usize, image.height() as usize);
    let mut planar = vec![0.0f32; 3 * w * h];
    for (i, px) in image.rgb().chunks(3).enumerate() {
        for c in 0..3 {
            planar[c * w * h + i] = f32::from(px[c]);
        }
    }
    let mut session = runtime()
        .load(&tiny(model), "reference resize")
        .expect("reference model");
    let raw = Tensor::from_array(([1i64, 3, h as i64, w as i64], planar)).expect("raw tensor");
    let sizes = Tensor::from_array(([4i64], vec![1i64, 3, i64::from(out_h), i64::from(out_w)]))
        .expect("sizes");
    let outputs = session
        .session
        .run(ort::inputs!["raw" => raw, "sizes" => sizes])
        .expect("reference runs");
    let (dims, data) = outputs["resized"].try_extract_tensor::<f32>().expect("f32");
    assert_eq!(
        dims.iter().copied().collect::<Vec<_>>(),
        vec![1, 3, i64::from(out_h), i64::from(out_w)]
    );
    data.to_vec()
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// Output indices whose resampling window lies inside the input. At the borders ONNX
/// Runtime repeats the edge pixel while PIL (and cgfm) renormalise the clipped window, so
/// the reference is only compared where no clipping happens; the border rule has its own
/// unit test in `image.rs`.
fn interior(n_in: u32, n_out: u32, support: f64, antialias: bool) -> Vec<bool> {
    let scale = f64::from(n_in) / f64::from(n_out);
    let reach = support * if antialias { scale.max(1.0) } else { 1.0 };
    (0..n_out)
        .map(|i| {
            let centre = (f64::from(i) + 0.5) * scale;
            centre - reach >= 0.0 && centre + reach <= f64::from(n_in)
        })
        .collect()
}

/// Max |a − b| over planar [3, h, w] tensors where both row and column are interior.
fn max_interior_diff(a: &[f32], b: &[f32], rows: &[bool], cols: &[bool]) -> f32 {
    assert_eq!(a.len(), b.len());
    let (h, w) = (rows.len(), cols.len());
    let mut worst = 0.0f32;
    let mut compared = 0;
    for c in 0..3 {
        for y in (0..h).filter(|&y| rows[y]) {
            for x in (0..w).filter(|&x| cols[x]) {
                let i = c * h * w + y * w + x;
                worst = worst.max((a[i] - b[i]).abs());
                compared += 1;
            }
        }
    }
    assert!(
        compared * 2 >= a.len(),
        "most pixels are compared ({compared} of {})",
        a.len()
    );
    worst
}

#[test]
fn resampling_matches_onnx_runtime_resize() {
    let rgb = noise_image(73, 47, 1);
    let image = RgbImage::new(73, 47, &rgb).expect("image");
    for (model, filter, antialias) in [
        ("ref_resize_linear.onnx", Filter::Bilinear, false),
        ("ref_resize_linear_aa.onnx", Filter::Bilinear, true),
        ("ref_resize_cubic_aa.onnx", Filter::Bicubic, true),
    ] {
        let support = if filter == Filter::Bicubic { 2.0 } else { 1.0 };
        for (out_w, out_h) in [(31, 21), (121, 80), (73, 19)] {
            let ours = resize_chw(&image, out_w, out_h, Resampling { filter, antialias });
            let reference = reference_resize(model, &image, out_w, out_h);
            let rows = interior(47, out_h, support, antialias);
            let cols = interior(73, out_w, support, antialias);
            let diff = max_interior_diff(&ours, &reference, &rows, &cols);
            assert!(diff < 0.02, "{model} {out_w}x{out_h}: max |diff| {diff}");
        }
    }
}

#[test]
fn clip_preprocessing_matches_the_reference_pipeline() {
    let (w, h) = (300u32, 200u32);
    let rgb = noise_image(w, h, 2);
    let image = RgbImage::new(w, h, &rgb).expect("image");
    let mean = cgfm_perception::config::CLIP_MEAN;
    let std = cgfm_perception::config::CLIP_STD;
    let ours = clip_preprocess(&image, 224, mean, std);
    // torchvision: short side 224, long side int(224 * 300 / 200) = 336; crop left
    // round((336 - 224) / 2) = 56.
    let resized = reference_resize("ref_resize_cubic_aa.onnx", &image, 336, 224);
    let mut reference = Vec::with_capacity(3 * 224 * 224);
    for c in 0..3 {
        for y in 0..224 {
            for x in 0..224 {
                let v = resized[c * 336 * 224 + y * 336 + 56 + x];
                reference.push((v / 255.0 - mean[c]) / std[c]);
            }
        }
    }
    // Rows are upscaled 200 → 224 (border rows differ by convention, see `interior`);
    // the crop keeps only interior columns.
    let rows = interior(200, 224, 2.0, true);
    let diff = max_interior_diff(&ours.data, &reference, &rows, &[true; 224]);
    assert!(diff < 1e-3, "max |diff| {diff}");
}

#[test]
fn letterbox_and_sam_preprocessing_match_the_reference() {
    let (w, h) = (200u32, 150u32);
    let rgb = noise_image(w, h, 3);
    let image = RgbImage::new(w, h, &rgb).expect("image");

    // YOLO: 200x150 into 320x320 → scale 1.6, 320x240, 40 px grey bands top and bottom.
    let (ours, lb) = letterbox(&image, 320, 320);
    assert_eq!((lb.scale, lb.pad_left_px, lb.pad_top_px), (1.6, 0.0, 40.0));
    let resized = reference_resize("ref_resize_linear.onnx", &image, 320, 240);
    let mut reference = vec![114.0 / 255.0; 3 * 320 * 320];
    for c in 0..3 {
        for y in 0..240 {
            for x in 0..320 {
                reference[c * 320 * 320 + (40 + y) * 320 + x] =
                    resized[c * 320 * 240 + y * 320 + x] / 255.0;
            }
        }
    }
    let diff = max_abs_diff(&ours.data, &reference);
    assert!(diff < 1e-4, "letterbox max |diff| {diff}");

    // SAM: long side 256 → 256x192 (int(150 * 1.28 + 0.5)), normalised, zero-padded below.
    let (ours, scale) = sam_preprocess(&image, 256);
    assert_eq!(scale, 1.28);
    let resized = reference_resize("ref_resize_linear_aa.onnx", &image, 256, 192);
    let mut reference = vec![0.0f32; 3 * 256 * 256];
    for c in 0..3 {
        for y in 0..192 {
            for x in 0..256 {
                let v = resized[c * 256 * 192 + y * 256 + x];
                reference[c * 256 * 256 + y * 256 + x] = (v - SAM_PIXEL_MEAN[c]) / SAM_PIXEL_STD[c];
            }
        }
    }
    let mut rows = interior(150, 192, 1.0, true);
    rows.extend([true; 64]);
    let diff = max_interior_diff(
        &ours.data,
        &reference,
        &rows,
        &interior(200, 256, 1.0, true),
    );
    assert!(diff < 1e-3, "SAM max |diff| {diff}");
}

#[test]
fn clip_embeddings_are_normalised_and_carry_the_preprocessed_colour() {
    let mut clip = Clip::new(runtime(), &clip_config()).expect("tiny CLIP loads");
    assert_eq!(clip.dimension(), 16);
    let colour = [200u8, 100, 50];
    let a = colour.repeat(300 * 200);
    let b = colour.repeat(64 * 64);
    let red = RED.repeat(64 * 64);
    let images = [
        RgbImage::new(300, 200, &a).expect("a"),
        RgbImage::new(64, 64, &b).expect("b"),
        RgbImage::new(64, 64, &red).expect("red"),
    ];
    let e = clip.embed_images(&images).expect("embeds");
    for v in &e {
        let norm: f32 = v.iter().map(|x| x * x).sum::<f32>().sqrt();
        assert!((norm - 1.0).abs() < 1e-5, "{norm}");
    }
    assert!(similarity(&e[0], &e[1]) > 0.9999);
    assert!(similarity(&e[0], &e[2]) < similarity(&e[0], &e[1]) - 0.05);
    // The tiny vision tower's first three outputs are the normalised mean pixel: their
    // ratios are the preprocessing's numbers.
    let normalised: Vec<f32> = (0..3)
        .map(|c| (f32::from(colour[c]) / 255.0 - clip_config().mean[c]) / clip_config().std[c])
        .collect();
    assert!((e[0][0] / e[0][1] - normalised[0] / normalised[1]).abs() < 1e-3);
    assert!((e[0][2] / e[0][1] - normalised[2] / normalised[1]).abs() < 1e-3);
}

#[test]
fn clip_text_is_tokenized_padded_and_embedded() {
    let mut clip = Clip::new(runtime(), &clip_config()).expect("tiny CLIP loads");
    let text = clip.text.as_ref().expect("text tower");
    assert_eq!(text.context_length(), 77);
    let (ids, mask) = text.tokenize("Red mug").expect("tokenizes");
    assert_eq!(ids.len(), 77);
    assert_eq!(&ids[..4], &[0, 3, 9, 1], "start, red, mug, end");
    assert!(
        ids[4..].iter().all(|&i| i == 1),
        "padded with the end token"
    );
    assert_eq!(mask.iter().sum::<u32>(), 4);
    let e = clip
        .embed_texts(&["red", "green", "red mug"])
        .expect("embeds");
    assert!((e[0][0] - 1.0).abs() < 1e-6, "{:?}", e[0]);
    assert!(similarity(&e[0], &e[1]).abs() < 1e-6);
    assert!(similarity(&e[0], &e[2]) > 0.5);
}

#[test]
fn yolov8_finds_coloured_squares_through_the_letterbox() {
    let config = detector_config(DetectorKind::Yolov8, &["mug", "plant"]);
    let mut detector = YoloDetector::new(runtime(), &config, None).expect("tiny YOLOv8 loads");
    assert_eq!(detector.input_size(), (640, 640));
    // 640x480 letterboxes with 80 px on top: these squares sit on the model's 32 px grid.
    let rgb = squares(640, 480, &[(RED, 288, 176, 96), (GREEN, 32, 16, 96)]);
    let image = RgbImage::new(640, 480, &rgb).expect("image");
    let mut found = detector.detect(&image).expect("detects");
    found.sort_by(|a, b| a.category.cmp(&b.category));
    assert_eq!(found.len(), 2, "{found:?}");
    assert_eq!(found[0].category, "mug");
    assert_eq!(found[0].bbox_px, [288.0, 176.0, 384.0, 272.0]);
    assert!(found[0].score > 0.9);
    assert_eq!(found[1].category, "plant");
    assert_eq!(found[1].bbox_px, [32.0, 16.0, 128.0, 112.0]);

    let grey = squares(640, 480, &[]);
    let empty = RgbImage::new(640, 480, &grey).expect("image");
    assert!(detector.detect(&empty).expect("detects").is_empty());
}

#[test]
fn yolo_world_scores_come_from_the_vocabulary_embeddings() {
    let mut clip = Clip::new(runtime(), &clip_config()).expect("tiny CLIP loads");
    let config = detector_config(DetectorKind::YoloWorld, &["red", "green"]);
    let mut detector =
        YoloDetector::new(runtime(), &config, Some(&mut clip)).expect("tiny YOLO-World loads");
    let rgb = squares(640, 480, &[(RED, 288, 176, 96), (GREEN, 32, 16, 96)]);
    let image = RgbImage::new(640, 480, &rgb).expect("image");
    let found = detector.detect(&image).expect("detects");
    assert_eq!(found.len(), 2, "{found:?}");
    let red = found
        .iter()
        .find(|d| d.category == "red")
        .expect("red found");
    assert_eq!(red.bbox_px, [288.0, 176.0, 384.0, 272.0]);

    // A new vocabulary without reloading: only green things now.
    detector
        .set_vocabulary(vec!["plant".into()], &["green".into()], &mut clip)
        .expect("vocabulary changes");
    let found = detector.detect(&image).expect("detects");
    assert_eq!(found.len(), 1, "{found:?}");
    assert_eq!(found[0].category, "plant");
    assert_eq!(found[0].bbox_px, [32.0, 16.0, 128.0, 112.0]);
}

fn refused(result: Result<impl Sized, PerceptionError>) -> String {
    match result {
        Ok(_) => panic!("a model with the wrong signature was accepted"),
        Err(error) => {
            assert!(
                matches!(error, PerceptionError::Signature { .. }),
                "{error:?}"
            );
            error.to_string()
        }
    }
}

#[test]
fn models_with_the_wrong_signature_are_refused_naming_the_tensor() {
    // A CLIP vision tower is not a detector: no [1, 4 + C, N] output.
    let mut config = detector_config(DetectorKind::Yolov8, &["mug", "plant"]);
    config.model = tiny("clip_image.onnx");
    let message = refused(YoloDetector::new(runtime(), &config, None));
    assert!(
        message.contains("`output0`") && message.contains("[1, 4 + 2 classes = 6, anchors]"),
        "{message}"
    );
    assert!(message.contains("image_embeds"), "{message}");

    // The right family with the wrong vocabulary size.
    let config = detector_config(DetectorKind::Yolov8, &["mug", "plant", "chair"]);
    let message = refused(YoloDetector::new(runtime(), &config, None));
    assert!(
        message.contains("= 7") && message.contains("f32 [1, 6, 8400]"),
        "{message}"
    );

    // A YOLO-World export configured as a plain YOLOv8.
    let mut config = detector_config(DetectorKind::Yolov8, &["mug", "plant"]);
    config.model = tiny("yolo_world.onnx");
    let message = refused(YoloDetector::new(runtime(), &config, None));
    assert!(
        message.contains("txt_feats") && message.contains("one input"),
        "{message}"
    );

    // A detector is not a CLIP vision tower.
    let mut clip = clip_config();
    clip.image_model = tiny("yolov8.onnx");
    clip.text_model = None;
    clip.tokenizer = None;
    let message = refused(Clip::new(runtime(), &clip));
    assert!(
        message.contains("image_embeds") && message.contains("output0"),
        "{message}"
    );

    // A text tower with another context length than configured.
    let mut clip = clip_config();
    clip.context_length = Some(64);
    let message = refused(Clip::new(runtime(), &clip));
    assert!(
        message.contains("`input_ids`") && message.contains("[?, 64]"),
        "{message}"
    );

    // An encoder is not a prompt decoder.
    let mut sam = segmenter_config();
    sam.decoder = tiny("sam_encoder.onnx");
    let message = refused(SamSegmenter::new(runtime(), &sam));
    assert!(
        message.contains("`image_embeddings`") && message.contains("an input f32 [1, 256, 64, 64]"),
        "{message}"
    );

    // Configured input size that the model does not have.
    let mut config = detector_config(DetectorKind::Yolov8, &["mug", "plant"]);
    config.input_width = Some(320);
    let message = refused(YoloDetector::new(runtime(), &config, None));
    assert!(message.contains("width 320"), "{message}");
}

#[test]
fn sam_masks_follow_the_box_prompt() {
    let mut sam = SamSegmenter::new(runtime(), &segmenter_config()).expect("tiny SAM loads");
    assert_eq!(sam.long_side(), 1024);
    let rgb = noise_image(640, 480, 4);
    let image = RgbImage::new(640, 480, &rgb).expect("image");
    let masks = sam
        .segment(
            &image,
            &[[100.0, 50.0, 300.0, 200.0], [600.0, 400.0, 640.0, 480.0]],
        )
        .expect("segments");
    assert_eq!(masks.len(), 2);
    assert_eq!((masks[0].width, masks[0].height), (640, 480));
    assert_eq!(masks[0].area(), 200 * 150);
    assert!(masks[0].pixels[60 * 640 + 150] && !masks[0].pixels[49 * 640 + 150]);
    assert!(!masks[0].pixels[60 * 640 + 300] && masks[0].pixels[60 * 640 + 299]);
    assert_eq!(masks[1].area(), 40 * 80);
}

/// 640x480 RGB-D: a red 96 px square at depth 2.0 m (the object) in front of a wall at
/// 4.0 m with a green square at 4.0 m; camera at (1, 2) looking along +y, 1.2 m high.
struct Scene {
    rgb: Vec<u8>,
    depth: Vec<f32>,
    k: PinholeIntrinsics,
    pose: nalgebra::Isometry3<f64>,
}

fn scene() -> Scene {
    let rgb = squares(640, 480, &[(RED, 288, 176, 96), (GREEN, 32, 16, 96)]);
    let mut depth = vec![4.0f32; 640 * 480];
    for v in 176..272 {
        for u in 288..384 {
            depth[v * 640 + u] = 2.0;
        }
    }
    Scene {
        rgb,
        depth,
        k: PinholeIntrinsics::from_hfov(640, 480, 70f64.to_radians()),
        pose: t_world_camera(1.0, 2.0, std::f64::consts::FRAC_PI_2, 1.2),
    }
}

impl Scene {
    fn frame(&self) -> Frame<'_> {
        Frame {
            seq: 5,
            image: RgbImage::new(640, 480, &self.rgb).expect("image"),
            depth: DepthView {
                depth_m: &self.depth,
                intrinsics: &self.k,
                t_world_camera: &self.pose,
            },
        }
    }

    /// Independent expectation for a square of pixels [u0, u0 + side) at `depth_m`:
    /// the world point of its centre and its trimmed (10–90 %) world extent.
    fn expected(&self, u0: u32, v0: u32, side: u32, depth_m: f64) -> (Point3<f64>, f64) {
        let centre_u = f64::from(u0) + f64::from(side) / 2.0;
        let centre_v = f64::from(v0) + f64::from(side) / 2.0;
        let camera = Point3::new(
            (centre_u - self.k.cx) / self.k.fx * depth_m,
            (centre_v - self.k.cy) / self.k.fy * depth_m,
            depth_m,
        );
        let pixel_m = depth_m / self.k.fx;
        (self.pose * camera, f64::from(side) * 0.8 * pixel_m)
    }
}

fn chain_config_toml(dir: &Path) -> PathBuf {
    let text = format!(
        r#"
        [clip]
        image_model = "{models}/clip_image.onnx"
        text_model = "{models}/clip_text.onnx"
        tokenizer = "{models}/tokenizer.json"
        attribute_words = ["red", "green", "blue"]
        [detector]
        kind = "yolov8"
        model = "{models}/yolov8.onnx"
        vocabulary = ["mug", "plant"]
        [segmenter]
        encoder = "{models}/sam_encoder.onnx"
        decoder = "{models}/sam_decoder.onnx"
        [lift]
        max_depth_m = 5.0
        "#,
        models = tiny("").display()
    );
    std::fs::create_dir_all(dir).expect("temp dir");
    let path = dir.join("perception.toml");
    std::fs::write(&path, text).expect("write config");
    path
}

#[test]
fn chain_lifts_masks_to_the_right_world_box() {
    let dir = std::env::temp_dir().join(format!("cgfm-perception-chain-{}", std::process::id()));
    let config = PerceptionConfig::load(&chain_config_toml(&dir)).expect("config loads");
    let _ = std::fs::remove_dir_all(&dir);
    let mut chain = PerceptionChain::from_config(&config).expect("chain loads");
    let scene = scene();
    let detections = chain.process(&scene.frame()).expect("processes");
    assert_eq!(detections.len(), 2, "{detections:?}");
    let mug = detections
        .iter()
        .find(|d| d.category == "mug")
        .expect("mug");
    let (centre, extent) = scene.expected(288, 176, 96, 2.0);
    assert!(
        (mug.centroid_world - centre).norm() < 0.01,
        "{} vs {centre}",
        mug.centroid_world
    );
    // Looking along +y: image x spans world x, image y spans world z; depth is flat.
    assert!(
        (mug.extent_world_m.x - extent).abs() < 0.01,
        "{}",
        mug.extent_world_m
    );
    assert!(
        (mug.extent_world_m.z - extent).abs() < 0.01,
        "{}",
        mug.extent_world_m
    );
    assert!(mug.extent_world_m.y.abs() < 1e-6);
    assert_eq!(mug.view.bbox_px, [288, 176, 384, 272]);
    assert_eq!(mug.view.frame_seq, 5);
    let crop = mug.view.crop.as_ref().expect("crop");
    assert_eq!((crop.width, crop.height), (96, 96));
    assert_eq!(&crop.rgb[..3], &RED);
    assert_eq!(
        mug.attributes,
        vec!["red".to_owned()],
        "CLIP zero-shot colour"
    );
    assert_eq!(mug.feature.len(), 16);
    let norm: f32 = mug.feature.iter().map(|x| x * x).sum::<f32>().sqrt();
    assert!((norm - 1.0).abs() < 1e-5);

    let plant = detections
        .iter()
        .find(|d| d.category == "plant")
        .expect("plant");
    let (centre, _) = scene.expected(32, 16, 96, 4.0);
    assert!(
        (plant.centroid_world - centre).norm() < 0.01,
        "{} vs {centre}",
        plant.centroid_world
    );
}

#[test]
fn image_goal_is_redetected_by_embedding_similarity() {
    let mut clip = Clip::new(runtime(), &clip_config()).expect("tiny CLIP loads");
    let config = detector_config(DetectorKind::Yolov8, &["thing", "other thing"]);
    let mut detector = YoloDetector::new(runtime(), &config, None).expect("tiny YOLOv8 loads");
    let scene = scene();
    let observation = RgbImage::new(640, 480, &scene.rgb).expect("image");
    // The goal photo: a green object on a slightly different background.
    let goal_rgb = squares(120, 120, &[(GREEN, 20, 20, 80)]);
    let goal = RgbImage::new(120, 120, &goal_rgb).expect("goal");
    let goal_embedding = clip.embed_images(&[goal]).expect("embeds").remove(0);
    let found = redetect(&mut detector, &mut clip, &observation, &goal_embedding)
        .expect("runs")
        .expect("a match");
    assert_eq!(found.detection.bbox_px, [32.0, 16.0, 128.0, 112.0]);
    assert_eq!(found.all_similarities.len(), 2);
    assert!(
        found
            .all_similarities
            .iter()
            .all(|s| *s <= found.similarity)
    );

    // The same through the chain, lifted to 3-D.
    let segmenter = SamSegmenter::new(runtime(), &segmenter_config()).expect("tiny SAM loads");
    let mut chain = PerceptionChain::new(
        Box::new(detector),
        Some(Box::new(segmenter)),
        Some(Box::new(clip)),
        Default::default(),
    );
    let (detection, matched) = chain
        .localise_image_goal(&scene.frame(), &goal_embedding)
        .expect("runs")
        .expect("localised");
    assert_eq!(matched.detection.category, "other thing");
    let (centre, _) = scene.expected(32, 16, 96, 4.0);
    assert!((detection.centroid_world - centre).norm() < 0.01);
    let _ = chain.detector_mut().vocabulary();
}
