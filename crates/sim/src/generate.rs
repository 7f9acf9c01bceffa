//! Procedural houses: seeded, multi-room, with doors, furniture against walls or in the
//! middle of rooms, and small objects on plausible surfaces (a mug on a counter, a pillow
//! on a bed). Same seed, same house.
//!
//! Layout ([`HouseSize::Small`], the default): two rows of rooms on either side of a
//! hallway. Every room opens onto the hallway through a 1 m door; neighbouring rooms are
//! sometimes joined by a door too. Furniture keeps a clearance wide enough for the
//! 0.17 m-radius agent and never stands in front of a door.
//!
//! Larger houses stack rows of rooms and hallways: [`HouseSize::Medium`] is two rows of
//! 8–10 smaller rooms on one hallway (120–200 m² of floor), [`HouseSize::Large`] three
//! rows of 12–16 rooms on two parallel hallways joined by one or two corridors through
//! the middle row (200–400 m²). Rooms of the middle row open onto one hallway or both.
//! Furniture and small objects follow the same rules; the object count scales with the
//! floor area.

use std::collections::BTreeMap;

use rand::seq::{IndexedRandom, SliceRandom};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::scene::{
    Attributes, Door, OrientedBox, Room, SCENE_FORMAT_VERSION, Scene, SceneObject, Wall,
};

const WALL_THICKNESS_M: f64 = 0.1;
const WALL_HEIGHT_M: f64 = 2.6;
const DOOR_WIDTH_M: f64 = 1.0;
const DOOR_HEIGHT_M: f64 = 2.1;
/// Free space kept between pieces of furniture: the agent's diameter plus margin.
const CLEARANCE_M: f64 = 0.55;
/// Depth of the keep-out zone on each side of a door.
const DOOR_KEEP_OUT_M: f64 = 1.1;

/// How big a house to generate.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum HouseSize {
    /// 5–7 rooms on one hallway: the original generator, bit for bit.
    #[default]
    Small,
    /// 8–10 rooms and a hallway (9–11 rooms in all), 120–200 m².
    Medium,
    /// 12–16 rooms, two hallways and one or two corridors (15–20 in all), 200–400 m².
    Large,
}

impl HouseSize {
    pub const ALL: [HouseSize; 3] = [HouseSize::Small, HouseSize::Medium, HouseSize::Large];

    pub fn name(self) -> &'static str {
        match self {
            HouseSize::Small => "small",
            HouseSize::Medium => "medium",
            HouseSize::Large => "large",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.name() == name)
    }
}

/// What to generate.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GeneratorConfig {
    pub seed: u64,
    /// Number of objects to aim for (furniture first, then small objects until reached).
    /// `None`: a seeded value in 60..=120, scaled by floor area / 150 m² for the larger
    /// sizes.
    pub target_objects: Option<usize>,
    pub size: HouseSize,
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Placement {
    AgainstWall,
    Centre,
    /// Next to the last placed piece of the given category (chair by a table).
    Beside(&'static str),
}

struct FurnitureSpec {
    category: &'static str,
    size_m: [f64; 3],
    colours: &'static [&'static str],
    materials: &'static [&'static str],
    placement: Placement,
    count: (usize, usize),
}

struct SmallSpec {
    category: &'static str,
    size_m: [f64; 3],
    colours: &'static [&'static str],
    materials: &'static [&'static str],
    surfaces: &'static [&'static str],
}

const WOODS: &[&str] = &["brown", "tan", "black", "white"];

const fn f(
    category: &'static str,
    size_m: [f64; 3],
    colours: &'static [&'static str],
    materials: &'static [&'static str],
    placement: Placement,
    count: (usize, usize),
) -> FurnitureSpec {
    FurnitureSpec {
        category,
        size_m,
        colours,
        materials,
        placement,
        count,
    }
}

const fn s(
    category: &'static str,
    size_m: [f64; 3],
    colours: &'static [&'static str],
    materials: &'static [&'static str],
    surfaces: &'static [&'static str],
) -> SmallSpec {
    SmallSpec {
        category,
        size_m,
        colours,
        materials,
        surfaces,
    }
}

use Placement::{AgainstWall, Beside, Centre};

