//! GOAT-style lifelong episodes: a start pose and 5–10 subtasks mixing category
//! ("object"), language ("description") and image goals, each goal instance with its
//! viewpoints (navigable points within 1 m from which it is visible). The JSON follows
//! GOAT-Bench's episode schema (`docs/simulator.md`); generation is deterministic per
//! seed (ChaCha8).

use std::collections::BTreeMap;

use rand::seq::IndexedRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::body::BodyConfig;
use crate::error::EpisodeError;
use crate::navgrid::NavGrid;
use crate::render::{CameraConfig, LabelImage, Raycaster, Renderer, RgbdImage};
use crate::scene::{Scene, SceneObject};

/// Version written into every episode file; readers refuse other versions.
pub const EPISODE_FORMAT_VERSION: u32 = 1;
/// Viewpoints are sampled on this lattice (max distance to the nearest lattice point is
/// 0.14 m, inside the 0.25 m success radius).
pub const VIEWPOINT_SPACING_M: f64 = 0.2;
/// Viewpoints lie within this floor distance of the object's footprint.
pub const VIEWPOINT_RADIUS_M: f64 = 1.0;

/// Goal modality, with GOAT-Bench's names.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Modality {
    /// Category goal: any instance counts.
    Object,
    /// Language goal: one instance, described in words.
    Description,
    /// Image goal: one instance, shown in a picture taken from one of its viewpoints.
    Image,
}

impl Modality {
    pub fn as_str(self) -> &'static str {
        match self {
            Modality::Object => "object",
            Modality::Description => "description",
            Modality::Image => "image",
        }
    }
}

/// `[category, modality, object_id, image_index]` as in GOAT-Bench; `object_id` is empty
/// for category goals, `image_index` indexes the goal's `image_goals` (image goals only).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Task(pub String, pub Modality, pub String, pub Option<usize>);

impl Task {
    pub fn category(&self) -> &str {
        &self.0
    }
    pub fn modality(&self) -> Modality {
        self.1
    }
    pub fn object_id(&self) -> &str {
        &self.2
    }
    pub fn image_index(&self) -> Option<usize> {
        self.3
    }
}

/// A pose on the floor: position `[x, y, 0]` and rotation as a quaternion `[x, y, z, w]`
/// about world z (a pure yaw).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentState {
    pub position: [f64; 3],
    pub rotation: [f64; 4],
}

impl AgentState {
    pub fn new(x_m: f64, y_m: f64, yaw_rad: f64) -> Self {
        let (s, c) = (yaw_rad / 2.0).sin_cos();
        Self {
            position: [x_m, y_m, 0.0],
            rotation: [0.0, 0.0, s, c],
        }
    }

    pub fn yaw_rad(&self) -> f64 {
        2.0 * self.rotation[2].atan2(self.rotation[3])
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ViewPoint {
    /// Facing the object's centre.
    pub agent_state: AgentState,
}

/// Where an image goal's picture is taken; the simulator renders it on demand.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImageGoal {
    pub position: [f64; 3],
    pub rotation: [f64; 4],
    pub hfov_deg: f64,
    /// `[width, height]` in pixels.
    pub image_dimensions: [u32; 2],
    pub camera_height_m: f64,
    /// Fraction of the picture covered by the target.
    pub frame_coverage: f64,
}

/// An image goal's picture as rendered: the camera, its base yaw and the images.
pub struct RenderedImageGoal {
    pub camera: CameraConfig,
    pub yaw_rad: f64,
    pub image: RgbdImage,
    pub labels: LabelImage,
}

impl ImageGoal {
    /// Renders the goal's picture in `scene` (depth up to `max_depth_m`).
    pub fn render(&self, scene: &Scene, max_depth_m: f64) -> RenderedImageGoal {
        let camera = CameraConfig {
            width: self.image_dimensions[0],
            height: self.image_dimensions[1],
            hfov_rad: self.hfov_deg.to_radians(),
            height_m: self.camera_height_m,
            max_depth_m,
        };
        let mut image = RgbdImage::new(camera.width, camera.height);
        let mut labels = LabelImage::new(camera.width, camera.height);
        let yaw_rad = 2.0 * self.rotation[2].atan2(self.rotation[3]);
        Renderer::new(scene, camera).render(
            self.position[0],
            self.position[1],
            yaw_rad,
            &mut image,
            &mut labels,
        );
        RenderedImageGoal {
            camera,
            yaw_rad,
            image,
            labels,
        }
    }
}

/// One goal instance of a subtask.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GoalObject {
    pub object_id: String,
    pub object_category: String,
    pub room: String,
    /// Centre of the object's box.
    pub position: [f64; 3],
    pub view_points: Vec<ViewPoint>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lang_desc: Option<String>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub image_goals: Vec<ImageGoal>,
}

