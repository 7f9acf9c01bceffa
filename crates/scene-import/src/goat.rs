//! GOAT-Bench episode files (`<split>/content/<scene>.json.gz`, or plain JSON) into
//! cgfm's episode format (`cgfm episodes import-goat`).
//!
//! The schema, as GOAT-Bench's `GoatDatasetV1.from_json` reads it: `{"episodes": [...],
//! "goals": {"<scene>.basis.glb_<category>": [goal, ...]}}`; an episode has `episode_id`,
//! `scene_id` (a path ending in `<scene>.basis.glb`), `start_position`,
//! `start_rotation` (habitat quaternion `[x, y, z, w]`) and `tasks`: `[category,
//! "object" | "description" | "image", object_id or null, image index (image only)]`. A
//! goal has `object_category`, `object_id` (habitat's instance name `<category>_<id>`),
//! `position`, `view_points` (`agent_state` position/rotation, `iou`),
//! `children_object_categories`, optionally `lang_desc` and `image_goals` (`position`,
//! `rotation`, `hfov`, `image_dimensions` `[height, width]`, `frame_coverage`). A task's
//! goals are resolved as GOAT-Bench does: the goal list whose first goal has the task's
//! category, extended by its children categories' lists; an instance task keeps the goal
//! with its object id; description tasks of more than 55 words are dropped.
//!
//! Frames: habitat is y up with the agent facing −z; cgfm is z up, yaw from +x. A point
//! (x, y, z) maps to (x, −z, y − floor) (floor: the HM3D import's `habitat_floor_y_m`),
//! a habitat yaw θ about +y to the cgfm yaw θ + π/2 (forward (−sin θ, 0, −cos θ) becomes
//! (−sin θ, cos θ)). One storey per scene: viewpoints off the scene's storey are dropped,
//! then goals without viewpoints, then subtasks without goals; episodes starting on
//! another storey are skipped. All of that is reported, never silent.

use std::collections::BTreeMap;
use std::io::Read;

use cgfm_sim::episode::{AgentState, Episode, GoalObject, ImageGoal, Modality, Task, ViewPoint};
use cgfm_sim::scene::Scene;
use serde::Deserialize;

use crate::error::MeshImportError;
use crate::hm3d::floor_y_m;

/// GOAT-Bench drops description subtasks longer than this (`GoatDatasetV1.from_json`).
pub const MAX_DESCRIPTION_WORDS: usize = 55;
/// A point belongs to the scene's storey if it lies this close to its floor height.
pub const STOREY_TOLERANCE_M: f64 = 0.5;
/// Quaternion components about other axes than up that still count as a pure yaw (the
/// files round to 5 decimals).
const YAW_TOLERANCE: f64 = 1e-3;

#[derive(Clone, Debug, Deserialize)]
pub struct GoatFile {
    pub episodes: Vec<GoatEpisode>,
    #[serde(default)]
    pub goals: BTreeMap<String, Vec<GoatGoal>>,
}

#[derive(Clone, Debug, Deserialize)]
pub struct GoatEpisode {
    pub episode_id: serde_json::Value,
    pub scene_id: String,
    pub start_position: [f64; 3],
    pub start_rotation: [f64; 4],
    pub tasks: Vec<Vec<serde_json::Value>>,
}

#[derive(Clone, Debug, Deserialize)]
pub struct GoatGoal {
    pub object_category: String,
    pub object_id: serde_json::Value,
    pub position: [f64; 3],
    pub view_points: Vec<GoatViewPoint>,
    #[serde(default)]
    pub children_object_categories: Vec<String>,
    #[serde(default)]
    pub lang_desc: Option<String>,
    #[serde(default)]
    pub image_goals: Vec<GoatImageGoal>,
}

#[derive(Clone, Debug, Deserialize)]
pub struct GoatViewPoint {
    pub agent_state: GoatAgentState,
}

#[derive(Clone, Debug, Deserialize)]
pub struct GoatAgentState {
    pub position: [f64; 3],
    pub rotation: [f64; 4],
}

#[derive(Clone, Debug, Deserialize)]
pub struct GoatImageGoal {
    pub position: [f64; 3],
    pub rotation: [f64; 4],
    pub hfov: f64,
    /// `[height, width]` (habitat's sensor resolution order).
    pub image_dimensions: [u32; 2],
    #[serde(default)]
    pub frame_coverage: Option<f64>,
}