fn furniture_for(kind: &str) -> &'static [FurnitureSpec] {
    match kind {
        "kitchen" => {
            const SPECS: &[FurnitureSpec] = &[
                f(
                    "counter",
                    [2.2, 0.6, 0.9],
                    &["white", "grey", "beige"],
                    &["marble", "wooden"],
                    AgainstWall,
                    (1, 2),
                ),
                f(
                    "fridge",
                    [0.8, 0.7, 1.8],
                    &["white", "silver", "black"],
                    &["metal"],
                    AgainstWall,
                    (1, 1),
                ),
                f(
                    "stove",
                    [0.7, 0.6, 0.9],
                    &["black", "silver", "white"],
                    &["metal"],
                    AgainstWall,
                    (1, 1),
                ),
                f(
                    "dining table",
                    [1.4, 0.9, 0.75],
                    WOODS,
                    &["wooden", "glass"],
                    Centre,
                    (1, 1),
                ),
                f(
                    "chair",
                    [0.45, 0.45, 0.9],
                    WOODS,
                    &["wooden", "plastic"],
                    Beside("dining table"),
                    (2, 4),
                ),
                f(
                    "trash can",
                    [0.35, 0.35, 0.6],
                    &["silver", "black", "white"],
                    &["metal", "plastic"],
                    AgainstWall,
                    (0, 1),
                ),
            ];
            SPECS
        }
        "living room" => {
            const SPECS: &[FurnitureSpec] = &[
                f(
                    "sofa",
                    [2.0, 0.9, 0.85],
                    &["grey", "blue", "beige", "green", "maroon"],
                    &["fabric", "leather"],
                    AgainstWall,
                    (1, 1),
                ),
                f(
                    "armchair",
                    [0.85, 0.85, 0.9],
                    &["grey", "blue", "red", "beige", "brown"],
                    &["fabric", "leather"],
                    Centre,
                    (1, 2),
                ),
                f(
                    "coffee table",
                    [1.1, 0.6, 0.45],
                    WOODS,
                    &["wooden", "glass"],
                    Centre,
                    (1, 1),
                ),
                f(
                    "tv stand",
                    [1.5, 0.45, 0.55],
                    WOODS,
                    &["wooden"],
                    AgainstWall,
                    (1, 1),
                ),
                f(
                    "bookshelf",
                    [0.9, 0.35, 1.8],
                    WOODS,
                    &["wooden"],
                    AgainstWall,
                    (0, 2),
                ),
                f(
                    "potted plant",
                    [0.45, 0.45, 1.1],
                    &["green", "olive"],
                    &[],
                    AgainstWall,
                    (0, 2),
                ),
                f(
                    "floor lamp",
                    [0.35, 0.35, 1.6],
                    &["black", "white", "silver"],
                    &["metal"],
                    AgainstWall,
                    (0, 1),
                ),
            ];
            SPECS
        }
        "bedroom" => {
            const SPECS: &[FurnitureSpec] = &[
                f(
                    "bed",
                    [1.6, 2.0, 0.55],
                    &["white", "blue", "grey", "beige", "pink"],
                    &["fabric", "wooden"],
                    AgainstWall,
                    (1, 1),
                ),
                f(
                    "nightstand",
                    [0.5, 0.45, 0.55],
                    WOODS,
                    &["wooden"],
                    Beside("bed"),
                    (1, 2),
                ),
                f(
                    "wardrobe",
                    [1.2, 0.6, 2.0],
                    WOODS,
                    &["wooden"],
                    AgainstWall,
                    (1, 1),
                ),
                f(
                    "dresser",
                    [1.2, 0.5, 0.8],
                    WOODS,
                    &["wooden"],
                    AgainstWall,
                    (0, 1),
                ),
                f(
                    "potted plant",
                    [0.4, 0.4, 0.9],
                    &["green", "olive"],
                    &[],
                    AgainstWall,
                    (0, 1),
                ),
            ];
            SPECS
        }
        "bathroom" => {
            const SPECS: &[FurnitureSpec] = &[
                f(
                    "toilet",
                    [0.4, 0.65, 0.75],
                    &["white"],
                    &["ceramic"],
                    AgainstWall,
                    (1, 1),
                ),
                f(
                    "vanity",
                    [0.9, 0.5, 0.85],
                    &["white", "brown", "grey"],
                    &["wooden", "marble"],
                    AgainstWall,
                    (1, 1),
                ),
                f(
                    "bathtub",
                    [1.7, 0.75, 0.55],
                    &["white", "cream"],
                    &["ceramic"],
                    AgainstWall,
                    (0, 1),
                ),
                f(
                    "laundry basket",
                    [0.45, 0.35, 0.55],
                    &["white", "tan", "blue"],
                    &["wicker", "plastic"],
                    AgainstWall,
                    (0, 1),
                ),
            ];
            SPECS
        }
        "office" => {
            const SPECS: &[FurnitureSpec] = &[
                f(
                    "desk",
                    [1.4, 0.7, 0.75],
                    WOODS,
                    &["wooden", "metal"],
                    AgainstWall,
                    (1, 2),
                ),
                f(
                    "office chair",
                    [0.6, 0.6, 1.0],
                    &["black", "grey", "blue"],
                    &["fabric", "leather"],
                    Beside("desk"),
                    (1, 1),
                ),
                f(
                    "bookshelf",
                    [0.9, 0.35, 1.8],
                    WOODS,
                    &["wooden"],
                    AgainstWall,
                    (1, 2),
                ),
                f(
                    "filing cabinet",
                    [0.45, 0.6, 1.0],
                    &["grey", "black", "silver"],
                    &["metal"],
                    AgainstWall,
                    (0, 1),
                ),
                f(
                    "potted plant",
                    [0.4, 0.4, 0.9],
                    &["green", "olive"],
                    &[],
                    AgainstWall,
                    (0, 1),
                ),
            ];
            SPECS
        }
        _ => {
            const SPECS: &[FurnitureSpec] = &[
                f(
                    "shoe rack",
                    [0.9, 0.35, 0.5],
                    WOODS,
                    &["wooden", "metal"],
                    AgainstWall,
                    (0, 1),
                ),
                f(
                    "side table",
                    [0.6, 0.4, 0.8],
                    WOODS,
                    &["wooden"],
                    AgainstWall,
                    (1, 2),
                ),
                f(
                    "coat rack",
                    [0.45, 0.45, 1.8],
                    &["black", "brown"],
                    &["metal", "wooden"],
                    AgainstWall,
                    (0, 1),
                ),
                f(
                    "potted plant",
                    [0.4, 0.4, 0.9],
                    &["green", "olive"],
                    &[],
                    AgainstWall,
                    (0, 1),
                ),
            ];
            SPECS
        }
    }
}

const BRIGHT: &[&str] = &[
    "red", "blue", "green", "yellow", "white", "black", "orange", "pink", "purple", "teal",
];

const SMALL: &[SmallSpec] = &[
    s(
        "mug",
        [0.09, 0.09, 0.11],
        BRIGHT,
        &["ceramic"],
        &[
            "counter",
            "dining table",
            "desk",
            "coffee table",
            "nightstand",
        ],
    ),
    s(
        "bowl",
        [0.18, 0.18, 0.08],
        BRIGHT,
        &["ceramic", "glass", "wooden"],
        &["counter", "dining table"],
    ),
    s(
        "plate",
        [0.24, 0.24, 0.03],
        &["white", "blue", "cream"],
        &["ceramic"],
        &["counter", "dining table"],
    ),
    s(
        "kettle",
        [0.2, 0.16, 0.24],
        &["silver", "black", "red", "white"],
        &["metal", "plastic"],
        &["counter", "stove"],
    ),
    s(
        "pot",
        [0.26, 0.26, 0.16],
        &["silver", "black", "red"],
        &["metal"],
        &["stove", "counter"],
    ),
    s(
        "toaster",
        [0.28, 0.18, 0.2],
        &["silver", "red", "black", "white"],
        &["metal"],
        &["counter"],
    ),
    s(
        "bottle",
        [0.08, 0.08, 0.28],
        &["green", "blue", "white", "orange"],
        &["glass", "plastic"],
        &["counter", "dining table", "vanity", "desk"],
    ),
    s(
        "fruit bowl",
        [0.3, 0.3, 0.12],
        &["orange", "yellow", "green"],
        &["wooden", "ceramic"],
        &["dining table", "counter"],
    ),
    s("tv", [1.2, 0.08, 0.7], &["black"], &[], &["tv stand"]),
    s(
        "remote control",
        [0.05, 0.18, 0.03],
        &["black", "grey"],
        &["plastic"],
        &["coffee table", "sofa", "tv stand"],
    ),
    s(
        "book",
        [0.17, 0.24, 0.04],
        BRIGHT,
        &[],
        &[
            "coffee table",
            "bookshelf",
            "nightstand",
            "desk",
            "side table",
            "dresser",
        ],
    ),
    s(
        "vase",
        [0.15, 0.15, 0.3],
        &["blue", "white", "red", "teal", "yellow"],
        &["ceramic", "glass"],
        &[
            "coffee table",
            "side table",
            "dresser",
            "tv stand",
            "dining table",
        ],
    ),
    s(
        "pillow",
        [0.45, 0.35, 0.15],
        &["red", "yellow", "blue", "white", "pink", "green"],
        &["fabric"],
        &["sofa", "bed", "armchair"],
    ),
    s(
        "candle",
        [0.08, 0.08, 0.15],
        &["white", "red", "cream"],
        &[],
        &["coffee table", "dining table", "side table", "nightstand"],
    ),
    s(
        "table lamp",
        [0.25, 0.25, 0.45],
        &["white", "cream", "black"],
        &["ceramic", "metal"],
        &["nightstand", "desk", "side table", "dresser"],
    ),
    s(
        "alarm clock",
        [0.12, 0.07, 0.1],
        &["black", "white", "red"],
        &["plastic"],
        &["nightstand", "dresser"],
    ),
    s(
        "teddy bear",
        [0.25, 0.2, 0.3],
        &["brown", "tan", "pink"],
        &["fabric"],
        &["bed", "armchair"],
    ),
    s(
        "laptop",
        [0.33, 0.23, 0.03],
        &["silver", "black", "grey"],
        &["metal"],
        &["desk", "bed", "coffee table", "dining table"],
    ),
    s(
        "monitor",
        [0.55, 0.2, 0.4],
        &["black", "silver"],
        &[],
        &["desk"],
    ),
    s(
        "keyboard",
        [0.44, 0.14, 0.03],
        &["black", "white", "grey"],
        &["plastic"],
        &["desk"],
    ),
    s(
        "towel",
        [0.4, 0.3, 0.06],
        &["white", "blue", "pink", "teal", "yellow"],
        &["fabric"],
        &["vanity", "bathtub", "laundry basket"],
    ),
    s(
        "soap bottle",
        [0.07, 0.07, 0.18],
        &["pink", "green", "blue", "white"],
        &["plastic"],
        &["vanity", "bathtub"],
    ),
    s(
        "toilet paper",
        [0.11, 0.11, 0.11],
        &["white"],
        &[],
        &["toilet", "vanity"],
    ),
    s(
        "plant",
        [0.15, 0.15, 0.25],
        &["green"],
        &["ceramic"],
        &["desk", "side table", "counter", "dresser", "bookshelf"],
    ),
];

