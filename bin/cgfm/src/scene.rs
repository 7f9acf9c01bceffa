//! `cgfm scene`: generate, render, import and draw simulator scenes (docs/simulator.md).

use std::path::{Path, PathBuf};

use anyhow::Context;
use cgfm_scene_import::{CategoryMap, model_scene, read_model, resolve_mesh_files};
use cgfm_sim::ai2thor::import_metadata;
use cgfm_sim::body::BodyConfig;
use cgfm_sim::furniture::FurnitureShapes;
use cgfm_sim::generate::{GeneratorConfig, generate_house};
use cgfm_sim::navgrid::NavGrid;
use cgfm_sim::picture::{Canvas, Marker, PlanView, frame_triple, topdown};
use cgfm_sim::render::{CameraConfig, LabelImage, Renderer, RgbdImage};
use cgfm_sim::scene::Scene;

use crate::episodes::read_episodes;

/// Depth range of the grey ramp in pictures (indoor views rarely reach farther).
const PICTURE_DEPTH_MAX_M: f32 = 6.0;

#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: SceneCommand,
}

#[derive(clap::Subcommand)]
enum SceneCommand {
    /// Generate a procedural house.
    Generate {
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Number of objects to aim for (default: seeded, 60-120).
        #[arg(long)]
        objects: Option<usize>,
        /// box (every object its box) or mesh (furniture with legs, seats, backs; round
        /// lamps, plants and bins).
        #[arg(long, default_value = "box", value_parser = crate::eval::parse_furniture)]
        furniture: FurnitureShapes,
        #[arg(long)]
        out: PathBuf,
    },
    /// Render the view from a pose: RGB, depth and instance images side by side.
    Render {
        scene: PathBuf,
        /// Base pose "X,Y,YAW" (metres, metres, degrees).
        #[arg(long, allow_hyphen_values = true)]
        pose: String,
        #[arg(long)]
        png: PathBuf,
        #[arg(long, default_value_t = 320)]
        width: u32,
        #[arg(long, default_value_t = 240)]
        height: u32,
        #[arg(long, default_value_t = 79.0)]
        hfov_deg: f64,
        #[arg(long, default_value_t = 1.31)]
        camera_height_m: f64,
    },
    /// Convert AI2-THOR's object metadata (procthor wheel) into cgfm scenes, one per room.
    ImportAi2thor {
        file: PathBuf,
        out_dir: PathBuf,
        /// Convert only the first N scenes.
        #[arg(long)]
        limit: Option<usize>,
    },
    /// Convert an OBJ/glTF/GLB model into a one-room scene: the elements named in the
    /// category map become mesh objects or mesh structure (docs/simulator.md).
    ImportMesh {
        file: PathBuf,
        /// TOML: [objects] element = "category", structure = [elements], up_axis, room_kind,
        /// room_margin_m.
        #[arg(long)]
        category_map: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// Scene id (default: the file stem).
        #[arg(long)]
        scene_id: Option<String>,
    },
    /// Convert an HM3D v0.2 scene (basis mesh, semantic mesh, semantic txt) into a scene:
    /// one storey, a mesh object per annotated instance, the building as structure
    /// meshes (docs/simulator.md).
    ImportHm3d {
        /// `<scene>.basis.glb` (read for its extent only; textures are not decoded).
        basis: PathBuf,
        /// `<scene>.semantic.glb` (per-vertex instance colours).
        #[arg(long)]
        semantic: PathBuf,
        /// `<scene>.semantic.txt` (`id,HEX,"category",region` lines).
        #[arg(long)]
        semantic_txt: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// Scene id (default: the basis file name without `.basis.glb`, as GOAT-Bench's
        /// episodes name scenes).
        #[arg(long)]
        scene_id: Option<String>,
        /// The storey's floor height in habitat's frame (y up) [default: the largest
        /// floor level].
        #[arg(long, allow_hyphen_values = true)]
        floor_y_m: Option<f64>,
        /// Import vertex colours the txt does not list as unannotated structure instead
        /// of refusing the file (habitat-sim tolerates them; the count is printed).
        #[arg(long)]
        unlisted_colours_as_structure: bool,
    },
    /// Draw a top-down plan of a scene, optionally with one episode's start, goals and
    /// viewpoints.
    Topdown {
        scene: PathBuf,
        #[arg(long)]
        png: PathBuf,
        /// Episode file whose episode for this scene to overlay.
        #[arg(long)]
        episodes: Option<PathBuf>,
        /// Which episode of that file (index among this scene's episodes).
        #[arg(long, default_value_t = 0)]
        episode: usize,
        #[arg(long, default_value_t = 40.0)]
        px_per_m: f64,
    },
}