/// One lifelong episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Episode {
    pub episode_id: String,
    pub scene_id: String,
    pub start_position: [f64; 3],
    pub start_rotation: [f64; 4],
    pub tasks: Vec<Task>,
    /// `goals[i]` are the instances that satisfy `tasks[i]`.
    pub goals: Vec<Vec<GoalObject>>,
    pub max_steps_per_subtask: u32,
}

impl Episode {
    pub fn start_state(&self) -> AgentState {
        AgentState {
            position: self.start_position,
            rotation: self.start_rotation,
        }
    }

    /// Every viewpoint position of subtask `i` on the floor.
    pub fn viewpoints_m(&self, i: usize) -> Vec<[f64; 2]> {
        self.goals
            .get(i)
            .map(|goals| {
                goals
                    .iter()
                    .flat_map(|g| {
                        g.view_points
                            .iter()
                            .map(|v| [v.agent_state.position[0], v.agent_state.position[1]])
                    })
                    .collect()
            })
            .unwrap_or_default()
    }

    /// Structural checks (done by `EpisodeSet::from_json`).
    pub fn validate(&self) -> Result<(), EpisodeError> {
        let bad = |what: String| {
            Err(EpisodeError::Invalid(format!(
                "episode '{}': {what}",
                self.episode_id
            )))
        };
        if self.tasks.is_empty() {
            return bad("no tasks".into());
        }
        if self.tasks.len() != self.goals.len() {
            return bad(format!(
                "{} tasks but {} goal lists",
                self.tasks.len(),
                self.goals.len()
            ));
        }
        if self.max_steps_per_subtask == 0 {
            return bad("max_steps_per_subtask is 0".into());
        }
        check_state(&self.start_state()).or_else(|e| bad(format!("start: {e}")))?;
        for (i, (task, goals)) in self.tasks.iter().zip(&self.goals).enumerate() {
            if goals.is_empty() {
                return bad(format!("task {i} has no goal objects"));
            }
            for g in goals {
                if g.view_points.is_empty() {
                    return bad(format!(
                        "task {i}: goal '{}' has no view_points",
                        g.object_id
                    ));
                }
                for v in &g.view_points {
                    check_state(&v.agent_state)
                        .or_else(|e| bad(format!("task {i}: viewpoint: {e}")))?;
                }
                if g.object_category != task.category() {
                    return bad(format!(
                        "task {i}: goal '{}' is a {}, not a {}",
                        g.object_id,
                        g.object_category,
                        task.category()
                    ));
                }
            }
            match task.modality() {
                Modality::Object => {}
                Modality::Description | Modality::Image => {
                    if goals.len() != 1 || goals[0].object_id != task.object_id() {
                        return bad(format!(
                            "task {i}: instance goals need exactly the goal object '{}'",
                            task.object_id()
                        ));
                    }
                }
            }
            if task.modality() == Modality::Description
                && goals[0].lang_desc.as_deref().is_none_or(str::is_empty)
            {
                return bad(format!("task {i}: description goal without lang_desc"));
            }
            if task.modality() == Modality::Image {
                let Some(k) = task.image_index() else {
                    return bad(format!("task {i}: image goal without image_index"));
                };
                if k >= goals[0].image_goals.len() {
                    return bad(format!(
                        "task {i}: image_index {k} but {} image_goals",
                        goals[0].image_goals.len()
                    ));
                }
            }
        }
        Ok(())
    }