/// Small things that belong on a specific surface in every house that has that surface.
const ANCHORED: &[(&str, &str)] = &[("sink", "counter"), ("sink", "vanity")];

fn sink_spec() -> SmallSpec {
    s(
        "sink",
        [0.6, 0.45, 0.12],
        &["silver", "white"],
        &["metal", "ceramic"],
        &["counter", "vanity"],
    )
}

fn floor_colour(kind: &str, rng: &mut ChaCha8Rng) -> String {
    let options: &[&str] = match kind {
        "kitchen" => &["grey", "white", "cream"],
        "bathroom" => &["white", "teal", "grey"],
        "bedroom" => &["beige", "tan", "pink"],
        "living room" => &["brown", "tan"],
        "office" => &["brown", "grey"],
        _ => &["tan", "brown"],
    };
    options.choose(rng).copied().unwrap_or("grey").to_owned()
}

struct Builder {
    rng: ChaCha8Rng,
    objects: Vec<SceneObject>,
    counters: BTreeMap<String, usize>,
}

impl Builder {
    fn next_id(&mut self, category: &str) -> String {
        let n = self.counters.entry(category.to_owned()).or_insert(0);
        *n += 1;
        format!("{}_{}", category.replace(' ', "_"), n)
    }

    fn attributes(&mut self, colours: &[&str], materials: &[&str], scale: f64) -> Attributes {
        let colour = colours
            .choose(&mut self.rng)
            .copied()
            .unwrap_or("grey")
            .to_owned();
        let material = materials.choose(&mut self.rng).map(|m| (*m).to_owned());
        let size = if scale < 0.88 {
            Some("small".to_owned())
        } else if scale > 1.15 {
            Some("large".to_owned())
        } else {
            None
        };
        Attributes {
            colour,
            material,
            size,
        }
    }
}

/// Interior rectangle of a room (inside the wall faces).
fn interior(room: &Room) -> ([f64; 2], [f64; 2]) {
    let m = WALL_THICKNESS_M / 2.0 + 0.02;
    (
        [room.min_m[0] + m, room.min_m[1] + m],
        [room.max_m[0] - m, room.max_m[1] - m],
    )
}

fn aabb_overlap(a: ([f64; 2], [f64; 2]), b: ([f64; 2], [f64; 2]), margin: f64) -> bool {
    a.0[0] < b.1[0] + margin
        && b.0[0] < a.1[0] + margin
        && a.0[1] < b.1[1] + margin
        && b.0[1] < a.1[1] + margin
}

fn inside(a: ([f64; 2], [f64; 2]), rect: ([f64; 2], [f64; 2])) -> bool {
    a.0[0] >= rect.0[0] && a.0[1] >= rect.0[1] && a.1[0] <= rect.1[0] && a.1[1] <= rect.1[1]
}

/// Adds an axis-aligned wall from `a` to `b` (horizontal or vertical) with door gaps
/// (centre coordinate along the wall), lintels above the gaps.
fn wall_line(a: [f64; 2], b: [f64; 2], gaps: &[f64], colour: &str, walls: &mut Vec<Wall>) {
    let horizontal = (a[1] - b[1]).abs() < 1e-9;
    let (start, end) = if horizontal {
        (a[0].min(b[0]), a[0].max(b[0]))
    } else {
        (a[1].min(b[1]), a[1].max(b[1]))
    };
    let fixed = if horizontal { a[1] } else { a[0] };
    let mut gaps: Vec<f64> = gaps.to_vec();
    gaps.sort_by(f64::total_cmp);
    let half_t = WALL_THICKNESS_M / 2.0;
    let mut push = |from: f64, to: f64, z0: f64, z1: f64| {
        if to - from < 1e-3 {
            return;
        }
        let mid = (from + to) / 2.0;
        let len = to - from;
        let (centre, size) = if horizontal {
            ([mid, fixed], [len, WALL_THICKNESS_M, z1 - z0])
        } else {
            ([fixed, mid], [WALL_THICKNESS_M, len, z1 - z0])
        };
        walls.push(Wall {
            shape: OrientedBox::resting(centre[0], centre[1], z0, size, 0.0),
            colour: colour.to_owned(),
        });
    };
    let mut cursor = start - half_t;
    for g in gaps {
        let (g0, g1) = (g - DOOR_WIDTH_M / 2.0, g + DOOR_WIDTH_M / 2.0);
        push(cursor, g0, 0.0, WALL_HEIGHT_M);
        push(g0, g1, DOOR_HEIGHT_M, WALL_HEIGHT_M);
        cursor = g1;
    }
    push(cursor, end + half_t, 0.0, WALL_HEIGHT_M);
}

fn split_length(total: f64, n: usize, min_each: f64, rng: &mut ChaCha8Rng) -> Vec<f64> {
    let weights: Vec<f64> = (0..n).map(|_| rng.random_range(0.8..1.4)).collect();
    let sum: f64 = weights.iter().sum();
    let spare = total - min_each * n as f64;
    weights.iter().map(|w| min_each + spare * w / sum).collect()
}

/// Generates one house.
pub fn generate_house(config: &GeneratorConfig) -> Scene {
    match config.size {
        HouseSize::Small => generate_small(config),
        HouseSize::Medium | HouseSize::Large => generate_stacked(config),
    }
}