pub fn run(args: Args) -> anyhow::Result<()> {
    match args.command {
        SceneCommand::Generate {
            seed,
            objects,
            furniture,
            out,
        } => {
            let mut scene = generate_house(&GeneratorConfig {
                seed,
                target_objects: objects,
                ..Default::default()
            });
            furniture.apply(&mut scene);
            write_text(&out, &scene.to_json())?;
            println!(
                "wrote {}: {} rooms, {} walls, {} doors, {} objects",
                out.display(),
                scene.rooms.len(),
                scene.walls.len(),
                scene.doors.len(),
                scene.objects.len()
            );
            Ok(())
        }
        SceneCommand::Render {
            scene,
            pose,
            png,
            width,
            height,
            hfov_deg,
            camera_height_m,
        } => {
            let scene = read_scene(&scene)?;
            let [x, y, yaw_deg] = parse_pose(&pose)?;
            anyhow::ensure!(
                width > 0 && height > 0 && width <= 4096 && height <= 4096,
                "image size must be 1..=4096"
            );
            anyhow::ensure!(
                hfov_deg > 1.0 && hfov_deg < 179.0,
                "--hfov-deg must be in (1, 179)"
            );
            let camera = CameraConfig {
                width,
                height,
                hfov_rad: hfov_deg.to_radians(),
                height_m: camera_height_m,
                ..CameraConfig::default()
            };
            let renderer = Renderer::new(&scene, camera);
            let mut image = RgbdImage::new(width, height);
            let mut labels = LabelImage::new(width, height);
            renderer.render(x, y, yaw_deg.to_radians(), &mut image, &mut labels);
            write_png(&png, &frame_triple(&image, &labels, PICTURE_DEPTH_MAX_M))?;
            println!(
                "wrote {} (RGB | depth 0-{PICTURE_DEPTH_MAX_M} m, white = near | instances)",
                png.display()
            );
            Ok(())
        }
        SceneCommand::ImportAi2thor {
            file,
            out_dir,
            limit,
        } => import_ai2thor(&file, &out_dir, limit),
        SceneCommand::ImportMesh {
            file,
            category_map,
            out,
            scene_id,
        } => {
            let map_text = std::fs::read_to_string(&category_map)
                .with_context(|| format!("reading {}", category_map.display()))?;
            let map = CategoryMap::from_toml(&category_map.display().to_string(), &map_text)?;
            let elements = read_model(&file, map.up_axis.as_deref().unwrap_or("y"))?;
            let id = scene_id.unwrap_or_else(|| {
                file.file_stem()
                    .map_or_else(|| "mesh".into(), |s| s.to_string_lossy().into_owned())
            });
            let scene = model_scene(&file.display().to_string(), &id, elements, &map)?;
            write_text(&out, &scene.to_json())?;
            let triangles: usize = scene.meshes().map(|m| m.triangle_count()).sum();
            println!(
                "wrote {}: {} mesh objects, {} structure meshes, {triangles} triangles",
                out.display(),
                scene.objects.len(),
                scene.structure_meshes.len()
            );
            Ok(())
        }
        SceneCommand::ImportHm3d {
            basis,
            semantic,
            semantic_txt,
            out,
            scene_id,
            floor_y_m,
            unlisted_colours_as_structure,
        } => {
            let options = cgfm_scene_import::hm3d::Hm3dOptions {
                scene_id: scene_id.unwrap_or_else(|| {
                    cgfm_scene_import::goat::cgfm_scene_id(
                        &basis
                            .file_name()
                            .map_or_else(|| "hm3d".into(), |s| s.to_string_lossy().into_owned()),
                    )
                }),
                floor_y_m,
                unlisted_as_unannotated: unlisted_colours_as_structure,
            };
            import_hm3d(&basis, &semantic, &semantic_txt, &out, &options)
        }
        SceneCommand::Topdown {
            scene,
            png,
            episodes,
            episode,
            px_per_m,
        } => {
            let scene = read_scene(&scene)?;
            anyhow::ensure!(
                px_per_m > 1.0 && px_per_m <= 200.0,
                "--px-per-m must be in (1, 200]"
            );
            let view = PlanView::of(&scene, px_per_m);
            let (w, h) = view.size_px();
            anyhow::ensure!(
                u64::from(w) * u64::from(h) <= 25_000_000,
                "a {w}x{h} px plan is too large; lower --px-per-m"
            );
            let markers = match episodes {
                Some(path) => episode_markers(&scene, &path, episode)?,
                None => Vec::new(),
            };
            let canvas = topdown_with_grid(&scene, &view, &markers);
            write_png(&png, &canvas)?;
            println!("wrote {}", png.display());
            Ok(())
        }
    }
}