    /// Checks that the episode belongs to `scene` and names its objects.
    pub fn check_scene(&self, scene: &Scene) -> Result<(), EpisodeError> {
        if self.scene_id != scene.scene_id {
            return Err(EpisodeError::Invalid(format!(
                "episode '{}' is for scene '{}', not '{}'",
                self.episode_id, self.scene_id, scene.scene_id
            )));
        }
        for goals in &self.goals {
            for g in goals {
                if scene.object(&g.object_id).is_none() {
                    return Err(EpisodeError::Invalid(format!(
                        "episode '{}': scene '{}' has no object '{}'",
                        self.episode_id, scene.scene_id, g.object_id
                    )));
                }
            }
        }
        Ok(())
    }
}

fn check_state(s: &AgentState) -> Result<(), String> {
    if !s.position.iter().chain(&s.rotation).all(|v| v.is_finite()) {
        return Err("non-finite number".into());
    }
    let norm: f64 = s.rotation.iter().map(|v| v * v).sum::<f64>().sqrt();
    if (norm - 1.0).abs() > 1e-3 || s.rotation[0].abs() > 1e-6 || s.rotation[1].abs() > 1e-6 {
        return Err(format!(
            "rotation {:?} is not a unit yaw quaternion [0, 0, z, w]",
            s.rotation
        ));
    }
    Ok(())
}

/// An episode file: `{"format_version": 1, "episodes": [...]}`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeSet {
    pub format_version: u32,
    pub episodes: Vec<Episode>,
}

impl EpisodeSet {
    pub fn new(episodes: Vec<Episode>) -> Self {
        Self {
            format_version: EPISODE_FORMAT_VERSION,
            episodes,
        }
    }

    pub fn from_json(text: &str) -> Result<Self, EpisodeError> {
        let set: EpisodeSet = serde_json::from_str(text).map_err(EpisodeError::Json)?;
        if set.format_version != EPISODE_FORMAT_VERSION {
            return Err(EpisodeError::Invalid(format!(
                "format_version is {}, this build reads {EPISODE_FORMAT_VERSION}",
                set.format_version
            )));
        }
        for e in &set.episodes {
            e.validate()?;
        }
        Ok(set)
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default()
    }
}

/// What to generate.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeConfig {
    pub seed: u64,
    /// Subtasks per episode, inclusive range.
    pub subtasks: (usize, usize),
    pub max_steps_per_subtask: u32,
    pub camera: CameraConfig,
    pub body: BodyConfig,
}

impl Default for EpisodeConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            subtasks: (5, 10),
            max_steps_per_subtask: 500,
            camera: CameraConfig::default(),
            body: BodyConfig::default(),
        }
    }
}

/// Whether `object` is visible from a camera on base position `p`: at least two of its
/// sample points (centre and shrunk corners) are the first thing a ray from the optical
/// centre meets, inside the vertical field of view when the agent faces them.
pub fn visible_from(
    raycaster: &Raycaster,
    camera: &CameraConfig,
    label: u32,
    object: &SceneObject,
    p: [f64; 2],
) -> bool {
    let eye = [p[0], p[1], camera.height_m];
    let half_vfov = camera.vfov_rad() / 2.0;
    let mut seen = 0;
    for q in object.shape.sample_points(0.8) {
        let d = [q[0] - eye[0], q[1] - eye[1], q[2] - eye[2]];
        let horizontal = d[0].hypot(d[1]);
        if d[2].atan2(horizontal).abs() > half_vfov {
            continue;
        }
        if raycaster
            .cast(eye, d, 1.0 + 1e-6)
            .is_some_and(|h| h.label == label)
        {
            seen += 1;
            if seen >= 2 {
                return true;
            }
        }
    }
    false
}

/// Everything the generator needs about one scene, computed once.
pub struct SceneIndex<'a> {
    scene: &'a Scene,
    nav: NavGrid,
    renderer: Renderer,
    camera: CameraConfig,
}