/// Keep-out zones around a room's doors, where no furniture may stand.
fn door_keep_out(doors: &[Door], room: &Room) -> Vec<([f64; 2], [f64; 2])> {
    doors
        .iter()
        .filter(|d| d.rooms.contains(&room.name))
        .map(|d| {
            let r = DOOR_WIDTH_M / 2.0 + 0.2;
            let k = DOOR_KEEP_OUT_M;
            (
                [d.centre_m[0] - r.max(k), d.centre_m[1] - r.max(k)],
                [d.centre_m[0] + r.max(k), d.centre_m[1] + r.max(k)],
            )
        })
        .collect()
}

/// Furniture in every room, then small objects up to `target_objects`.
fn furnish(
    rng: ChaCha8Rng,
    rooms: &[Room],
    doors: &[Door],
    target_objects: usize,
) -> Vec<SceneObject> {
    let mut builder = Builder {
        rng,
        objects: Vec::new(),
        counters: BTreeMap::new(),
    };
    for room in rooms {
        place_furniture(&mut builder, room, &door_keep_out(doors, room));
    }
    place_small_objects(&mut builder, target_objects);
    builder.objects
}

/// The original layout: two rows of rooms on a hallway.
fn generate_small(config: &GeneratorConfig) -> Scene {
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let target_objects = config
        .target_objects
        .unwrap_or_else(|| rng.random_range(60..=120));

    // Rooms: the five named kinds plus one or two extra bedrooms/bathrooms.
    let mut kinds: Vec<&str> = vec!["kitchen", "living room", "bedroom", "bathroom", "office"];
    let extra = rng.random_range(0..=2);
    for _ in 0..extra {
        kinds.push(
            *["bedroom", "bathroom"]
                .choose(&mut rng)
                .unwrap_or(&"bedroom"),
        );
    }
    kinds.shuffle(&mut rng);
    let n_top = kinds.len().div_ceil(2);
    let n_bottom = kinds.len() - n_top;
    let length_m = (n_top.max(n_bottom) as f64) * rng.random_range(3.6..4.6);
    let depth_bottom = rng.random_range(3.6..4.8);
    let depth_top = rng.random_range(3.6..4.8);
    let hall_width = rng.random_range(1.5..2.0);
    let wall_colour = *["cream", "white", "beige"]
        .choose(&mut rng)
        .unwrap_or(&"white");

    let mut rooms = Vec::new();
    let mut name_counts: BTreeMap<&str, usize> = BTreeMap::new();
    let mut room_name = |kind: &str, total: usize| -> String {
        let n = name_counts.entry(kinds_key(kind)).or_insert(0);
        *n += 1;
        if total > 1 {
            format!("{}_{}", kind.replace(' ', "_"), n)
        } else {
            kind.replace(' ', "_")
        }
    };
    let total_of = |kind: &str| kinds.iter().filter(|k| **k == kind).count();
    let y_hall0 = depth_bottom;
    let y_hall1 = depth_bottom + hall_width;
    let y_top1 = y_hall1 + depth_top;
    let mut rows: Vec<Vec<usize>> = vec![Vec::new(), Vec::new()];
    for (row, (count, y0, y1)) in [(n_bottom, 0.0, y_hall0), (n_top, y_hall1, y_top1)]
        .into_iter()
        .enumerate()
    {
        let widths = split_length(length_m, count, 2.8, &mut rng);
        let mut x = 0.0;
        for w in widths {
            let kind = kinds[rooms.len()];
            let name = room_name(kind, total_of(kind));
            rows[row].push(rooms.len());
            rooms.push(Room {
                name,
                kind: kind.to_owned(),
                min_m: [x, y0],
                max_m: [x + w, y1],
                floor_colour: floor_colour(kind, &mut rng),
            });
            x += w;
        }
    }
    rooms.push(Room {
        name: "hallway".into(),
        kind: "hallway".into(),
        min_m: [0.0, y_hall0],
        max_m: [length_m, y_hall1],
        floor_colour: floor_colour("hallway", &mut rng),
    });
    let hallway = rooms.len() - 1;

    // Walls and doors.
    let mut walls = Vec::new();
    let mut doors = Vec::new();
    // Outer shell.
    wall_line([0.0, 0.0], [length_m, 0.0], &[], wall_colour, &mut walls);
    wall_line(
        [0.0, y_top1],
        [length_m, y_top1],
        &[],
        wall_colour,
        &mut walls,
    );
    wall_line([0.0, 0.0], [0.0, y_top1], &[], wall_colour, &mut walls);
    wall_line(
        [length_m, 0.0],
        [length_m, y_top1],
        &[],
        wall_colour,
        &mut walls,
    );
    // Hallway walls: one door per room.
    for (row, y) in [(0usize, y_hall0), (1usize, y_hall1)] {
        let mut gaps = Vec::new();
        for &ri in &rows[row] {
            let r = &rooms[ri];
            let margin = DOOR_WIDTH_M / 2.0 + 0.35;
            let x = rng.random_range(r.min_m[0] + margin..r.max_m[0] - margin);
            gaps.push(x);
            doors.push(Door {
                centre_m: [x, y],
                width_m: DOOR_WIDTH_M,
                rooms: [r.name.clone(), rooms[hallway].name.clone()],
            });
        }
        wall_line([0.0, y], [length_m, y], &gaps, wall_colour, &mut walls);
    }
    // Partitions between neighbours in a row, sometimes with a door.
    for row in &rows {
        for pair in row.windows(2) {
            let (a, b) = (&rooms[pair[0]], &rooms[pair[1]]);
            let x = a.max_m[0];
            let (y0, y1) = (a.min_m[1], a.max_m[1]);
            let mut gaps = Vec::new();
            if rng.random_bool(0.3) {
                let margin = DOOR_WIDTH_M / 2.0 + 0.35;
                let y = rng.random_range(y0 + margin..y1 - margin);
                gaps.push(y);
                doors.push(Door {
                    centre_m: [x, y],
                    width_m: DOOR_WIDTH_M,
                    rooms: [a.name.clone(), b.name.clone()],
                });
            }
            wall_line([x, y0], [x, y1], &gaps, wall_colour, &mut walls);
        }
    }

    let objects = furnish(rng, &rooms, &doors, target_objects);
    Scene {
        format_version: SCENE_FORMAT_VERSION,
        scene_id: format!("procedural_{:04}", config.seed),
        source: format!("procedural seed {}", config.seed),
        wall_height_m: WALL_HEIGHT_M,
        rooms,
        walls,
        doors,
        objects,
        structure_meshes: vec![],
    }
}

