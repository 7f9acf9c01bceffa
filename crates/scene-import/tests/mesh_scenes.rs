//! Mesh scenes end to end: a room with a table on legs and a chair, written by the test
//! as OBJ (+MTL) and as GLB, imported, rendered, driven through; bad files refused.

#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

mod support;

use std::path::{Path, PathBuf};

use cgfm_scene_import::{CategoryMap, model_scene, read_model, resolve_mesh_files};
use cgfm_sim::body::{Action, AgentBody, AgentPose, BodyConfig};
use cgfm_sim::navgrid::NavGrid;
use cgfm_sim::render::{
    CameraConfig, LABEL_NONE, LABEL_STRUCTURE, LabelImage, Renderer, RgbdImage,
};
use cgfm_sim::scene::Scene;

type Cuboid = ([f64; 3], [f64; 3]);

/// The room in the simulator's frame (z up): element name, colour, parts.
fn room_elements() -> Vec<(&'static str, [f32; 3], Vec<Cuboid>)> {
    let legs = |x0: f64, x1: f64, y0: f64, y1: f64, s: f64, h: f64| {
        [(x0, y0), (x1 - s, y0), (x0, y1 - s), (x1 - s, y1 - s)]
            .map(|(x, y)| ([x, y, 0.0], [x + s, y + s, h]))
            .to_vec()
    };
    let mut table = vec![([1.5, 1.2, 0.71], [2.5, 1.8, 0.75])];
    table.extend(legs(1.5, 2.5, 1.2, 1.8, 0.05, 0.71));
    let mut chair = vec![
        ([2.8, 1.3, 0.42], [3.2, 1.7, 0.46]),
        ([3.15, 1.3, 0.46], [3.2, 1.7, 0.95]),
    ];
    chair.extend(legs(2.8, 3.2, 1.3, 1.7, 0.04, 0.42));
    vec![
        (
            "floor",
            [0.5, 0.5, 0.5],
            vec![([0.0, 0.0, 0.0], [4.0, 3.0, 0.0])],
        ),
        (
            "walls",
            [0.9, 0.9, 0.9],
            vec![
                ([0.0, 0.0, 0.0], [0.1, 3.0, 2.5]),
                ([3.9, 0.0, 0.0], [4.0, 3.0, 2.5]),
                ([0.0, 0.0, 0.0], [4.0, 0.1, 2.5]),
                ([0.0, 2.9, 0.0], [4.0, 3.0, 2.5]),
            ],
        ),
        ("table", [0.55, 0.35, 0.2], table),
        ("chair", [0.2, 0.3, 0.7], chair),
    ]
}

/// Vertices (y up, as files store them: (x, y, z)_z-up → (x, z, −y)) and triangles.
fn cuboid_mesh(c: &Cuboid, offset: [f64; 3]) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
    let (a, b) = c;
    let mut v = Vec::new();
    for i in 0..8 {
        let p = [
            if i & 1 == 0 { a[0] } else { b[0] },
            if i & 2 == 0 { a[1] } else { b[1] },
            if i & 4 == 0 { a[2] } else { b[2] },
        ];
        let p = [p[0] - offset[0], p[1] - offset[1], p[2] - offset[2]];
        v.push([p[0] as f32, p[2] as f32, -p[1] as f32]);
    }
    let quads = [
        [0, 1, 3, 2],
        [4, 6, 7, 5],
        [0, 4, 5, 1],
        [2, 3, 7, 6],
        [0, 2, 6, 4],
        [1, 5, 7, 3],
    ];
    let t = quads
        .iter()
        .flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]])
        .collect();
    (v, t)
}

fn write_obj(dir: &Path) -> PathBuf {
    let mut obj = String::from("# test room\nmtllib room.mtl\n");
    let mut mtl = String::new();
    let mut base = 1;
    for (name, rgb, parts) in room_elements() {
        mtl += &format!("newmtl {name}_mat\nKd {} {} {}\n", rgb[0], rgb[1], rgb[2]);
        obj += &format!("o {name}\nusemtl {name}_mat\n");
        for part in &parts {
            let (v, t) = cuboid_mesh(part, [0.0; 3]);
            for p in &v {
                obj += &format!("v {} {} {}\n", p[0], p[1], p[2]);
            }
            for tri in &t {
                obj += &format!(
                    "f {} {}/1 {}//1\n",
                    tri[0] + base,
                    tri[1] + base,
                    tri[2] + base
                );
            }
            base += v.len() as u32;
        }
    }
    std::fs::write(dir.join("room.mtl"), mtl).expect("mtl");
    let path = dir.join("room.obj");
    std::fs::write(&path, obj).expect("obj");
    path
}