impl<'a> SceneIndex<'a> {
    pub fn new(
        scene: &'a Scene,
        camera: CameraConfig,
        body: &BodyConfig,
    ) -> Result<Self, EpisodeError> {
        let nav = NavGrid::build(scene, body).map_err(|e| EpisodeError::Generation {
            scene_id: scene.scene_id.clone(),
            reason: e.to_string(),
        })?;
        Ok(Self {
            scene,
            nav,
            renderer: Renderer::new(scene, camera),
            camera,
        })
    }

    pub fn nav(&self) -> &NavGrid {
        &self.nav
    }

    /// Viewpoints of object `index`: lattice points within `VIEWPOINT_RADIUS_M` of its
    /// footprint, navigable, reachable (`reachable(p)`) and seeing the object.
    pub fn viewpoints(&self, index: usize, reachable: &dyn Fn([f64; 2]) -> bool) -> Vec<ViewPoint> {
        let object = &self.scene.objects[index];
        let label = (index + 1) as u32;
        let (lo, hi) = object.shape.footprint_aabb();
        let step = VIEWPOINT_SPACING_M;
        let r = VIEWPOINT_RADIUS_M;
        let mut out = Vec::new();
        let mut y = ((lo[1] - r) / step).floor() * step;
        while y <= hi[1] + r {
            let mut x = ((lo[0] - r) / step).floor() * step;
            while x <= hi[0] + r {
                // Snap to the navigable grid's cell centre so geodesics are exact there.
                if let Some(cell) = self.nav.cell_of([x, y]) {
                    let p = self.nav.cell_centre(cell);
                    if object.shape.footprint_distance_m(p) <= r
                        && self.nav.is_navigable(p)
                        && reachable(p)
                        && visible_from(self.renderer.raycaster(), &self.camera, label, object, p)
                    {
                        let yaw = (object.shape.centre_m[1] - p[1])
                            .atan2(object.shape.centre_m[0] - p[0]);
                        out.push(ViewPoint {
                            agent_state: AgentState::new(p[0], p[1], yaw),
                        });
                    }
                }
                x += step;
            }
            y += step;
        }
        out
    }

    /// Fraction of the frame covered by object `index` seen from `state`.
    pub fn coverage(&self, index: usize, state: &AgentState) -> f64 {
        let mut image = RgbdImage::new(self.camera.width, self.camera.height);
        let mut labels = LabelImage::new(self.camera.width, self.camera.height);
        self.renderer.render(
            state.position[0],
            state.position[1],
            state.yaw_rad(),
            &mut image,
            &mut labels,
        );
        let label = (index + 1) as u32;
        labels.labels.iter().filter(|&&l| l == label).count() as f64
            / labels.labels.len().max(1) as f64
    }
}

/// Features a description can use, for uniqueness checks.
#[derive(Clone, Debug, PartialEq, Eq)]
struct DescriptionFeatures {
    colour: String,
    material: Option<String>,
    size: Option<String>,
    parent_category: Option<String>,
    room_kind: String,
    near: Vec<String>,
}

fn features(scene: &Scene, index: usize) -> DescriptionFeatures {
    let o = &scene.objects[index];
    let parent_category = o
        .parent
        .as_deref()
        .and_then(|p| scene.object(p))
        .map(|p| p.category.clone());
    let room_kind = scene
        .rooms
        .iter()
        .find(|r| r.name == o.room)
        .map_or_else(|| o.room.clone(), |r| r.kind.clone());
    // Categories of other objects within 1 m (centre to centre), nearest first.
    let mut near: Vec<(f64, String)> = scene
        .objects
        .iter()
        .enumerate()
        .filter(|(j, other)| {
            *j != index
                && other.category != o.category
                && Some(other.id.as_str()) != o.parent.as_deref()
                && other.parent.as_deref() != Some(o.id.as_str())
        })
        .map(|(_, other)| {
            let d = (0..3)
                .map(|k| (other.shape.centre_m[k] - o.shape.centre_m[k]).powi(2))
                .sum::<f64>()
                .sqrt();
            (d, other.category.clone())
        })
        .filter(|(d, _)| *d <= 1.0)
        .collect();
    near.sort_by(|a, b| a.0.total_cmp(&b.0));
    DescriptionFeatures {
        colour: o.attributes.colour.clone(),
        material: o.attributes.material.clone(),
        size: o.attributes.size.clone(),
        parent_category,
        room_kind,
        near: near.into_iter().map(|(_, c)| c).collect(),
    }
}

