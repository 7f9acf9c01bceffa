//! HM3D and GOAT-Bench end to end: the test writes an HM3D-layout scene (a semantic GLB
//! with per-vertex instance colours, its `*.semantic.txt` and a basis GLB) and a
//! GOAT-Bench episode file in the dataset's schema (plain and gzipped), imports both,
//! renders and runs the oracle; bad files are refused naming the file and the element.

#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

mod support;

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use cgfm_scene_import::goat::{GoatOptions, habitat_heading, habitat_yaw, import_goat, parse_goat};
use cgfm_scene_import::hm3d::{Hm3dOptions, floor_y_m, parse_semantic_txt, read_hm3d};
use cgfm_sim::episode::{EpisodeSet, Modality};
use cgfm_sim::oracle::run_oracle;
use cgfm_sim::render::{CameraConfig, LABEL_STRUCTURE, LabelImage, Renderer, RgbdImage};
use cgfm_sim::{SimConfig, Simulator};

/// Habitat y of the imported storey's floor (the fixture's floor is not at 0).
const FLOOR_Y: f64 = 0.1;

type Cuboid = ([f64; 3], [f64; 3]);
/// Vertices, per-vertex colours, triangles.
type Soup = (Vec<[f32; 3]>, Vec<[u8; 3]>, Vec<[u32; 3]>);

/// An instance of the fixture (z up, habitat floor at z = 0): txt id, colour, category,
/// region, parts.
struct Part {
    id: u32,
    rgb: [u8; 3],
    category: &'static str,
    region: i32,
    boxes: Vec<Cuboid>,
}

fn fixture() -> Vec<Part> {
    let part = |id, rgb, category, region, boxes| Part {
        id,
        rgb,
        category,
        region,
        boxes,
    };
    vec![
        part(
            1,
            [10, 200, 10],
            "floor",
            0,
            vec![([0.0, 0.0, -0.1], [6.0, 4.0, 0.0])],
        ),
        part(
            2,
            [230, 230, 220],
            "wall",
            -1,
            vec![
                ([0.0, 0.0, 0.0], [0.1, 4.0, 2.6]),
                ([5.9, 0.0, 0.0], [6.0, 4.0, 2.6]),
                ([0.0, 0.0, 0.0], [6.0, 0.1, 2.6]),
                ([0.0, 3.9, 0.0], [6.0, 4.0, 2.6]),
            ],
        ),
        part(
            3,
            [200, 200, 255],
            "ceiling",
            -1,
            vec![([0.0, 0.0, 2.6], [6.0, 4.0, 2.7])],
        ),
        part(
            4,
            [180, 20, 30],
            "bed",
            1,
            vec![([1.0, 1.0, 0.0], [3.0, 2.5, 0.6])],
        ),
        part(
            5,
            [20, 40, 200],
            "chair",
            0,
            vec![([4.5, 1.0, 0.0], [5.0, 1.5, 0.9])],
        ),
        // The storey above: a half floor slab and a sofa on it.
        part(
            6,
            [90, 90, 10],
            "floor",
            2,
            vec![([0.0, 0.0, 2.8], [3.0, 4.0, 2.9])],
        ),
        part(
            7,
            [250, 120, 0],
            "sofa",
            2,
            vec![([1.0, 1.0, 2.9], [2.0, 2.0, 3.4])],
        ),
        // Unannotated surface is black.
        part(
            0,
            [0, 0, 0],
            "",
            -1,
            vec![([5.5, 3.5, 0.0], [5.8, 3.8, 0.3])],
        ),
    ]
}

fn txt(parts: &[Part]) -> String {
    let mut out = String::from("HM3D Semantic Annotations\n");
    for p in parts.iter().filter(|p| p.id != 0) {
        out += &format!(
            "{},{:02X}{:02X}{:02X},\"{}\",{}\n",
            p.id, p.rgb[0], p.rgb[1], p.rgb[2], p.category, p.region
        );
    }
    out
}