/// One place along a row of a stacked house.
#[derive(Clone, Copy, PartialEq)]
enum Slot {
    Room(&'static str),
    /// A corridor across the row, joining the hallways below and above it.
    Corridor,
}

/// Rows of rooms with hallways between them (medium and large houses).
fn generate_stacked(config: &GeneratorConfig) -> Scene {
    // Its own stream per size: a medium house shares nothing with the small one of the
    // same seed.
    let salt = match config.size {
        HouseSize::Large => 0x1A46_E000_0000_0002,
        _ => 0x3ED1_0300_0000_0001,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed ^ salt);
    let large = config.size == HouseSize::Large;
    let (n_rows, n_rooms, area_range) = if large {
        (3usize, rng.random_range(12..=16usize), (210.0, 390.0))
    } else {
        (2usize, rng.random_range(8..=10usize), (125.0, 195.0))
    };

    // Kinds: the five named ones, then more bedrooms than anything else.
    let mut kinds: Vec<&'static str> =
        vec!["kitchen", "living room", "bedroom", "bathroom", "office"];
    const EXTRA: &[&str] = &["bedroom", "bedroom", "bathroom", "office", "living room"];
    while kinds.len() < n_rooms {
        kinds.push(EXTRA.choose(&mut rng).copied().unwrap_or("bedroom"));
    }
    kinds.shuffle(&mut rng);
    // Rooms per row: the outer rows take the remainder first.
    let mut per_row = vec![n_rooms / n_rows; n_rows];
    let order: Vec<usize> = if n_rows == 3 {
        vec![0, 2, 1]
    } else {
        (0..n_rows).collect()
    };
    for &r in order.iter().take(n_rooms % n_rows) {
        per_row[r] += 1;
    }
    let mut rows: Vec<Vec<Slot>> = Vec::with_capacity(n_rows);
    let mut next_kind = kinds.iter();
    for (r, &count) in per_row.iter().enumerate() {
        let mut row: Vec<Slot> = next_kind
            .by_ref()
            .take(count)
            .copied()
            .map(Slot::Room)
            .collect();
        if r > 0 && r + 1 < n_rows {
            if rng.random_bool(0.5) {
                row.insert(0, Slot::Corridor);
                row.push(Slot::Corridor);
            } else {
                let at = rng.random_range(0..=row.len());
                row.insert(at, Slot::Corridor);
            }
        }
        rows.push(row);
    }
    let depths: Vec<f64> = (0..n_rows).map(|_| rng.random_range(3.4..4.4)).collect();
    let halls: Vec<f64> = (0..n_rows - 1)
        .map(|_| rng.random_range(1.5..1.9))
        .collect();
    let corridor_w = rng.random_range(1.5..1.9);
    let depth_m: f64 = depths.iter().sum::<f64>() + halls.iter().sum::<f64>();
    // Every room at least 3 m wide; then as long as the room count suggests, within the
    // floor-area range.
    let min_length = rows
        .iter()
        .map(|row| {
            row.iter()
                .map(|s| match s {
                    Slot::Room(_) => 3.0,
                    Slot::Corridor => corridor_w,
                })
                .sum::<f64>()
        })
        .fold(0.0, f64::max);
    let widest = per_row.iter().copied().max().unwrap_or(1) as f64;
    let length_m = (widest * rng.random_range(3.2..4.0))
        .max(min_length)
        .max(area_range.0 / depth_m)
        .min(area_range.1 / depth_m)
        .max(min_length);
    let area_m2 = length_m * depth_m;
    let target_objects = config.target_objects.unwrap_or_else(|| {
        (f64::from(rng.random_range(60..=120u32)) * area_m2 / 150.0).round() as usize
    });
    let wall_colour = *["cream", "white", "beige"]
        .choose(&mut rng)
        .unwrap_or(&"white");

    let mut rooms: Vec<Room> = Vec::new();
    let mut name_counts: BTreeMap<&str, usize> = BTreeMap::new();
    let total_of = |kind: &str| kinds.iter().filter(|k| **k == kind).count();
    // Per row: the room indices of its slots and its y range; per hallway: its index.
    let mut row_rooms: Vec<Vec<usize>> = Vec::new();
    let mut row_span: Vec<(f64, f64)> = Vec::new();
    let mut hall_rooms: Vec<usize> = Vec::new();
    let mut y = 0.0;
    let mut corridors = 0usize;
    for (r, row) in rows.iter().enumerate() {
        let (y0, y1) = (y, y + depths[r]);
        let n_corridors = row.iter().filter(|s| **s == Slot::Corridor).count();
        let n_here = row.len() - n_corridors;
        let mut widths = split_length(
            length_m - corridor_w * n_corridors as f64,
            n_here,
            2.8,
            &mut rng,
        )
        .into_iter();
        let mut x = 0.0;
        let mut indices = Vec::new();
        for slot in row {
            let (name, kind, w) = match *slot {
                Slot::Room(kind) => {
                    let n = name_counts.entry(kinds_key(kind)).or_insert(0);
                    *n += 1;
                    let name = if total_of(kind) > 1 {
                        format!("{}_{}", kind.replace(' ', "_"), n)
                    } else {
                        kind.replace(' ', "_")
                    };
                    (name, kind, widths.next().unwrap_or(3.0))
                }
                Slot::Corridor => {
                    corridors += 1;
                    (format!("corridor_{corridors}"), "hallway", corridor_w)
                }
            };
            indices.push(rooms.len());
            rooms.push(Room {
                name,
                kind: kind.to_owned(),
                min_m: [x, y0],
                max_m: [x + w, y1],
                floor_colour: floor_colour(kind, &mut rng),
            });
            x += w;
        }
        // The last slot closes the row exactly (no rounding gap at the outer wall).
        if let Some(&last) = indices.last() {
            rooms[last].max_m[0] = length_m;
        }
        row_rooms.push(indices);
        row_span.push((y0, y1));
        y = y1;
        if r + 1 < n_rows {
            hall_rooms.push(rooms.len());
            rooms.push(Room {
                name: format!("hallway_{}", r + 1),
                kind: "hallway".into(),
                min_m: [0.0, y],
                max_m: [length_m, y + halls[r]],
                floor_colour: floor_colour("hallway", &mut rng),
            });
            y += halls[r];
        }
    }

    let mut walls = Vec::new();
    let mut doors = Vec::new();
    let top = y;
    wall_line([0.0, 0.0], [length_m, 0.0], &[], wall_colour, &mut walls);
    wall_line([0.0, top], [length_m, top], &[], wall_colour, &mut walls);
    wall_line([0.0, 0.0], [0.0, top], &[], wall_colour, &mut walls);
    wall_line(
        [length_m, 0.0],
        [length_m, top],
        &[],
        wall_colour,
        &mut walls,
    );
    // Door gaps per hallway wall: [hallway][0 = its lower wall, 1 = its upper wall].
    let mut gaps: Vec<[Vec<f64>; 2]> = vec![[Vec::new(), Vec::new()]; hall_rooms.len()];
    for (r, indices) in row_rooms.iter().enumerate() {
        for &ri in indices {
            let corridor = rooms[ri].name.starts_with("corridor_");
            // Hallways this room may open onto: the one below (its upper wall is this
            // row's lower edge) and the one above.
            let below = r.checked_sub(1);
            let above = (r < hall_rooms.len()).then_some(r);
            let open: Vec<(usize, usize)> = match (below, above) {
                _ if corridor => below
                    .map(|h| (h, 1))
                    .into_iter()
                    .chain(above.map(|h| (h, 0)))
                    .collect(),
                (Some(b), Some(a)) => match rng.random_range(0..4) {
                    0 => vec![(b, 1), (a, 0)],
                    1 | 2 => vec![(b, 1)],
                    _ => vec![(a, 0)],
                },
                (Some(b), None) => vec![(b, 1)],
                (None, Some(a)) => vec![(a, 0)],
                (None, None) => Vec::new(),
            };
            for (h, side) in open {
                let room = &rooms[ri];
                let x = if corridor {
                    (room.min_m[0] + room.max_m[0]) / 2.0
                } else {
                    let margin = DOOR_WIDTH_M / 2.0 + 0.35;
                    rng.random_range(room.min_m[0] + margin..room.max_m[0] - margin)
                };
                let y = if side == 1 {
                    room.min_m[1]
                } else {
                    room.max_m[1]
                };
                gaps[h][side].push(x);
                doors.push(Door {
                    centre_m: [x, y],
                    width_m: DOOR_WIDTH_M,
                    rooms: [room.name.clone(), rooms[hall_rooms[h]].name.clone()],
                });
            }
        }
    }
    for (h, [lower, upper]) in gaps.iter().enumerate() {
        let hall = &rooms[hall_rooms[h]];
        let (y0, y1) = (hall.min_m[1], hall.max_m[1]);
        wall_line([0.0, y0], [length_m, y0], lower, wall_colour, &mut walls);
        wall_line([0.0, y1], [length_m, y1], upper, wall_colour, &mut walls);
    }
    // Partitions between neighbours in a row, sometimes with a door.
    for (indices, &(y0, y1)) in row_rooms.iter().zip(&row_span) {
        for pair in indices.windows(2) {
            let (a, b) = (&rooms[pair[0]], &rooms[pair[1]]);
            let x = a.max_m[0];
            let mut partition_gaps = Vec::new();
            if rng.random_bool(0.3) {
                let margin = DOOR_WIDTH_M / 2.0 + 0.35;
                let y = rng.random_range(y0 + margin..y1 - margin);
                partition_gaps.push(y);
                doors.push(Door {
                    centre_m: [x, y],
                    width_m: DOOR_WIDTH_M,
                    rooms: [a.name.clone(), b.name.clone()],
                });
            }
            wall_line([x, y0], [x, y1], &partition_gaps, wall_colour, &mut walls);
        }
    }

    let objects = furnish(rng, &rooms, &doors, target_objects);
    let size = config.size.name();
    Scene {
        format_version: SCENE_FORMAT_VERSION,
        scene_id: format!("procedural_{size}_{:04}", config.seed),
        source: format!("procedural {size} seed {}", config.seed),
        wall_height_m: WALL_HEIGHT_M,
        rooms,
        walls,
        doors,
        objects,
        structure_meshes: vec![],
    }
}

fn kinds_key(kind: &str) -> &'static str {
    match kind {
        "kitchen" => "kitchen",
        "living room" => "living room",
        "bedroom" => "bedroom",
        "bathroom" => "bathroom",
        "office" => "office",
        _ => "hallway",
    }
}