/// Reads a GOAT-Bench file: gzip (by its magic bytes) or plain JSON.
pub fn parse_goat(file: &str, bytes: &[u8]) -> Result<GoatFile, MeshImportError> {
    let bad = |what: String| MeshImportError::bad(file, what);
    let text = if bytes.starts_with(&[0x1f, 0x8b]) {
        let mut text = String::new();
        flate2::read::GzDecoder::new(bytes)
            .read_to_string(&mut text)
            .map_err(|e| bad(format!("not a readable gzip file: {e}")))?;
        text
    } else {
        String::from_utf8(bytes.to_vec()).map_err(|_| bad("is not UTF-8 JSON".into()))?
    };
    serde_json::from_str(&text).map_err(|e| bad(format!("not a GOAT-Bench episode file: {e}")))
}

/// The file name of a habitat scene path (`hm3d/val//00877-4ok3usBNeis/4ok3usBNeis.basis.glb`).
fn scene_basename(scene_id: &str) -> &str {
    scene_id.rsplit('/').next().unwrap_or(scene_id)
}

/// The cgfm scene id of a GOAT scene path: its file name without `.basis.glb`/`.glb`
/// (what `import-hm3d` uses by default).
pub fn cgfm_scene_id(scene_id: &str) -> String {
    let name = scene_basename(scene_id);
    let name = name.strip_suffix(".glb").unwrap_or(name);
    name.strip_suffix(".basis").unwrap_or(name).to_owned()
}

/// Every cgfm scene id the file's episodes use, sorted.
pub fn goat_scene_ids(goat: &GoatFile) -> Vec<String> {
    let mut ids: Vec<String> = goat
        .episodes
        .iter()
        .map(|e| cgfm_scene_id(&e.scene_id))
        .collect();
    ids.sort();
    ids.dedup();
    ids
}

fn id_text(v: &serde_json::Value) -> Option<String> {
    match v {
        serde_json::Value::String(s) => Some(s.clone()),
        serde_json::Value::Number(n) => Some(n.to_string()),
        _ => None,
    }
}

/// Habitat y-up point to cgfm z-up, the floor at z = 0.
pub fn habitat_point(p: [f64; 3], floor_y: f64) -> [f64; 3] {
    [p[0], -p[2], p[1] - floor_y]
}

/// cgfm yaw of a habitat rotation about +y (`[x, y, z, w]`); `None` if it turns about
/// another axis too.
pub fn habitat_yaw(q: [f64; 4]) -> Option<f64> {
    let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if !q.iter().all(|v| v.is_finite())
        || (norm - 1.0).abs() > 1e-2
        || q[0].abs() > YAW_TOLERANCE * norm
        || q[2].abs() > YAW_TOLERANCE * norm
    {
        return None;
    }
    Some(wrap(2.0 * q[1].atan2(q[3]) + std::f64::consts::FRAC_PI_2))
}

/// cgfm yaw of where a habitat camera (any rotation) looks: its −z axis projected on
/// the floor. `None` if it looks straight up or down (or the quaternion is degenerate).
pub fn habitat_heading(q: [f64; 4]) -> Option<f64> {
    let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if !(norm.is_finite() && norm > 1e-6) {
        return None;
    }
    let [x, y, z, w] = q.map(|v| v / norm);
    // v' = v + 2w (u × v) + 2 u × (u × v), u = (x, y, z), v = (0, 0, −1).
    let v = [0.0, 0.0, -1.0];
    let cross = |a: [f64; 3], b: [f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let u = [x, y, z];
    let uv = cross(u, v);
    let uuv = cross(u, uv);
    let f = [0, 1, 2].map(|k| v[k] + 2.0 * w * uv[k] + 2.0 * uuv[k]);
    let (fx, fy) = (f[0], -f[2]);
    (fx.hypot(fy) > 1e-6).then(|| fy.atan2(fx))
}

fn wrap(a: f64) -> f64 {
    let tau = std::f64::consts::TAU;
    let r = (a + std::f64::consts::PI).rem_euclid(tau) - std::f64::consts::PI;
    if r <= -std::f64::consts::PI {
        r + tau
    } else {
        r
    }
}

/// What the import did besides the episodes it returns.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GoatImport {
    pub episodes: Vec<Episode>,
    /// Episodes not imported, with the reason.
    pub skipped: Vec<String>,
    /// Subtasks dropped (too long a description, or no goal on the scene's storey).
    pub dropped: Vec<String>,
}