/// A cuboid's 8 corners as habitat stores them (y up: (x, y, z)_z-up → (x, z + floor,
/// −y)) and its 12 triangles.
fn cuboid(c: &Cuboid) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
    let (a, b) = c;
    let mut v = Vec::new();
    for i in 0..8 {
        let p = [
            if i & 1 == 0 { a[0] } else { b[0] },
            if i & 2 == 0 { a[1] } else { b[1] },
            if i & 4 == 0 { a[2] } else { b[2] },
        ];
        v.push([p[0] as f32, (p[2] + FLOOR_Y) as f32, -p[1] as f32]);
    }
    // Counter-clockwise seen from outside (glTF's front faces): floors face up.
    let quads = [
        [0, 2, 3, 1],
        [4, 5, 7, 6],
        [0, 1, 5, 4],
        [2, 6, 7, 3],
        [0, 4, 6, 2],
        [1, 3, 7, 5],
    ];
    let t = quads
        .iter()
        .flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]])
        .collect();
    (v, t)
}

/// A soup of coloured cuboids.
fn soup(parts: &[Part]) -> Soup {
    let (mut v, mut c, mut t) = (Vec::new(), Vec::new(), Vec::new());
    for p in parts {
        for b in &p.boxes {
            let (pv, pt) = cuboid(b);
            let base = v.len() as u32;
            c.extend(std::iter::repeat_n(p.rgb, pv.len()));
            v.extend(pv);
            t.extend(pt.iter().map(|x| x.map(|k| k + base)));
        }
    }
    (v, c, t)
}