fn place_furniture(b: &mut Builder, room: &Room, keep_out: &[([f64; 2], [f64; 2])]) {
    let rect = interior(room);
    let mut placed: Vec<([f64; 2], [f64; 2])> = Vec::new();
    for spec in furniture_for(&room.kind) {
        let count = b.rng.random_range(spec.count.0..=spec.count.1);
        for _ in 0..count {
            for _attempt in 0..40 {
                let scale = b.rng.random_range(0.8..1.25);
                let size = [
                    spec.size_m[0] * scale,
                    spec.size_m[1] * scale,
                    spec.size_m[2] * scale.sqrt(),
                ];
                let Some(shape) = propose(b, spec, size, rect, room) else {
                    break;
                };
                let fp = shape.footprint_aabb();
                let exempt = match spec.placement {
                    Beside(anchor) => b
                        .objects
                        .iter()
                        .rev()
                        .find(|o| o.room == room.name && o.category == anchor)
                        .map(|o| o.shape.footprint_aabb()),
                    _ => None,
                };
                let clear_of_walls = match spec.placement {
                    Centre => {
                        let m = CLEARANCE_M;
                        inside(
                            fp,
                            (
                                [rect.0[0] + m, rect.0[1] + m],
                                [rect.1[0] - m, rect.1[1] - m],
                            ),
                        )
                    }
                    _ => inside(fp, rect),
                };
                let blocked = placed
                    .iter()
                    .filter(|p| Some(**p) != exempt)
                    .any(|p| aabb_overlap(fp, *p, CLEARANCE_M))
                    || exempt.is_some_and(|e| aabb_overlap(fp, e, 0.0))
                    || keep_out.iter().any(|k| aabb_overlap(fp, *k, 0.0));
                if !clear_of_walls || blocked {
                    continue;
                }
                placed.push(fp);
                let id = b.next_id(spec.category);
                let attributes = b.attributes(spec.colours, spec.materials, scale);
                b.objects.push(SceneObject {
                    id,
                    category: spec.category.to_owned(),
                    attributes,
                    room: room.name.clone(),
                    parent: None,
                    shape,
                    mesh: None,
                });
                break;
            }
        }
    }
}