/// Which features a phrase mentions.
#[derive(Clone, Copy)]
struct Phrase {
    size: bool,
    material: bool,
    parent: bool,
    room: bool,
    near: bool,
}

/// A unique description of object `index` from its attributes and relations, e.g.
/// "the red ceramic mug on the counter next to the sink", or `None` if every phrase
/// also fits another instance of the category.
pub fn describe(scene: &Scene, index: usize) -> Option<String> {
    let target = &scene.objects[index];
    let mine = features(scene, index);
    let others: Vec<DescriptionFeatures> = (0..scene.objects.len())
        .filter(|&j| j != index && scene.objects[j].category == target.category)
        .map(|j| features(scene, j))
        .collect();
    let p = |size, material, parent, room, near| Phrase {
        size,
        material,
        parent,
        room,
        near,
    };
    let phrases = [
        p(false, false, true, false, false),
        p(false, false, false, true, false),
        p(false, true, true, false, false),
        p(false, false, true, true, false),
        p(false, false, true, false, true),
        p(false, true, true, true, false),
        p(true, true, true, true, false),
        p(false, false, true, true, true),
        p(true, true, true, true, true),
    ];
    for phrase in phrases {
        if (phrase.parent && mine.parent_category.is_none() && !phrase.room)
            || (phrase.material && mine.material.is_none())
            || (phrase.size && mine.size.is_none())
            || (phrase.near && mine.near.is_empty())
        {
            continue;
        }
        let matches = |f: &DescriptionFeatures| {
            f.colour == mine.colour
                && (!phrase.size || f.size == mine.size)
                && (!phrase.material || f.material == mine.material)
                && (!phrase.parent || f.parent_category == mine.parent_category)
                && (!phrase.room || f.room_kind == mine.room_kind)
                && (!phrase.near || f.near.contains(&mine.near[0]))
        };
        if others.iter().any(matches) {
            continue;
        }
        let mut words = vec!["the".to_owned()];
        if phrase.size
            && let Some(s) = &mine.size
        {
            words.push(s.clone());
        }
        words.push(mine.colour.clone());
        if phrase.material
            && let Some(m) = &mine.material
        {
            words.push(m.clone());
        }
        words.push(target.category.clone());
        if phrase.parent
            && let Some(parent) = &mine.parent_category
        {
            words.push(format!("on the {parent}"));
        }
        if phrase.near {
            words.push(format!("next to the {}", mine.near[0]));
        }
        if phrase.room {
            words.push(format!("in the {}", mine.room_kind));
        }
        return Some(words.join(" "));
    }
    None
}