/// A GLB with one node and one triangle primitive; `colours` as COLOR_0 (u8,
/// normalised), `extensions_required` as the document says.
fn glb(
    vertices: &[[f32; 3]],
    colours: Option<&[[u8; 3]]>,
    triangles: &[[u32; 3]],
    extensions_required: &str,
) -> Vec<u8> {
    let mut bin: Vec<u8> = Vec::new();
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in vertices {
        for c in p {
            bin.extend(c.to_le_bytes());
        }
        for k in 0..3 {
            if p[k].is_finite() {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
    }
    let idx_offset = bin.len();
    for t in triangles {
        for k in t {
            bin.extend(k.to_le_bytes());
        }
    }
    let col_offset = bin.len();
    let mut views = vec![
        format!(r#"{{"buffer":0,"byteOffset":0,"byteLength":{idx_offset}}}"#),
        format!(
            r#"{{"buffer":0,"byteOffset":{idx_offset},"byteLength":{}}}"#,
            triangles.len() * 12
        ),
    ];
    let mut accessors = vec![
        format!(
            r#"{{"bufferView":0,"componentType":5126,"count":{},"type":"VEC3","min":{lo:?},"max":{hi:?}}}"#,
            vertices.len()
        ),
        format!(
            r#"{{"bufferView":1,"componentType":5125,"count":{},"type":"SCALAR"}}"#,
            triangles.len() * 3
        ),
    ];
    let mut attributes = String::from(r#""POSITION":0"#);
    if let Some(colours) = colours {
        for c in colours {
            // VEC3 of u8 rows are padded to 4 bytes (glTF's vertex alignment).
            bin.extend([c[0], c[1], c[2], 0]);
        }
        views.push(format!(
            r#"{{"buffer":0,"byteOffset":{col_offset},"byteLength":{},"byteStride":4}}"#,
            colours.len() * 4
        ));
        accessors.push(format!(
            r#"{{"bufferView":2,"componentType":5121,"normalized":true,"count":{},"type":"VEC3"}}"#,
            colours.len()
        ));
        attributes += r#","COLOR_0":2"#;
    }
    let json = format!(
        r#"{{"asset":{{"version":"2.0"}},{extensions_required}"scene":0,"scenes":[{{"nodes":[0]}}],"nodes":[{{"name":"mesh","mesh":0}}],"meshes":[{{"primitives":[{{"attributes":{{{attributes}}},"indices":1}}]}}],"accessors":[{}],"bufferViews":[{}],"buffers":[{{"byteLength":{}}}]}}"#,
        accessors.join(","),
        views.join(","),
        bin.len()
    );
    support::glb_container(json, bin)
}

/// Writes `<dir>/fixt.basis.glb`, `fixt.semantic.glb`, `fixt.semantic.txt`.
fn write_hm3d(dir: &Path, parts: &[Part]) -> [PathBuf; 3] {
    let (v, c, t) = soup(parts);
    let basis = dir.join("fixt.basis.glb");
    // The basis mesh requires KHR_texture_basisu, as HM3D's do.
    std::fs::write(
        &basis,
        glb(&v, None, &t, r#""extensionsRequired":["KHR_texture_basisu"],"extensionsUsed":["KHR_texture_basisu"],"#),
    )
    .expect("basis");
    let semantic = dir.join("fixt.semantic.glb");
    std::fs::write(&semantic, glb(&v, Some(&c), &t, "")).expect("semantic");
    let txt_path = dir.join("fixt.semantic.txt");
    std::fs::write(&txt_path, txt(parts)).expect("txt");
    [basis, semantic, txt_path]
}

fn options() -> Hm3dOptions {
    Hm3dOptions {
        scene_id: "fixt".into(),
        floor_y_m: None,
        unlisted_as_unannotated: false,
    }
}

fn imported() -> cgfm_scene_import::hm3d::Hm3dImport {
    let dir = support::TempDir::new("hm3d-scene");
    let [b, s, t] = write_hm3d(&dir, &fixture());
    read_hm3d(&b, &s, &t, &options()).expect("import")
}

#[test]
fn imports_instances_categories_boxes_rooms_and_one_storey() {
    let import = imported();
    let scene = &import.scene;
    assert!(
        (import.floor_y_m - FLOOR_Y).abs() < 1e-5,
        "{}",
        import.floor_y_m
    );
    assert!((floor_y_m(scene).expect("recorded") - FLOOR_Y).abs() < 1e-5);
    assert!(import.extent_warning.is_none());
    // The storey above starts at 2.9 m: its slab top and its sofa are left out.
    let top = import.top_y_m.expect("a storey above");
    assert!((top - (2.9 + FLOOR_Y)).abs() < 1e-4, "{top}");
    assert_eq!(import.instances_elsewhere, 1, "the sofa");
    let ids: Vec<&str> = scene.objects.iter().map(|o| o.id.as_str()).collect();
    assert_eq!(ids, ["bed_4", "chair_5"], "structure is no object");
    let bed = &scene.objects[0];
    assert_eq!(bed.category, "bed");
    let expect = |got: [f64; 3], want: [f64; 3]| {
        for k in 0..3 {
            assert!((got[k] - want[k]).abs() < 1e-5, "{got:?} vs {want:?}");
        }
    };
    expect(bed.shape.centre_m, [2.0, 1.75, 0.3]);
    expect(bed.shape.half_extents_m, [1.0, 0.75, 0.3]);
    expect(scene.objects[1].shape.centre_m, [4.75, 1.25, 0.45]);
    assert_eq!(bed.mesh.as_ref().map(|m| m.triangle_count()), Some(12));
    // Rooms: regions 0 and 1 (from their floors and objects), then the whole storey.
    let rooms: Vec<(&str, &str)> = scene
        .rooms
        .iter()
        .map(|r| (r.name.as_str(), r.kind.as_str()))
        .collect();
    assert_eq!(
        rooms,
        [
            ("region_0", "unknown"),
            ("region_1", "bedroom"),
            ("building", "unknown")
        ]
    );
    assert_eq!(bed.room, "region_1");
    let structure: usize = scene
        .structure_meshes
        .iter()
        .map(|s| s.mesh.triangle_count())
        .sum();
    // floor 12 + walls 48 + ceiling 12 + unannotated 12 + what of the upper slab lies
    // below the cut at 2.85 m (its underside, 2, and one triangle of each side, 4).
    assert_eq!(structure, 12 + 48 + 12 + 12 + 6, "{structure}");
    assert!(
        (scene.wall_height_m - 2.85).abs() < 1e-4,
        "{}",
        scene.wall_height_m
    );
    // The written scene reads back.
    let back = cgfm_sim::scene::Scene::from_json(&serde_json::to_string(scene).expect("json"))
        .expect("valid");
    assert_eq!(&back, scene);
}

#[test]
fn renders_depth_and_labels_at_the_analytic_distance() {
    let scene = imported().scene;
    let camera = CameraConfig {
        width: 33,
        height: 33,
        height_m: 0.4,
        ..CameraConfig::default()
    };
    let renderer = Renderer::new(&scene, camera);
    let mut image = RgbdImage::new(33, 33);
    let mut labels = LabelImage::new(33, 33);
    let centre = 16 * 33 + 16;
    // From (4.0, 1.75) facing −x: the bed's +x face at x = 3 is 1 m away.
    renderer.render(4.0, 1.75, std::f64::consts::PI, &mut image, &mut labels);
    let depth = f64::from(image.depth_m[centre]);
    assert!((depth - 1.0).abs() < 1e-3, "depth {depth}");
    assert_eq!(labels.labels[centre], 1, "the bed (object 0)");
    // Facing +y: the wall's inner face at y = 3.9 is 2.15 m away.
    renderer.render(
        4.0,
        1.75,
        std::f64::consts::FRAC_PI_2,
        &mut image,
        &mut labels,
    );
    let depth = f64::from(image.depth_m[centre]);
    assert!((depth - 2.15).abs() < 1e-3, "depth {depth}");
    assert_eq!(labels.labels[centre], LABEL_STRUCTURE);
}

#[test]
fn semantic_txt_lines_follow_habitat_sims_parser() {
    let text = "HM3D Semantic Annotations\n1,5f517d,\"wall\",0\n2,0xA500B5,\"Kitchen  Cabinet, Lower\",3\n\n3,000001,\"plant\",-1\n";
    let a = parse_semantic_txt("x.txt", text).expect("parses");
    assert_eq!(a.len(), 3);
    assert_eq!(a[0].rgb, [0x5f, 0x51, 0x7d]);
    assert_eq!(a[1].category, "Kitchen  Cabinet, Lower");
    assert_eq!(a[1].region, 3);
    assert_eq!(a[1].object_id(), "Kitchen  Cabinet, Lower_2");
    assert_eq!(a[2].region, -1);
}

fn refused(dir: &Path, parts: &[Part], edit: &dyn Fn(&[PathBuf; 3])) -> String {
    let files = write_hm3d(dir, parts);
    edit(&files);
    let [b, s, t] = &files;
    read_hm3d(b, s, t, &options())
        .expect_err("bad input")
        .to_string()
}

#[test]
fn bad_hm3d_files_are_refused_naming_file_and_element() {
    let dir = support::TempDir::new("hm3d-bad");
    // A truncated semantic GLB.
    let err = refused(&dir, &fixture(), &|[_, s, _]| {
        let bytes = std::fs::read(s).expect("read");
        std::fs::write(s, &bytes[..bytes.len() / 2]).expect("write");
    });
    assert!(
        err.contains("fixt.semantic.glb") && err.contains("not a readable"),
        "{err}"
    );
    // A NaN vertex.
    let err = refused(&dir, &fixture(), &|[_, s, _]| {
        let (mut v, c, t) = soup(&fixture());
        v[9][1] = f32::NAN;
        std::fs::write(s, glb(&v, Some(&c), &t, "")).expect("write");
    });
    assert!(
        err.contains("fixt.semantic.glb")
            && err.contains("vertex 9 is not finite")
            && err.contains("node 0 primitive 0"),
        "{err}"
    );
    // No triangles: a document whose scene has no mesh node.
    let err = refused(&dir, &fixture(), &|[b, _, _]| {
        let (v, _, t) = soup(&fixture());
        let mut bytes = glb(&v, None, &t, "");
        // Same length, so the GLB's chunk lengths stay right.
        let (from, to) = (br#""nodes":[0]"#, br#""nodes":[ ]"#);
        let at = bytes
            .windows(from.len())
            .position(|w| w == from)
            .expect("scene nodes");
        bytes[at..at + to.len()].copy_from_slice(to);
        std::fs::write(b, &bytes).expect("write");
    });
    assert!(
        err.contains("fixt.basis.glb") && err.contains("0 triangles"),
        "{err}"
    );
    // A colour the txt does not list (the chair's line removed).
    let err = refused(&dir, &fixture(), &|[_, _, t]| {
        let text = std::fs::read_to_string(t).expect("read");
        let text: String = text
            .lines()
            .filter(|l| !l.contains("chair"))
            .map(|l| format!("{l}\n"))
            .collect();
        std::fs::write(t, text).expect("write");
    });
    assert!(
        err.contains("fixt.semantic.glb")
            && err.contains("#1428C8")
            && err.contains("does not list"),
        "{err}"
    );
    // ... unless they are to be taken as unannotated structure.
    let files = write_hm3d(&dir, &fixture());
    let text = std::fs::read_to_string(&files[2]).expect("read");
    let text: String = text
        .lines()
        .filter(|l| !l.contains("chair"))
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(&files[2], text).expect("write");
    let tolerant = Hm3dOptions {
        unlisted_as_unannotated: true,
        ..options()
    };
    let import = read_hm3d(&files[0], &files[1], &files[2], &tolerant).expect("tolerated");
    assert_eq!(import.unlisted_triangles, 12, "the chair's");
    assert!(import.scene.object("chair_5").is_none());
    // Malformed txt lines name the line.
    for (line, what) in [
        ("9,XYZ123,\"lamp\",0", "colour 'XYZ123'"),
        ("9,112233,lamp,0", "expected ID,HEX"),
        ("9,112233,\"\",0", "empty category"),
        ("9,112233,\"lamp\",x", "region 'x'"),
        ("4,112233,\"lamp\",0", "id 4 is already used"),
    ] {
        let err = refused(&dir, &fixture(), &|[_, _, t]| {
            let text = std::fs::read_to_string(t).expect("read");
            std::fs::write(t, format!("{text}{line}\n")).expect("write");
        });
        assert!(
            err.contains("fixt.semantic.txt") && err.contains("line 9:") && err.contains(what),
            "{line}: {err}"
        );
    }
    let err = refused(&dir, &fixture(), &|[_, _, t]| {
        std::fs::write(t, "1,112233,\"floor\",0\n").expect("write");
    });
    assert!(
        err.contains("line 1") && err.contains("HM3D Semantic Annotations"),
        "{err}"
    );
    // A semantic mesh without vertex colours.
    let err = refused(&dir, &fixture(), &|[_, s, _]| {
        let (v, _, t) = soup(&fixture());
        std::fs::write(s, glb(&v, None, &t, "")).expect("write");
    });
    assert!(err.contains("COLOR_0"), "{err}");
}

// ---- GOAT-Bench ----

/// Habitat quaternion `[x, y, z, w]` of a yaw `theta` about +y.
fn yaw_q(theta: f64) -> [f64; 4] {
    [0.0, (theta / 2.0).sin(), 0.0, (theta / 2.0).cos()]
}

/// A GOAT-Bench content file for the fixture, in the dataset's schema (as the
/// val_unseen files have it). cgfm (x, y) is habitat (x, ·, −y); facing −x in cgfm is
/// a habitat yaw of +90°.
fn goat_json(start_rotation: [f64; 4], chair_id: &str) -> String {
    let face_minus_x = yaw_q(std::f64::consts::FRAC_PI_2);
    // The camera of the image goal: facing −x, pitched 20° down (yaw, then pitch about
    // the camera's x axis).
    let (s, c) = (
        std::f64::consts::FRAC_PI_4.sin(),
        std::f64::consts::FRAC_PI_4.cos(),
    );
    let (p, cp) = ((-10f64).to_radians().sin(), (-10f64).to_radians().cos());
    let pitched = [c * p, cp * s, -s * p, c * cp];
    let fy = |y: f64| y + FLOOR_Y;
    format!(
        r#"{{
  "episodes": [
    {{"episode_id": 0, "scene_id": "hm3d/val//00999-fixt/fixt.basis.glb",
      "scene_dataset_config": "./data/scene_datasets/hm3d/hm3d_annotated_basis.scene_dataset_config.json",
      "start_position": [4.0, {start_y}, -3.0], "start_rotation": {start_rotation:?},
      "tasks": [["bed", "object", null], ["chair", "description", "{chair_id}"], ["bed", "image", "bed_4", 0]]}},
    {{"episode_id": 1, "scene_id": "hm3d/val//00999-fixt/fixt.basis.glb",
      "scene_dataset_config": "./data/scene_datasets/hm3d/hm3d_annotated_basis.scene_dataset_config.json",
      "start_position": [1.5, {upstairs}, -1.5], "start_rotation": [0, 0, 0, 1],
      "tasks": [["bed", "object", null]]}}
  ],
  "goals": {{
    "fixt.basis.glb_bed": [
      {{"object_category": "bed", "object_id": "bed_4", "position": [2.0, {bed_y}, -1.75],
        "view_points": [
          {{"agent_state": {{"position": [3.5, {floor}, -1.75], "rotation": {face_minus_x:?}}}, "iou": 0.61}},
          {{"agent_state": {{"position": [1.5, {upstairs}, -1.5], "rotation": [0.0, 0.0, 0.0, 1.0]}}, "iou": 0.2}}
        ],
        "children_object_categories": [],
        "lang_desc": "bed, which is a red bed in the middle of the room.",
        "image_goals": [
          {{"position": [3.5, {camera_y}, -1.75], "rotation": {pitched:?}, "frame_coverage": 0.35,
            "object_coverage": 0.88, "hfov": 79, "image_dimensions": [240, 320]}}
        ]}}
    ],
    "fixt.basis.glb_chair": [
      {{"object_category": "chair", "object_id": "chair_5", "position": [4.75, {chair_y}, -1.25],
        "view_points": [
          {{"agent_state": {{"position": [4.0, {floor}, -1.25], "rotation": {face_plus_x:?}}}, "iou": 0.5}}
        ],
        "children_object_categories": [],
        "lang_desc": "chair, which is blue, next to the bed."}}
    ]
  }}
}}"#,
        start_y = fy(0.0),
        upstairs = fy(2.9),
        bed_y = fy(0.3),
        floor = fy(0.0),
        camera_y = fy(1.2),
        chair_y = fy(0.45),
        face_plus_x = yaw_q(-std::f64::consts::FRAC_PI_2),
    )
}

fn scenes() -> BTreeMap<String, cgfm_sim::scene::Scene> {
    BTreeMap::from([("fixt".to_owned(), imported().scene)])
}

fn gzip(text: &str) -> Vec<u8> {
    let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    enc.write_all(text.as_bytes()).expect("gzip");
    enc.finish().expect("gzip")
}

#[test]
fn habitat_rotations_map_to_cgfm_yaw() {
    // Habitat's agent faces −z; yaw 0 is cgfm +y (π/2), yaw +90° about +y is −x (π).
    let pi = std::f64::consts::PI;
    let close = |a: f64, b: f64| ((a - b + pi).rem_euclid(2.0 * pi) - pi).abs() < 1e-9;
    for theta in [-3.0, -1.0, 0.0, 0.5, std::f64::consts::FRAC_PI_2, 3.1] {
        let yaw = habitat_yaw(yaw_q(theta)).expect("pure yaw");
        assert!(close(yaw, theta + pi / 2.0), "{theta}: {yaw}");
        assert!(close(habitat_heading(yaw_q(theta)).expect("heading"), yaw));
    }
    assert!(
        habitat_yaw([0.3, 0.0, 0.0, 0.954]).is_none(),
        "pitch is not a yaw"
    );
    assert!(
        habitat_heading([
            std::f64::consts::FRAC_1_SQRT_2,
            0.0,
            0.0,
            std::f64::consts::FRAC_1_SQRT_2
        ])
        .is_none(),
        "looking straight up"
    );
}

#[test]
fn goat_episodes_import_plain_and_gzipped_and_run() {
    let scenes = scenes();
    let text = goat_json(yaw_q(std::f64::consts::FRAC_PI_2), "chair_5");
    let plain = parse_goat("fixt.json", text.as_bytes()).expect("json");
    // Through a file, as the dataset ships it.
    let dir = support::TempDir::new("hm3d-goat");
    let path = dir.join("fixt.json.gz");
    std::fs::write(&path, gzip(&text)).expect("write");
    let gz = parse_goat("fixt.json.gz", &std::fs::read(&path).expect("read")).expect("gzip");
    let a = import_goat("fixt.json", &plain, &scenes, GoatOptions::default()).expect("import");
    let b = import_goat("fixt.json.gz", &gz, &scenes, GoatOptions::default()).expect("import");
    assert_eq!(a, b);
    assert_eq!(a.episodes.len(), 1);
    assert_eq!(
        a.skipped.len(),
        1,
        "episode 1 starts upstairs: {:?}",
        a.skipped
    );
    let e = &a.episodes[0];
    assert_eq!(e.episode_id, "fixt_0");
    assert_eq!(e.scene_id, "fixt");
    assert!((e.start_position[0] - 4.0).abs() < 1e-9 && (e.start_position[1] - 3.0).abs() < 1e-9);
    assert!(e.start_position[2].abs() < 1e-9);
    let yaw = e.start_state().yaw_rad();
    assert!(
        (yaw.abs() - std::f64::consts::PI).abs() < 1e-6,
        "faces −x: {yaw}"
    );
    let kinds: Vec<Modality> = e.tasks.iter().map(|t| t.modality()).collect();
    assert_eq!(
        kinds,
        [Modality::Object, Modality::Description, Modality::Image]
    );
    assert_eq!(e.tasks[1].object_id(), "chair_5");
    assert_eq!(e.tasks[2].image_index(), Some(0));
    let bed = &e.goals[0][0];
    assert_eq!(bed.object_id, "bed_4");
    assert_eq!(bed.room, "region_1");
    assert_eq!(
        bed.view_points.len(),
        1,
        "the upstairs viewpoint is dropped"
    );
    let vp = bed.view_points[0].agent_state;
    assert!((vp.position[0] - 3.5).abs() < 1e-9 && (vp.position[1] - 1.75).abs() < 1e-9);
    assert!((vp.yaw_rad().abs() - std::f64::consts::PI).abs() < 1e-4);
    for k in 0..3 {
        assert!(
            (bed.position[k] - [2.0, 1.75, 0.3][k]).abs() < 1e-6,
            "{:?}",
            bed.position
        );
    }
    let image = &e.goals[2][0].image_goals[0];
    assert_eq!(
        image.image_dimensions,
        [320, 240],
        "habitat is [height, width]"
    );
    assert!((image.camera_height_m - 1.2).abs() < 1e-6);
    let heading = 2.0 * image.rotation[2].atan2(image.rotation[3]);
    assert!(
        (heading.abs() - std::f64::consts::PI).abs() < 1e-6,
        "pitch dropped: {heading}"
    );
    assert_eq!(
        e.goals[1][0].lang_desc.as_deref(),
        Some("chair, which is blue, next to the bed.")
    );
    // The file round-trips through cgfm's format and the oracle solves it.
    let set = EpisodeSet::from_json(&EpisodeSet::new(a.episodes.clone()).to_json()).expect("valid");
    let mut sim = Simulator::new(
        scenes["fixt"].clone(),
        SimConfig {
            camera: CameraConfig {
                width: 1,
                height: 1,
                ..CameraConfig::default()
            },
            ..SimConfig::default()
        },
    )
    .expect("sim");
    let records = run_oracle(&mut sim, set.episodes[0].clone()).expect("oracle");
    assert_eq!(records.len(), 3);
    assert!(
        records
            .iter()
            .all(|r| cgfm_sim::metrics::score_subtask(r).success),
        "{records:?}"
    );
}

#[test]
fn bad_goat_files_are_refused_naming_episode_and_goal() {
    let scenes = scenes();
    let run = |text: &str| {
        let goat = parse_goat("fixt.json", text.as_bytes())?;
        import_goat("fixt.json", &goat, &scenes, GoatOptions::default())
    };
    // A goal object the scene does not have.
    let text = goat_json(yaw_q(1.0), "chair_5").replace("\"chair_5\"", "\"chair_55\"");
    let err = run(&text).expect_err("missing object").to_string();
    assert!(
        err.contains("fixt.json")
            && err.contains("episode 0")
            && err.contains("chair_55")
            && err.contains("no object"),
        "{err}"
    );
    // A start rotation that is not a yaw about habitat's up axis.
    let err = run(&goat_json([0.2, 0.0, 0.0, 0.9798], "chair_5"))
        .expect_err("pitch")
        .to_string();
    assert!(
        err.contains("episode 0") && err.contains("start_rotation"),
        "{err}"
    );
    // A task naming an instance no goal has.
    let err = run(&goat_json(yaw_q(1.0), "chair_9"))
        .expect_err("no goal")
        .to_string();
    assert!(
        err.contains("episode 0: task 1") && err.contains("chair_9"),
        "{err}"
    );
    // Not JSON, a truncated gzip.
    assert!(parse_goat("fixt.json", b"{ nope").is_err());
    let gz = gzip(&goat_json(yaw_q(1.0), "chair_5"));
    let err = parse_goat("fixt.json.gz", &gz[..gz.len() / 2])
        .expect_err("truncated")
        .to_string();
    assert!(
        err.contains("fixt.json.gz") && err.contains("gzip"),
        "{err}"
    );
}

/// About 1M triangles: 2000 instances of 42 cuboids each plus a floor. Run with
/// `cargo test -p cgfm-scene-import --test hm3d_goat -- --ignored --nocapture`.
#[test]
#[ignore]
fn a_million_triangles_import_in_seconds() {
    let mut parts = vec![Part {
        id: 1,
        rgb: [1, 1, 1],
        category: "floor",
        region: 0,
        boxes: vec![([0.0, 0.0, -0.1], [100.0, 100.0, 0.0])],
    }];
    let categories = ["chair", "table", "lamp", "plant", "picture"];
    for i in 0..2000u32 {
        let (gx, gy) = (f64::from(i % 45) * 2.2, f64::from(i / 45) * 2.2);
        let boxes = (0..42)
            .map(|k| {
                let (x, y) = (gx + f64::from(k % 7) * 0.25, gy + f64::from(k / 7) * 0.3);
                ([x, y, 0.0], [x + 0.2, y + 0.2, 0.5])
            })
            .collect();
        parts.push(Part {
            id: i + 2,
            rgb: [(i >> 8) as u8 + 10, (i & 0xff) as u8, 77],
            category: categories[i as usize % categories.len()],
            region: (i % 10) as i32,
            boxes,
        });
    }
    let dir = support::TempDir::new("hm3d-large");
    let [b, s, t] = write_hm3d(&dir, &parts);
    let started = std::time::Instant::now();
    let import = read_hm3d(&b, &s, &t, &options()).expect("import");
    let read = started.elapsed();
    let json = serde_json::to_string(&import.scene).expect("json");
    let total = started.elapsed();
    let triangles: usize = import.scene.meshes().map(|m| m.triangle_count()).sum();
    println!(
        "{triangles} triangles, {} objects: read + build {:.2} s, + JSON ({} MB) {:.2} s",
        import.scene.objects.len(),
        read.as_secs_f64(),
        json.len() / 1_000_000,
        total.as_secs_f64()
    );
    assert!(triangles >= 1_000_000);
    assert_eq!(import.scene.objects.len(), 2000);
}