/// A candidate pose for a piece of furniture; `None` if its anchor is missing.
fn propose(
    b: &mut Builder,
    spec: &FurnitureSpec,
    size: [f64; 3],
    rect: ([f64; 2], [f64; 2]),
    room: &Room,
) -> Option<OrientedBox> {
    use std::f64::consts::{FRAC_PI_2, PI};
    let (lo, hi) = rect;
    let rng = &mut b.rng;
    let (w, d) = (size[0], size[1]);
    match spec.placement {
        AgainstWall => {
            // Local +y (depth) points into the room; yaw turns the piece onto a wall.
            let side = rng.random_range(0..4);
            let along = |rng: &mut ChaCha8Rng, a: f64, c: f64| {
                if c - a <= w {
                    (a + c) / 2.0
                } else {
                    rng.random_range(a + w / 2.0..c - w / 2.0)
                }
            };
            let shape = match side {
                0 => {
                    OrientedBox::resting(along(rng, lo[0], hi[0]), lo[1] + d / 2.0, 0.0, size, 0.0)
                }
                1 => OrientedBox::resting(along(rng, lo[0], hi[0]), hi[1] - d / 2.0, 0.0, size, PI),
                2 => OrientedBox::resting(
                    lo[0] + d / 2.0,
                    along(rng, lo[1], hi[1]),
                    0.0,
                    size,
                    -FRAC_PI_2,
                ),
                _ => OrientedBox::resting(
                    hi[0] - d / 2.0,
                    along(rng, lo[1], hi[1]),
                    0.0,
                    size,
                    FRAC_PI_2,
                ),
            };
            Some(shape)
        }
        Centre => {
            let margin = w.max(d) / 2.0 + CLEARANCE_M;
            if hi[0] - lo[0] <= 2.0 * margin || hi[1] - lo[1] <= 2.0 * margin {
                return Some(OrientedBox::resting(
                    (lo[0] + hi[0]) / 2.0,
                    (lo[1] + hi[1]) / 2.0,
                    0.0,
                    size,
                    0.0,
                ));
            }
            let x = rng.random_range(lo[0] + margin..hi[0] - margin);
            let y = rng.random_range(lo[1] + margin..hi[1] - margin);
            let yaw =
                f64::from(rng.random_range(0..2u8)) * FRAC_PI_2 + rng.random_range(-0.15..0.15);
            Some(OrientedBox::resting(x, y, 0.0, size, yaw))
        }
        Beside(anchor) => {
            let anchor = b
                .objects
                .iter()
                .rev()
                .find(|o| o.room == room.name && o.category == anchor)?;
            let a = anchor.shape;
            let (sin, cos) = a.yaw_rad.sin_cos();
            let [hx, hy, _] = a.half_extents_m;
            // Sides of the anchor in its own frame: left, right, front (+y), back (-y).
            let side = rng.random_range(0..4);
            let gap = 0.05;
            let (lx, ly, yaw_off) = match side {
                0 => (
                    -(hx + d / 2.0 + gap),
                    rng.random_range(-hy * 0.5..=hy * 0.5),
                    -FRAC_PI_2,
                ),
                1 => (
                    hx + d / 2.0 + gap,
                    rng.random_range(-hy * 0.5..=hy * 0.5),
                    FRAC_PI_2,
                ),
                2 => (
                    rng.random_range(-hx * 0.5..=hx * 0.5),
                    hy + d / 2.0 + gap,
                    PI,
                ),
                _ => (
                    rng.random_range(-hx * 0.5..=hx * 0.5),
                    -(hy + d / 2.0 + gap),
                    0.0,
                ),
            };
            let x = a.centre_m[0] + cos * lx - sin * ly;
            let y = a.centre_m[1] + sin * lx + cos * ly;
            Some(OrientedBox::resting(x, y, 0.0, size, a.yaw_rad + yaw_off))
        }
    }
}

/// Puts small objects on top of furniture until `target_objects` is reached (or no
/// surface has room left).
fn place_small_objects(b: &mut Builder, target_objects: usize) {
    // Anchored fixtures first: every counter and vanity gets a sink.
    for (category, surface) in ANCHORED {
        let surfaces: Vec<usize> = (0..b.objects.len())
            .filter(|&i| b.objects[i].category == *surface)
            .collect();
        for si in surfaces {
            let spec = sink_spec();
            let _ = place_on(b, &spec, si, category);
        }
    }
    let mut failures = 0;
    while b.objects.len() < target_objects && failures < 4000 {
        let Some(spec) = SMALL.choose(&mut b.rng) else {
            return;
        };
        let surfaces: Vec<usize> = (0..b.objects.len())
            .filter(|&i| {
                b.objects[i].parent.is_none()
                    && spec.surfaces.contains(&b.objects[i].category.as_str())
            })
            .collect();
        let Some(&si) = surfaces.choose(&mut b.rng) else {
            failures += 1;
            continue;
        };
        if !place_on(b, spec, si, spec.category) {
            failures += 1;
        }
    }
}