#[derive(Clone, Copy, Debug)]
pub struct GoatOptions {
    pub max_steps_per_subtask: u32,
}

impl Default for GoatOptions {
    fn default() -> Self {
        Self {
            max_steps_per_subtask: 500,
        }
    }
}

/// Maps every episode of `goat` onto its scene in `scenes` (keyed by cgfm scene id).
pub fn import_goat(
    file: &str,
    goat: &GoatFile,
    scenes: &BTreeMap<String, Scene>,
    options: GoatOptions,
) -> Result<GoatImport, MeshImportError> {
    let mut out = GoatImport::default();
    for (n, episode) in goat.episodes.iter().enumerate() {
        let id = id_text(&episode.episode_id).unwrap_or_else(|| n.to_string());
        let scene_id = cgfm_scene_id(&episode.scene_id);
        let name = format!("{scene_id}_{id}");
        let bad = |what: String| MeshImportError::bad(file, format!("episode {id}: {what}"));
        let scene = scenes
            .get(&scene_id)
            .ok_or_else(|| bad(format!("no scene '{scene_id}' was given")))?;
        let floor = floor_y_m(scene).unwrap_or(0.0);
        let start_yaw = habitat_yaw(episode.start_rotation).ok_or_else(|| {
            bad(format!(
                "start_rotation {:?} is not a rotation about habitat's up axis (y)",
                episode.start_rotation
            ))
        })?;
        if (episode.start_position[1] - floor).abs() > STOREY_TOLERANCE_M {
            out.skipped.push(format!(
                "{name}: starts at habitat y {:.2} m, not on the scene's storey (y {floor:.2} m)",
                episode.start_position[1]
            ));
            continue;
        }
        let p = habitat_point(episode.start_position, floor);
        let start = AgentState::new(p[0], p[1], start_yaw);
        let mut tasks = Vec::new();
        let mut goals = Vec::new();
        for (i, raw) in episode.tasks.iter().enumerate() {
            let task = parse_task(raw).map_err(|what| bad(format!("task {i}: {what}")))?;
            let list = task_goals(goat, episode, &task)
                .map_err(|what| bad(format!("task {i} ({}): {what}", task.0)))?;
            if task.1 == Modality::Description
                && list
                    .first()
                    .and_then(|g| g.lang_desc.as_deref())
                    .is_some_and(|d| d.split(' ').count() > MAX_DESCRIPTION_WORDS)
            {
                out.dropped.push(format!(
                    "{name} task {i}: description longer than {MAX_DESCRIPTION_WORDS} words (GOAT-Bench drops it too)"
                ));
                continue;
            }
            let mut mapped = Vec::new();
            for g in list {
                let what = format!(
                    "task {i} goal '{}'",
                    id_text(&g.object_id).unwrap_or_default()
                );
                if let Some(goal) =
                    map_goal(g, &task, scene, floor).map_err(|e| bad(format!("{what}: {e}")))?
                {
                    mapped.push(goal);
                }
            }
            if mapped.is_empty() {
                out.dropped.push(format!(
                    "{name} task {i} ({} {}): no goal on the scene's storey",
                    task.1.as_str(),
                    task.0
                ));
                continue;
            }
            tasks.push(task);
            goals.push(mapped);
        }
        if tasks.is_empty() {
            out.skipped
                .push(format!("{name}: no subtask left on the scene's storey"));
            continue;
        }
        let e = Episode {
            episode_id: name,
            scene_id: scene.scene_id.clone(),
            start_position: start.position,
            start_rotation: start.rotation,
            tasks,
            goals,
            max_steps_per_subtask: options.max_steps_per_subtask,
        };
        e.validate()
            .and_then(|()| e.check_scene(scene))
            .map_err(|err| MeshImportError::bad(file, err.to_string()))?;
        out.episodes.push(e);
    }
    Ok(out)
}

/// `[category, modality, object_id|null, image_index?]`.
fn parse_task(raw: &[serde_json::Value]) -> Result<Task, String> {
    let text = |k: usize| raw.get(k).and_then(serde_json::Value::as_str);
    let (Some(category), Some(kind)) = (text(0), text(1)) else {
        return Err(format!(
            "expected [category, type, object_id, image_index], got {raw:?}"
        ));
    };
    let modality = match kind {
        "object" => Modality::Object,
        "description" => Modality::Description,
        "image" => Modality::Image,
        other => return Err(format!("unknown task type '{other}'")),
    };
    let object_id = raw.get(2).and_then(id_text).unwrap_or_default();
    if modality != Modality::Object && object_id.is_empty() {
        return Err(format!("a {kind} task needs an object id"));
    }
    let image_index = match modality {
        Modality::Image => Some(
            raw.get(3)
                .and_then(serde_json::Value::as_u64)
                .ok_or("an image task needs an image index")? as usize,
        ),
        _ => None,
    };
    Ok(Task(category.to_owned(), modality, object_id, image_index))
}