fn parse_pose(text: &str) -> anyhow::Result<[f64; 3]> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    anyhow::ensure!(parts.len() == 3, "--pose must be X,Y,YAW_DEG, got '{text}'");
    let mut out = [0.0; 3];
    for (slot, part) in out.iter_mut().zip(&parts) {
        *slot = part
            .parse::<f64>()
            .with_context(|| format!("--pose: '{part}' is not a number"))?;
        anyhow::ensure!(slot.is_finite(), "--pose: '{part}' is not finite");
    }
    Ok(out)
}

/// Reads a scene file and inlines its mesh file references (relative to the file).
pub fn read_scene(path: &Path) -> anyhow::Result<Scene> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading scene {}", path.display()))?;
    let mut scene = Scene::from_json(&text).with_context(|| format!("scene {}", path.display()))?;
    let dir = path.parent().unwrap_or(Path::new("."));
    resolve_mesh_files(&mut scene, dir).with_context(|| format!("scene {}", path.display()))?;
    Ok(scene)
}

/// Every `*.json` scene in `dir`, in file-name order (the `--scenes DIR` of eval and
/// episodes).
pub fn read_scene_dir(dir: &Path) -> anyhow::Result<Vec<Scene>> {
    let mut paths: Vec<std::path::PathBuf> = std::fs::read_dir(dir)
        .with_context(|| {
            format!(
                "--scenes {}: not 'procedural' and not a readable directory",
                dir.display()
            )
        })?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    paths.sort();
    anyhow::ensure!(
        !paths.is_empty(),
        "no *.json scene files in {}",
        dir.display()
    );
    paths.iter().map(|p| read_scene(p)).collect()
}

pub fn write_text(path: &Path, text: &str) -> anyhow::Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

pub fn write_png(path: &Path, canvas: &Canvas) -> anyhow::Result<()> {
    cgfm_picture::write_png(path, canvas)?;
    Ok(())
}

fn topdown_with_grid(scene: &Scene, view: &PlanView, markers: &[Marker]) -> Canvas {
    // Shade what the 0.17 m body cannot reach (ground truth, for people only).
    match NavGrid::build(scene, &BodyConfig::default()) {
        Ok(nav) => {
            let blocked = |p: [f64; 2]| !nav.is_navigable(p);
            topdown(scene, view, Some(&blocked), markers)
        }
        Err(_) => topdown(scene, view, None, markers),
    }
}

/// Distinct colours for the subtasks of an episode.
const SUBTASK_COLOURS: [[u8; 3]; 10] = [
    [230, 25, 75],
    [60, 180, 75],
    [0, 130, 200],
    [245, 130, 48],
    [145, 30, 180],
    [70, 240, 240],
    [240, 50, 230],
    [210, 245, 60],
    [250, 190, 190],
    [0, 128, 128],
];