fn place_on(b: &mut Builder, spec: &SmallSpec, surface_index: usize, category: &str) -> bool {
    let surface = b.objects[surface_index].clone();
    let [hx, hy, _] = surface.shape.half_extents_m;
    let scale = b.rng.random_range(0.8..1.25);
    let size = spec.size_m.map(|v| v * scale);
    if size[0] / 2.0 > hx || size[1] / 2.0 > hy {
        return false;
    }
    let siblings: Vec<OrientedBox> = b
        .objects
        .iter()
        .filter(|o| o.parent.as_deref() == Some(surface.id.as_str()))
        .map(|o| o.shape)
        .collect();
    for _ in 0..12 {
        let lx = b
            .rng
            .random_range(-(hx - size[0] / 2.0)..=(hx - size[0] / 2.0));
        let ly = b
            .rng
            .random_range(-(hy - size[1] / 2.0)..=(hy - size[1] / 2.0));
        let (sin, cos) = surface.shape.yaw_rad.sin_cos();
        let x = surface.shape.centre_m[0] + cos * lx - sin * ly;
        let y = surface.shape.centre_m[1] + sin * lx + cos * ly;
        let yaw = surface.shape.yaw_rad
            + if category == "tv" || category == "monitor" {
                0.0
            } else {
                b.rng.random_range(-0.6..0.6)
            };
        let shape = OrientedBox::resting(x, y, surface.shape.z_max_m(), size, yaw);
        let fp = shape.footprint_aabb();
        if siblings
            .iter()
            .any(|s| aabb_overlap(fp, s.footprint_aabb(), 0.03))
        {
            continue;
        }
        let id = b.next_id(category);
        let attributes = b.attributes(spec.colours, spec.materials, scale);
        b.objects.push(SceneObject {
            id,
            category: category.to_owned(),
            attributes,
            room: surface.room.clone(),
            parent: Some(surface.id.clone()),
            shape,
            mesh: None,
        });
        return true;
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_house_and_houses_are_valid() {
        let a = generate_house(&GeneratorConfig {
            seed: 11,
            target_objects: None,
            ..Default::default()
        });
        let b = generate_house(&GeneratorConfig {
            seed: 11,
            target_objects: None,
            ..Default::default()
        });
        assert_eq!(a, b);
        let c = generate_house(&GeneratorConfig {
            seed: 12,
            target_objects: None,
            ..Default::default()
        });
        assert_ne!(a, c);
        for seed in 0..20 {
            let scene = generate_house(&GeneratorConfig {
                seed,
                target_objects: None,
                ..Default::default()
            });
            scene.validate().expect("generated scenes validate");
            assert!(
                (50..=150).contains(&scene.objects.len()),
                "seed {seed}: {} objects",
                scene.objects.len()
            );
            for kind in [
                "kitchen",
                "living room",
                "bedroom",
                "bathroom",
                "office",
                "hallway",
            ] {
                assert!(
                    scene.rooms.iter().any(|r| r.kind == kind),
                    "seed {seed}: no {kind}"
                );
            }
            // Small objects rest exactly on their parent's top.
            for o in scene.objects.iter().filter(|o| o.parent.is_some()) {
                let parent = scene
                    .object(o.parent.as_deref().unwrap_or_default())
                    .expect("parent exists");
                assert!((o.shape.z_min_m() - parent.shape.z_max_m()).abs() < 1e-9);
            }
        }
    }

    /// FNV-1a over a scene's JSON: a compact fingerprint of every number and name.
    fn fingerprint(scene: &Scene) -> u64 {
        scene
            .to_json()
            .bytes()
            .fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
                (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
            })
    }

    /// The default (small) house must stay bit-for-bit what it was before house sizes
    /// existed: every seeded run and every stored result depends on it. The fingerprints
    /// were taken from the generator before `HouseSize` was added.
    #[test]
    fn small_houses_are_unchanged() {
        let mut configs: Vec<GeneratorConfig> = (0..8)
            .map(|seed| GeneratorConfig {
                seed,
                ..GeneratorConfig::default()
            })
            .collect();
        configs.push(GeneratorConfig {
            seed: 1,
            target_objects: Some(150),
            ..GeneratorConfig::default()
        });
        let got: Vec<u64> = configs
            .iter()
            .map(|c| fingerprint(&generate_house(c)))
            .collect();
        assert_eq!(got, EXPECTED_SMALL);
    }

    const EXPECTED_SMALL: [u64; 9] = [
        0xa635_cad2_59e0_4d14,
        0xe1e4_a52e_28e9_5471,
        0x212d_b7a9_1ae4_d5a0,
        0x9f01_d9ec_bcab_78fd,
        0x408c_44cb_fa3d_89e1,
        0xd719_d93c_4a85_97d1,
        0x7cef_cf26_b779_17c4,
        0xb3b3_df79_8070_0dad,
        0xa2d2_4aca_61f5_bd8b,
    ];

    fn floor_area_m2(scene: &Scene) -> f64 {
        scene
            .rooms
            .iter()
            .map(|r| (r.max_m[0] - r.min_m[0]) * (r.max_m[1] - r.min_m[1]))
            .sum()
    }

    /// Rooms of `scene` with no navigable cell reachable from the first hallway's.
    fn unreachable_rooms(scene: &Scene) -> Vec<String> {
        let nav = crate::navgrid::NavGrid::build(scene, &crate::body::BodyConfig::default())
            .expect("navigable grid");
        let cells: Vec<_> = nav.navigable_cells().collect();
        let in_room = |room: &Room| {
            cells
                .iter()
                .copied()
                .filter(|&c| room.contains(nav.cell_centre(c)))
                .collect::<Vec<_>>()
        };
        let hallway = scene
            .rooms
            .iter()
            .find(|r| r.kind == "hallway")
            .expect("a hallway");
        let Some(&start) = in_room(hallway).first() else {
            return vec![hallway.name.clone()];
        };
        let reach = cgfm_core::geodesic_from(nav.mask(), start);
        scene
            .rooms
            .iter()
            .filter(|room| !in_room(room).iter().any(|&c| reach.is_reachable(c)))
            .map(|room| room.name.clone())
            .collect()
    }

    #[test]
    fn house_sizes_have_their_room_counts_areas_and_connected_floors() {
        for (size, rooms, area, corridors) in [
            (HouseSize::Medium, 8..=11, 120.0..=200.0, 1..=1),
            (HouseSize::Large, 12..=20, 200.0..=400.0, 3..=4),
        ] {
            let mut objects_per_m2 = Vec::new();
            for seed in 0..10 {
                let config = GeneratorConfig {
                    seed,
                    size,
                    ..GeneratorConfig::default()
                };
                let scene = generate_house(&config);
                let what = format!("{} seed {seed}", size.name());
                scene.validate().expect("generated scenes validate");
                assert_eq!(scene, generate_house(&config), "{what}: deterministic");
                assert!(
                    rooms.contains(&scene.rooms.len()),
                    "{what}: {} rooms",
                    scene.rooms.len()
                );
                let halls = scene.rooms.iter().filter(|r| r.kind == "hallway").count();
                assert!(corridors.contains(&halls), "{what}: {halls} hallways");
                // Without hallways and corridors, still in range.
                assert!(rooms.contains(&(scene.rooms.len() - halls)), "{what}");
                let a = floor_area_m2(&scene);
                assert!(area.contains(&a), "{what}: {a:.0} m²");
                for kind in ["kitchen", "living room", "bedroom", "bathroom", "office"] {
                    assert!(
                        scene.rooms.iter().any(|r| r.kind == kind),
                        "{what}: no {kind}"
                    );
                }
                // Every room has a door, and every room's floor is reachable.
                for room in &scene.rooms {
                    assert!(
                        scene.doors.iter().any(|d| d.rooms.contains(&room.name)),
                        "{what}: {} has no door",
                        room.name
                    );
                }
                assert_eq!(unreachable_rooms(&scene), Vec::<String>::new(), "{what}");
                for o in scene.objects.iter().filter(|o| o.parent.is_some()) {
                    let parent = scene
                        .object(o.parent.as_deref().unwrap_or_default())
                        .expect("parent exists");
                    assert!((o.shape.z_min_m() - parent.shape.z_max_m()).abs() < 1e-9);
                }
                objects_per_m2.push(scene.objects.len() as f64 / a);
            }
            // The object count follows the floor: about as dense as a small house's
            // 60–120 objects on ~150 m².
            let mean = objects_per_m2.iter().sum::<f64>() / objects_per_m2.len() as f64;
            assert!(
                (0.4..=0.9).contains(&mean),
                "{}: {mean:.2} objects/m²",
                size.name()
            );
        }
    }

    #[test]
    fn small_houses_are_connected_too() {
        for seed in 0..10 {
            let scene = generate_house(&GeneratorConfig {
                seed,
                ..GeneratorConfig::default()
            });
            assert_eq!(
                unreachable_rooms(&scene),
                Vec::<String>::new(),
                "seed {seed}"
            );
        }
    }

    #[test]
    fn episodes_generate_on_every_size() {
        for size in HouseSize::ALL {
            let scene = generate_house(&GeneratorConfig {
                seed: 4,
                size,
                ..GeneratorConfig::default()
            });
            let config = crate::episode::EpisodeConfig {
                seed: 4,
                subtasks: (3, 3),
                ..crate::episode::EpisodeConfig::default()
            };
            let episodes = crate::episode::generate_episodes(&scene, 1, &config)
                .unwrap_or_else(|e| panic!("{}: {e}", size.name()));
            assert_eq!(episodes[0].tasks.len(), 3, "{}", size.name());
        }
        assert_eq!(HouseSize::from_name("large"), Some(HouseSize::Large));
        assert_eq!(HouseSize::from_name("huge"), None);
        assert_eq!(HouseSize::default(), HouseSize::Small);
    }

    #[test]
    fn dense_house_reaches_150_objects() {
        let scene = generate_house(&GeneratorConfig {
            seed: 1,
            target_objects: Some(150),
            ..Default::default()
        });
        assert!(scene.objects.len() >= 140, "{}", scene.objects.len());
    }
}