/// Generates `count` episodes for one scene.
pub fn generate_episodes(
    scene: &Scene,
    count: usize,
    config: &EpisodeConfig,
) -> Result<Vec<Episode>, EpisodeError> {
    let fail = |reason: &str| EpisodeError::Generation {
        scene_id: scene.scene_id.clone(),
        reason: reason.to_owned(),
    };
    if config.subtasks.0 == 0 || config.subtasks.0 > config.subtasks.1 {
        return Err(fail("subtask range must be 1 ≤ min ≤ max"));
    }
    let index = SceneIndex::new(scene, config.camera, &config.body)?;
    let navigable: Vec<_> = index.nav.navigable_cells().collect();
    if navigable.is_empty() {
        return Err(fail("no navigable floor"));
    }
    let mut episodes = Vec::with_capacity(count);
    for e in 0..count {
        // One stream per episode: episode k is the same whatever `count` is.
        let mut rng =
            ChaCha8Rng::seed_from_u64(config.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ e as u64);
        // A start in a large connected region.
        let mut start = None;
        for _ in 0..30 {
            let Some(&cell) = navigable.choose(&mut rng) else {
                break;
            };
            let field = cgfm_core::geodesic_from(index.nav.mask(), cell);
            if field.reachable_count() * 2 >= navigable.len() {
                start = Some((cell, field));
                break;
            }
        }
        let (start_cell, reach) =
            start.ok_or_else(|| fail("no start cell reaches half of the floor"))?;
        let reachable = |p: [f64; 2]| index.nav.cell_of(p).is_some_and(|c| reach.is_reachable(c));
        let mut viewpoint_cache: BTreeMap<usize, Vec<ViewPoint>> = BTreeMap::new();
        let mut viewpoints_of = |i: usize| -> Vec<ViewPoint> {
            viewpoint_cache
                .entry(i)
                .or_insert_with(|| index.viewpoints(i, &reachable))
                .clone()
        };
        let n_tasks = rng.random_range(config.subtasks.0..=config.subtasks.1);
        let mut tasks = Vec::new();
        let mut goals = Vec::new();
        let mut used: Vec<(Modality, String)> = Vec::new();
        let mut attempts = 0;
        while tasks.len() < n_tasks && attempts < 200 {
            attempts += 1;
            let modality = *[Modality::Object, Modality::Description, Modality::Image]
                .choose(&mut rng)
                .unwrap_or(&Modality::Object);
            let Some(target) = (0..scene.objects.len())
                .collect::<Vec<_>>()
                .choose(&mut rng)
                .copied()
            else {
                return Err(fail("scene has no objects"));
            };
            let object = &scene.objects[target];
            let key = match modality {
                Modality::Object => (modality, object.category.clone()),
                _ => (modality, object.id.clone()),
            };
            if used.contains(&key)
                || tasks
                    .last()
                    .is_some_and(|t: &Task| t.category() == object.category)
            {
                continue;
            }
            let goal_of = |i: usize, vps: Vec<ViewPoint>| GoalObject {
                object_id: scene.objects[i].id.clone(),
                object_category: scene.objects[i].category.clone(),
                room: scene.objects[i].room.clone(),
                position: scene.objects[i].shape.centre_m,
                view_points: vps,
                lang_desc: None,
                image_goals: Vec::new(),
            };
            match modality {
                Modality::Object => {
                    let mut instances = Vec::new();
                    for i in (0..scene.objects.len())
                        .filter(|&i| scene.objects[i].category == object.category)
                    {
                        let vps = viewpoints_of(i);
                        if !vps.is_empty() {
                            instances.push(goal_of(i, vps));
                        }
                    }
                    if instances.is_empty() {
                        continue;
                    }
                    tasks.push(Task(object.category.clone(), modality, String::new(), None));
                    goals.push(instances);
                }
                Modality::Description => {
                    let Some(text) = describe(scene, target) else {
                        continue;
                    };
                    let vps = viewpoints_of(target);
                    if vps.is_empty() {
                        continue;
                    }
                    let mut goal = goal_of(target, vps);
                    goal.lang_desc = Some(text);
                    tasks.push(Task(
                        object.category.clone(),
                        modality,
                        object.id.clone(),
                        None,
                    ));
                    goals.push(vec![goal]);
                }
                Modality::Image => {
                    let vps = viewpoints_of(target);
                    if vps.is_empty() {
                        continue;
                    }
                    // The view (of up to 6 sampled viewpoints) where the object fills most
                    // of the frame, at least 0.5 % of it.
                    let mut best: Option<(f64, ViewPoint)> = None;
                    for _ in 0..6.min(vps.len()) {
                        let Some(vp) = vps.choose(&mut rng) else {
                            break;
                        };
                        let c = index.coverage(target, &vp.agent_state);
                        if best.is_none_or(|(b, _)| c > b) {
                            best = Some((c, *vp));
                        }
                    }
                    let Some((coverage, vp)) = best.filter(|(c, _)| *c >= 0.005) else {
                        continue;
                    };
                    let mut goal = goal_of(target, vps);
                    goal.image_goals.push(ImageGoal {
                        position: vp.agent_state.position,
                        rotation: vp.agent_state.rotation,
                        hfov_deg: config.camera.hfov_rad.to_degrees(),
                        image_dimensions: [config.camera.width, config.camera.height],
                        camera_height_m: config.camera.height_m,
                        frame_coverage: coverage,
                    });
                    tasks.push(Task(
                        object.category.clone(),
                        modality,
                        object.id.clone(),
                        Some(0),
                    ));
                    goals.push(vec![goal]);
                }
            }
            used.push(key);
        }
        if tasks.len() < config.subtasks.0 {
            return Err(fail(&format!(
                "only {} usable goals found for episode {e}",
                tasks.len()
            )));
        }
        let p = index.nav.cell_centre(start_cell);
        let yaw = f64::from(rng.random_range(0..12u8)) * 30f64.to_radians() - std::f64::consts::PI;
        let start = AgentState::new(p[0], p[1], yaw);
        episodes.push(Episode {
            episode_id: format!("{}_ep{e:03}", scene.scene_id),
            scene_id: scene.scene_id.clone(),
            start_position: start.position,
            start_rotation: start.rotation,
            tasks,
            goals,
            max_steps_per_subtask: config.max_steps_per_subtask,
        });
    }
    Ok(episodes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::generate::{GeneratorConfig, generate_house};
    use crate::scene::{Attributes, OrientedBox, Room, SCENE_FORMAT_VERSION, Wall};

    #[test]
    fn same_seed_same_episodes_and_files_validate() {
        let scene = generate_house(&GeneratorConfig {
            seed: 5,
            target_objects: Some(70),
            ..Default::default()
        });
        let config = EpisodeConfig {
            seed: 9,
            ..EpisodeConfig::default()
        };
        let a = generate_episodes(&scene, 2, &config).expect("episodes");
        let b = generate_episodes(&scene, 2, &config).expect("episodes");
        let text = EpisodeSet::new(a.clone()).to_json();
        assert!(
            text == EpisodeSet::new(b).to_json(),
            "deterministic per seed"
        );
        let c = generate_episodes(
            &scene,
            2,
            &EpisodeConfig {
                seed: 10,
                ..config.clone()
            },
        )
        .expect("episodes");
        assert!(a != c, "another seed, other episodes");
        let back = EpisodeSet::from_json(&text).expect("valid");
        assert_eq!(back.to_json(), text);
        for e in &a {
            assert!((5..=10).contains(&e.tasks.len()));
            e.check_scene(&scene).expect("same scene");
            let nav = NavGrid::build(&scene, &BodyConfig::default()).expect("grid");
            assert!(nav.is_navigable([e.start_position[0], e.start_position[1]]));
            for (i, t) in e.tasks.iter().enumerate() {
                if t.modality() == Modality::Description {
                    let d = e.goals[i][0].lang_desc.as_deref().unwrap_or_default();
                    assert!(d.starts_with("the ") && d.contains(t.category()), "{d}");
                }
            }
        }
    }

    #[test]
    fn bad_episode_files_are_refused() {
        let err = EpisodeSet::from_json("[]").expect_err("not an object");
        assert!(err.to_string().contains("episode JSON"), "{err}");
        let scene = generate_house(&GeneratorConfig {
            seed: 5,
            target_objects: Some(70),
            ..Default::default()
        });
        let episodes = generate_episodes(&scene, 1, &EpisodeConfig::default()).expect("episodes");
        let mut broken = episodes[0].clone();
        broken.goals.pop();
        let text = EpisodeSet::new(vec![broken]).to_json();
        let err = EpisodeSet::from_json(&text).expect_err("tasks/goals mismatch");
        assert!(err.to_string().contains("goal lists"), "{err}");
        let mut broken = episodes[0].clone();
        broken.start_rotation = [0.3, 0.0, 0.0, 1.0];
        let err = EpisodeSet::from_json(&EpisodeSet::new(vec![broken]).to_json())
            .expect_err("bad quaternion");
        assert!(err.to_string().contains("rotation"), "{err}");
        let mut other = scene.clone();
        other.scene_id = "elsewhere".into();
        assert!(episodes[0].check_scene(&other).is_err());
    }

    /// One room with a box and a tall screen between the box and the west side.
    fn screened_room() -> Scene {
        let wall = |x: f64, y: f64, sx: f64, sy: f64| Wall {
            shape: OrientedBox::resting(x, y, 0.0, [sx, sy, 2.5], 0.0),
            colour: "white".into(),
        };
        let object = |id: &str, shape: OrientedBox| SceneObject {
            id: id.into(),
            category: id.trim_end_matches("_1").into(),
            attributes: Attributes {
                colour: "red".into(),
                material: None,
                size: None,
            },
            room: "room".into(),
            parent: None,
            shape,
            mesh: None,
        };
        Scene {
            format_version: SCENE_FORMAT_VERSION,
            scene_id: "screened".into(),
            source: "test".into(),
            wall_height_m: 2.5,
            rooms: vec![Room {
                name: "room".into(),
                kind: "office".into(),
                min_m: [0.0, 0.0],
                max_m: [6.0, 4.0],
                floor_colour: "grey".into(),
            }],
            walls: vec![
                wall(3.0, 0.0, 6.1, 0.1),
                wall(3.0, 4.0, 6.1, 0.1),
                wall(0.0, 2.0, 0.1, 4.1),
                wall(6.0, 2.0, 0.1, 4.1),
            ],
            doors: vec![],
            objects: vec![
                object(
                    "cabinet_1",
                    OrientedBox::resting(3.0, 2.0, 0.0, [0.4, 0.4, 0.8], 0.0),
                ),
                object(
                    "screen_1",
                    OrientedBox::resting(2.45, 2.0, 0.0, [0.1, 3.0, 2.0], 0.0),
                ),
            ],
            structure_meshes: vec![],
        }
    }

    #[test]
    fn viewpoints_see_the_object_and_respect_occlusion() {
        let scene = screened_room();
        let camera = CameraConfig::default();
        let index = SceneIndex::new(&scene, camera, &BodyConfig::default()).expect("index");
        let vps = index.viewpoints(0, &|_| true);
        assert!(!vps.is_empty());
        for vp in &vps {
            let p = [vp.agent_state.position[0], vp.agent_state.position[1]];
            // Within 1 m of the cabinet's footprint, never behind the screen (x < 2.4).
            assert!(scene.objects[0].shape.footprint_distance_m(p) <= VIEWPOINT_RADIUS_M + 1e-9);
            assert!(p[0] > 2.5, "viewpoint behind the screen: {p:?}");
            assert!(
                index.coverage(0, &vp.agent_state) > 0.0,
                "facing the object shows it: {p:?}"
            );
        }
        // A point east of the cabinet sees it; one behind the screen does not.
        let raycaster = Raycaster::new(&scene);
        assert!(visible_from(
            &raycaster,
            &camera,
            1,
            &scene.objects[0],
            [4.0, 2.0]
        ));
        assert!(!visible_from(
            &raycaster,
            &camera,
            1,
            &scene.objects[0],
            [2.0, 2.0]
        ));
    }

    #[test]
    fn descriptions_are_unique_among_instances() {
        let scene = generate_house(&GeneratorConfig {
            seed: 2,
            target_objects: Some(120),
            ..Default::default()
        });
        for (i, o) in scene.objects.iter().enumerate() {
            let Some(text) = describe(&scene, i) else {
                continue;
            };
            assert!(
                text.contains(&o.category) && text.contains(&o.attributes.colour),
                "{text}"
            );
            for (j, other) in scene.objects.iter().enumerate() {
                if j != i && other.category == o.category {
                    assert_ne!(
                        describe(&scene, j).as_deref(),
                        Some(text.as_str()),
                        "{text} is ambiguous"
                    );
                }
            }
        }
    }
}