/// The goals of a task, resolved as GOAT-Bench's loader does.
fn task_goals<'a>(
    goat: &'a GoatFile,
    episode: &GoatEpisode,
    task: &Task,
) -> Result<Vec<&'a GoatGoal>, String> {
    let lists: Vec<&Vec<GoatGoal>> = goat
        .goals
        .values()
        .filter(|l| l.first().is_some_and(|g| g.object_category == task.0))
        .collect();
    let [list] = lists.as_slice() else {
        return Err(format!(
            "{} goal lists have object_category '{}' (need exactly one)",
            lists.len(),
            task.0
        ));
    };
    let mut all: Vec<&GoatGoal> = list.iter().collect();
    let base = scene_basename(&episode.scene_id);
    for child in list
        .first()
        .map(|g| g.children_object_categories.as_slice())
        .unwrap_or_default()
    {
        if let Some(more) = goat.goals.get(&format!("{base}_{child}")) {
            all.extend(more);
        }
    }
    if task.1 == Modality::Object {
        return Ok(all);
    }
    let mine: Vec<&GoatGoal> = all
        .into_iter()
        .filter(|g| id_text(&g.object_id).as_deref() == Some(task.2.as_str()))
        .take(1)
        .collect();
    if mine.is_empty() {
        return Err(format!("no goal has object_id '{}'", task.2));
    }
    Ok(mine)
}

/// One goal in cgfm's frame; `None` if none of its viewpoints is on the scene's storey.
fn map_goal(
    g: &GoatGoal,
    task: &Task,
    scene: &Scene,
    floor: f64,
) -> Result<Option<GoalObject>, String> {
    let object_id = id_text(&g.object_id).ok_or("object_id is neither a string nor a number")?;
    let mut view_points = Vec::new();
    for (k, v) in g.view_points.iter().enumerate() {
        let s = &v.agent_state;
        let yaw = habitat_yaw(s.rotation).ok_or_else(|| {
            format!(
                "view point {k}: rotation {:?} is not a rotation about habitat's up axis (y)",
                s.rotation
            )
        })?;
        if (s.position[1] - floor).abs() > STOREY_TOLERANCE_M {
            continue;
        }
        let p = habitat_point(s.position, floor);
        view_points.push(ViewPoint {
            agent_state: AgentState::new(p[0], p[1], yaw),
        });
    }
    if view_points.is_empty() {
        return Ok(None);
    }
    let object = scene.object(&object_id).ok_or_else(|| {
        format!(
            "scene '{}' has no object '{object_id}' (import the scene with import-hm3d from the same HM3D files)",
            scene.scene_id
        )
    })?;
    let mut image_goals = Vec::new();
    for (k, ig) in g.image_goals.iter().enumerate() {
        let yaw = habitat_heading(ig.rotation)
            .ok_or_else(|| format!("image goal {k}: rotation {:?} has no heading", ig.rotation))?;
        let [h, w] = ig.image_dimensions;
        if !(ig.hfov.is_finite() && ig.hfov > 1.0 && ig.hfov < 179.0) || h == 0 || w == 0 {
            return Err(format!(
                "image goal {k}: hfov {} or image_dimensions {:?} out of range",
                ig.hfov, ig.image_dimensions
            ));
        }
        let p = habitat_point(ig.position, floor);
        let state = AgentState::new(p[0], p[1], yaw);
        image_goals.push(ImageGoal {
            position: state.position,
            rotation: state.rotation,
            hfov_deg: ig.hfov,
            image_dimensions: [w, h],
            camera_height_m: p[2].clamp(0.1, (scene.wall_height_m - 0.1).max(0.2)),
            frame_coverage: ig.frame_coverage.unwrap_or(0.0),
        });
    }
    Ok(Some(GoalObject {
        object_id,
        // The task's category: a child category's goal satisfies the parent's task.
        object_category: task.0.clone(),
        room: object.room.clone(),
        position: habitat_point(g.position, floor),
        view_points,
        lang_desc: g.lang_desc.clone(),
        image_goals,
    }))
}