/// A GLB: one node per element; the chair's vertices are local and its node translates
/// them (exercising node transforms).
fn glb_bytes() -> Vec<u8> {
    let mut bin: Vec<u8> = Vec::new();
    let (mut views, mut accessors, mut meshes, mut nodes, mut materials) =
        (vec![], vec![], vec![], vec![], vec![]);
    for (i, (name, rgb, parts)) in room_elements().into_iter().enumerate() {
        let offset = if name == "chair" {
            [3.0, 1.5, 0.0]
        } else {
            [0.0; 3]
        };
        let (mut v, mut t) = (Vec::new(), Vec::new());
        for part in &parts {
            let (pv, pt) = cuboid_mesh(part, offset);
            let base = v.len() as u32;
            v.extend(pv);
            t.extend(pt.iter().map(|x| x.map(|k| k + base)));
        }
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        for p in &v {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let pos_offset = bin.len();
        for p in &v {
            for c in p {
                bin.extend(c.to_le_bytes());
            }
        }
        let idx_offset = bin.len();
        for tri in &t {
            for k in tri {
                bin.extend(k.to_le_bytes());
            }
        }
        views.push(format!(
            r#"{{"buffer":0,"byteOffset":{pos_offset},"byteLength":{}}}"#,
            v.len() * 12
        ));
        views.push(format!(
            r#"{{"buffer":0,"byteOffset":{idx_offset},"byteLength":{}}}"#,
            t.len() * 12
        ));
        accessors.push(format!(
            r#"{{"bufferView":{},"componentType":5126,"count":{},"type":"VEC3","min":{lo:?},"max":{hi:?}}}"#,
            2 * i,
            v.len()
        ));
        accessors.push(format!(
            r#"{{"bufferView":{},"componentType":5125,"count":{},"type":"SCALAR"}}"#,
            2 * i + 1,
            t.len() * 3
        ));
        materials.push(format!(
            r#"{{"pbrMetallicRoughness":{{"baseColorFactor":[{},{},{},1.0]}}}}"#,
            rgb[0], rgb[1], rgb[2]
        ));
        meshes.push(format!(
            r#"{{"name":"{name}_mesh","primitives":[{{"attributes":{{"POSITION":{}}},"indices":{},"material":{i}}}]}}"#,
            2 * i,
            2 * i + 1
        ));
        // z-up translation (3, 1.5, 0) is y-up (3, 0, -1.5).
        let translation = if name == "chair" {
            r#","translation":[3.0,0.0,-1.5]"#
        } else {
            ""
        };
        nodes.push(format!(r#"{{"name":"{name}","mesh":{i}{translation}}}"#));
    }
    let n = nodes.len();
    let json = format!(
        r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":{:?}}}],"nodes":[{}],"meshes":[{}],"materials":[{}],"accessors":[{}],"bufferViews":[{}],"buffers":[{{"byteLength":{}}}]}}"#,
        (0..n).collect::<Vec<_>>(),
        nodes.join(","),
        meshes.join(","),
        materials.join(","),
        accessors.join(","),
        views.join(","),
        bin.len()
    );
    support::glb_container(json, bin)
}

fn map() -> CategoryMap {
    CategoryMap::from_toml(
        "map.toml",
        "structure = [\"floor\", \"walls\"]\n[objects]\ntable = \"dining table\"\nchair = \"chair\"\n",
    )
    .expect("map")
}

fn import(path: &Path) -> Scene {
    let elements = read_model(path, "y").expect("model");
    model_scene(&path.display().to_string(), "room", elements, &map()).expect("scene")
}

fn scenes() -> Vec<Scene> {
    let dir = support::TempDir::new("mesh-import");
    let obj = write_obj(&dir);
    let glb = dir.join("room.glb");
    std::fs::write(&glb, glb_bytes()).expect("glb");
    let scenes = vec![import(&obj), import(&glb)];
    scenes
}

/// Distance from `p` to the surface of the cuboid (negative: inside, by the depth).
fn surface_distance(p: [f64; 3], c: &Cuboid) -> f64 {
    let (a, b) = c;
    let outside: f64 = (0..3)
        .map(|k| (a[k] - p[k]).max(p[k] - b[k]).max(0.0).powi(2))
        .sum::<f64>()
        .sqrt();
    if outside > 0.0 {
        outside
    } else {
        -(0..3)
            .map(|k| (p[k] - a[k]).min(b[k] - p[k]))
            .fold(f64::INFINITY, f64::min)
    }
}

fn parts_of(name: &str) -> Vec<Cuboid> {
    room_elements()
        .into_iter()
        .find(|e| e.0 == name)
        .map(|e| e.2)
        .unwrap_or_default()
}

#[test]
fn obj_and_glb_import_the_same_room() {
    let [obj, glb] = <[Scene; 2]>::try_from(scenes()).expect("two");
    for scene in [&obj, &glb] {
        let ids: Vec<&str> = scene.objects.iter().map(|o| o.id.as_str()).collect();
        assert_eq!(ids, ["table", "chair"], "{}", scene.source);
        assert_eq!(scene.objects[0].category, "dining table");
        assert_eq!(scene.structure_meshes.len(), 2);
        // 5 cuboids of 12 triangles per piece of furniture.
        assert_eq!(
            scene.objects[0].mesh.as_ref().map(|m| m.triangle_count()),
            Some(60)
        );
        let table = &scene.objects[0].shape;
        assert!((table.centre_m[0] - 2.0).abs() < 1e-6 && (table.z_max_m() - 0.75).abs() < 1e-6);
        let chair = &scene.objects[1].shape;
        assert!(
            (chair.centre_m[0] - 3.0).abs() < 1e-6,
            "{:?}",
            chair.centre_m
        );
        assert!(
            (chair.centre_m[1] - 1.5).abs() < 1e-6,
            "{:?}",
            chair.centre_m
        );
        // MTL Kd / baseColorFactor reached the palette: the table is brown-ish, not grey.
        assert_ne!(scene.objects[0].attributes.colour, "grey");
        assert_ne!(
            scene.objects[1].attributes.colour,
            scene.objects[0].attributes.colour
        );
    }
}

#[test]
fn rendered_depth_lies_on_the_geometry_and_sees_under_the_table() {
    for scene in scenes() {
        // A camera at 0.9 m: from 1.31 m the 63° vertical field of view cannot reach
        // under a 0.71 m table top.
        let camera = CameraConfig {
            height_m: 0.9,
            ..CameraConfig::default()
        };
        let renderer = Renderer::new(&scene, camera);
        let (mut image, mut labels) = (RgbdImage::new(1, 1), LabelImage::new(1, 1));
        // Standing 0.9 m in front of the table, looking along +x at it and the chair.
        renderer.render(0.6, 1.5, 0.0, &mut image, &mut labels);
        let k = camera.intrinsics();
        let (w, h) = (camera.width as usize, camera.height as usize);
        let table = parts_of("table");
        let chair = parts_of("chair");
        let shell: Vec<Cuboid> = parts_of("walls")
            .into_iter()
            .chain(parts_of("floor"))
            .collect();
        let near = |p: [f64; 3], parts: &[Cuboid]| {
            parts.iter().any(|c| surface_distance(p, c).abs() < 2e-3)
        };
        let mut seen = [0usize; 3];
        let mut floor_under_table = 0;
        for v in 0..h {
            for u in 0..w {
                let i = v * w + u;
                let depth = f64::from(image.depth_m[i]);
                assert!(depth > 0.0, "{}: pixel {u},{v} has no return", scene.source);
                // Camera frame x right, y down, z forward; world: forward +x, right −y.
                let a = (u as f64 + 0.5 - k.cx) / k.fx;
                let b = (v as f64 + 0.5 - k.cy) / k.fy;
                let p = [0.6 + depth, 1.5 - a * depth, camera.height_m - b * depth];
                match labels.labels[i] {
                    1 => {
                        seen[0] += 1;
                        assert!(
                            near(p, &table),
                            "{}: table pixel {u},{v} at {p:?}",
                            scene.source
                        );
                    }
                    2 => {
                        seen[1] += 1;
                        assert!(
                            near(p, &chair),
                            "{}: chair pixel {u},{v} at {p:?}",
                            scene.source
                        );
                    }
                    LABEL_STRUCTURE => {
                        seen[2] += 1;
                        assert!(
                            near(p, &shell),
                            "{}: wall pixel {u},{v} at {p:?}",
                            scene.source
                        );
                    }
                    LABEL_NONE => {
                        // The analytic floor (it wins the tie with the mesh floor) or ceiling.
                        assert!(
                            p[2].abs() < 2e-3 || (p[2] - 2.5).abs() < 2e-3,
                            "{}: pixel {u},{v} at {p:?}",
                            scene.source
                        );
                        if p[2].abs() < 2e-3
                            && (1.56..2.44).contains(&p[0])
                            && (1.26..1.74).contains(&p[1])
                        {
                            floor_under_table += 1;
                        }
                    }
                    other => panic!("unexpected label {other}"),
                }
            }
        }
        assert!(seen.iter().all(|&n| n > 200), "{}: {seen:?}", scene.source);
        assert!(
            floor_under_table > 100,
            "{}: {floor_under_table}",
            scene.source
        );
    }
}

#[test]
fn the_body_drives_under_only_what_it_fits_under() {
    for scene in scenes() {
        let drive = |config: BodyConfig| {
            let body = AgentBody::new(&scene, config);
            let mut pose = AgentPose {
                x_m: 0.6,
                y_m: 1.5,
                yaw_rad: 0.0,
            };
            for _ in 0..16 {
                pose = body.step(pose, Action::MoveForward).pose;
            }
            pose.x_m
        };
        // 1.5 m tall: the table top (0.71–0.75 m) stops it at the top's edge.
        let x = drive(BodyConfig::default());
        assert!((x - (1.5 - 0.17)).abs() < 0.02, "{}: {x}", scene.source);
        // 0.6 m tall: under the top between the legs, stopped by the chair seat at 0.42 m.
        let x = drive(BodyConfig {
            body_height_m: 0.6,
            ..BodyConfig::default()
        });
        assert!((x - (2.8 - 0.17)).abs() < 0.02, "{}: {x}", scene.source);
    }
}

#[test]
fn grid_body_and_camera_agree() {
    for scene in scenes() {
        let config = BodyConfig::default();
        let body = AgentBody::new(&scene, config);
        let nav = NavGrid::build(&scene, &config).expect("grid");
        let caster = Renderer::new(&scene, CameraConfig::default());
        let caster = caster.raycaster();
        let r = config.radius_m;
        let (mut free, mut blocked) = (0, 0);
        for ix in 1..80 {
            for iy in 1..60 {
                let p = [f64::from(ix) * 0.05 + 0.012, f64::from(iy) * 0.05 + 0.013];
                let fits = body.fits(p);
                if let Some(cell) = nav.cell_of(p) {
                    let c = nav.cell_centre(cell);
                    assert_eq!(
                        nav.is_navigable(c),
                        body.fits(c),
                        "{}: cell at {c:?}",
                        scene.source
                    );
                }
                // What the camera's ray caster finds within the body's band.
                let mut nearest = f64::INFINITY;
                for z in [0.1, 0.3, 0.44, 0.6, 0.73, 1.0, 1.45] {
                    for k in 0..72 {
                        let th = f64::from(k) * 5f64.to_radians();
                        let d = [th.cos(), th.sin(), 0.0];
                        if let Some(hit) = caster.cast([p[0], p[1], z], d, 1.0) {
                            nearest = nearest.min(hit.t);
                        }
                    }
                }
                let overhead = caster
                    .cast(
                        [p[0], p[1], config.max_step_height_m + 0.01],
                        [0.0, 0.0, 1.0],
                        1.5,
                    )
                    .is_some_and(|h| h.t < config.body_height_m - config.max_step_height_m - 0.01);
                if nearest < r - 0.005 {
                    assert!(!fits, "{}: camera sees {nearest} m at {p:?}", scene.source);
                }
                if !fits {
                    blocked += 1;
                    assert!(
                        nearest < r + 0.005 || overhead,
                        "{}: blocked at {p:?} with nothing within reach ({nearest})",
                        scene.source
                    );
                } else {
                    free += 1;
                }
            }
        }
        assert!(free > 500 && blocked > 500, "{free} {blocked}");
    }
}

#[test]
fn a_scene_references_a_model_file_by_path_pose_and_scale() {
    let dir = support::TempDir::new("mesh-resolve");
    write_obj(&dir);
    let mut scene = scenes().remove(0);
    // The chair again, as the whole OBJ file at half scale in a 2.1 m box at (2, 1.5).
    let mut copy = scene.objects[1].clone();
    copy.id = "room_model".into();
    copy.shape.centre_m = [2.0, 1.5, 0.625];
    copy.shape.half_extents_m = [1.01, 0.76, 0.626];
    copy.mesh = Some(
        serde_json::from_str(
            r#"{"source": {"file": {"path": "room.obj"}}, "pose": {"translation_m": [1.0, 0.75, 0.0], "scale": [0.5, 0.5, 0.5]}}"#,
        )
        .expect("mesh json"),
    );
    scene.objects.push(copy.clone());
    let text = scene.to_json();
    let mut back = Scene::from_json(&text).expect("file refs validate");
    assert_eq!(back.unresolved_mesh_files(), ["room.obj"]);
    resolve_mesh_files(&mut back, &dir).expect("resolve");
    assert!(back.unresolved_mesh_files().is_empty());
    assert_eq!(
        back.objects[2].mesh.as_ref().map(|m| m.triangle_count()),
        Some(12 + 48 + 60 + 72)
    );
    // A box too small for the scaled model is refused, naming the object.
    let mut small = scene.clone();
    if let Some(o) = small.objects.last_mut() {
        o.shape.half_extents_m = [0.3, 0.3, 0.3];
    }
    let err = resolve_mesh_files(&mut small, &dir).expect_err("outside its box");
    assert!(err.to_string().contains("room_model"), "{err}");
    let mut missing = scene;
    if let Some(m) = missing.objects.last_mut().and_then(|o| o.mesh.as_mut()) {
        m.source = serde_json::from_str(r#"{"file": {"path": "nope.glb"}}"#).expect("json");
    }
    let err = resolve_mesh_files(&mut missing, &dir).expect_err("missing");
    assert!(err.to_string().contains("nope.glb"), "{err}");
}

#[test]
fn bad_files_are_refused_naming_file_and_element() {
    let dir = support::TempDir::new("mesh-bad");
    let check = |name: &str, bytes: &[u8], expect: &[&str]| {
        let path = dir.join(name);
        std::fs::write(&path, bytes).expect("write");
        let err = read_model(&path, "y")
            .and_then(|e| model_scene(name, "bad", e, &map()))
            .expect_err(name);
        let text = err.to_string();
        assert!(text.contains(name), "{name}: {text}");
        for e in expect {
            assert!(text.contains(e), "{name}: '{e}' missing from: {text}");
        }
    };
    let glb = glb_bytes();
    check("truncated.glb", &glb[..glb.len() - 100], &[]);
    check("header.glb", &glb[..10], &[]);
    check(
        "nan.obj",
        b"v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n",
        &["line 3", "not finite"],
    );
    check(
        "empty.obj",
        b"v 0 0 0\nv 1 0 0\nv 0 1 0\n",
        &["0 triangles"],
    );
    check(
        "index.obj",
        b"v 0 0 0\nv 1 0 0\nf 1 2 7\n",
        &["line 3", "7"],
    );
    check(
        "lamp.obj",
        b"o lamp\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
        &["element 'lamp'", "category"],
    );
    check("model.stl", b"solid", &["unknown mesh format"]);
    // A NaN vertex in a GLB: patch the first position float.
    let mut nan = glb.clone();
    let json_len = u32::from_le_bytes([nan[12], nan[13], nan[14], nan[15]]) as usize;
    let bin_start = 20 + json_len + 8;
    nan[bin_start..bin_start + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    check("nan.glb", &nan, &["node 'floor'", "vertex 0", "not finite"]);
}