fn episode_markers(scene: &Scene, path: &Path, index: usize) -> anyhow::Result<Vec<Marker>> {
    let set = read_episodes(path)?;
    let mine: Vec<_> = set
        .episodes
        .iter()
        .filter(|e| e.scene_id == scene.scene_id)
        .collect();
    let episode = mine.get(index).with_context(|| {
        format!(
            "{} has {} episodes for scene '{}', no index {index}",
            path.display(),
            mine.len(),
            scene.scene_id
        )
    })?;
    episode
        .check_scene(scene)
        .with_context(|| format!("episodes {}", path.display()))?;
    let mut markers = Vec::new();
    for (i, (task, goals)) in episode.tasks.iter().zip(&episode.goals).enumerate() {
        let colour = SUBTASK_COLOURS[i % SUBTASK_COLOURS.len()];
        for g in goals {
            for v in &g.view_points {
                markers.push(Marker {
                    position_m: [v.agent_state.position[0], v.agent_state.position[1]],
                    colour,
                    radius_px: 1.5,
                    yaw_rad: None,
                });
            }
        }
        for g in goals {
            markers.push(Marker {
                position_m: [g.position[0], g.position[1]],
                colour,
                radius_px: 5.0,
                yaw_rad: None,
            });
        }
        println!(
            "subtask {i}: {} {} {}",
            task.modality().as_str(),
            task.category(),
            goals
                .first()
                .and_then(|g| g.lang_desc.as_deref())
                .map(|d| format!("\"{d}\""))
                .unwrap_or_default()
        );
    }
    let start = episode.start_state();
    markers.push(Marker {
        position_m: [start.position[0], start.position[1]],
        colour: [255, 255, 255],
        radius_px: 6.0,
        yaw_rad: Some(start.yaw_rad()),
    });
    Ok(markers)
}

fn import_hm3d(
    basis: &Path,
    semantic: &Path,
    txt: &Path,
    out: &Path,
    options: &cgfm_scene_import::hm3d::Hm3dOptions,
) -> anyhow::Result<()> {
    let started = std::time::Instant::now();
    let import = cgfm_scene_import::hm3d::read_hm3d(basis, semantic, txt, options)?;
    let read_s = started.elapsed().as_secs_f64();
    if let Some(warning) = &import.extent_warning {
        eprintln!("warning: {warning}");
    }
    if import.unlisted_triangles > 0 {
        eprintln!(
            "warning: {} triangles have colours the txt does not list: imported as unannotated structure",
            import.unlisted_triangles
        );
    }
    let scene = &import.scene;
    // Compact JSON: a pretty-printed million-triangle mesh is several times larger.
    let text = serde_json::to_string(scene)?;
    write_text(out, &text)?;
    let triangles: usize = scene.meshes().map(|m| m.triangle_count()).sum();
    println!(
        "wrote {}: {} objects, {} structure meshes, {} rooms, {triangles} triangles; floor at habitat y {:.2} m{}; {} instances and {} triangles on other storeys left out; read {read_s:.2} s, total {:.2} s",
        out.display(),
        scene.objects.len(),
        scene.structure_meshes.len(),
        scene.rooms.len(),
        import.floor_y_m,
        import
            .top_y_m
            .map(|y| format!(", next storey at {y:.2} m"))
            .unwrap_or_default(),
        import.instances_elsewhere,
        import.triangles_elsewhere,
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

fn import_ai2thor(file: &Path, out_dir: &Path, limit: Option<usize>) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(file)
        .with_context(|| format!("reading {} (run scripts/fetch-ai2thor.sh)", file.display()))?;
    let scenes =
        import_metadata(&text, limit).with_context(|| format!("importing {}", file.display()))?;
    std::fs::create_dir_all(out_dir).with_context(|| format!("creating {}", out_dir.display()))?;
    let mut objects = 0;
    for scene in &scenes {
        write_text(
            &out_dir.join(format!("{}.json", scene.scene_id)),
            &scene.to_json(),
        )?;
        objects += scene.objects.len();
    }
    println!(
        "wrote {} scenes ({objects} objects) to {}",
        scenes.len(),
        out_dir.display()
    );
    Ok(())
}
