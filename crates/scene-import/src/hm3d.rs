//! HM3D (Habitat-Matterport 3D, v0.2 with semantics) into a scene (`cgfm scene
//! import-hm3d`): the `*.semantic.glb` mesh split by its per-vertex colours into one mesh
//! object per annotated instance, joined to `*.semantic.txt` (`id,HEX,"category",region`
//! after the header line) for ids, categories and regions; structure categories (walls,
//! floors, ceilings, frames, unannotated black) become structure meshes. The
//! `*.basis.glb` is read for its extent only (a check that the two files belong
//! together): the semantic mesh is the same surface, and using both would put two
//! coincident surfaces everywhere (depth ties, labels flickering between an object and
//! the wall behind it). Basis Universal textures are not decoded: palette colours.
//!
//! One storey per scene: the simulator is a floor plan with its floor at z = 0, so the
//! importer puts one floor height (habitat y, default: the largest level of upward
//! floor triangles) at z = 0, drops what lies below it or at the next storey and above,
//! and writes the height into the scene's `source` (`habitat_floor_y_m=…`), where the
//! GOAT-Bench importer reads it back.
//!
//! Speed: millions of triangles, so no allocation per triangle: triangles are bucketed
//! by instance with a counting sort and each instance's vertices compacted through one
//! shared remap table.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use cgfm_sim::colour::PALETTE;
use cgfm_sim::scene::{
    Attributes, MeshData, MeshPose, MeshShape, MeshSource, OrientedBox, Room, SCENE_FORMAT_VERSION,
    Scene, SceneObject, StructureMesh,
};
use gltf::mesh::Mode;

use crate::error::MeshImportError;
use crate::gltf_model::{mesh_nodes, open_document, transform};
use crate::model::{bounds, triangle_normal};

/// The header habitat-sim requires on the first line of a `*.semantic.txt`
/// (`SemanticScene::loadHM3DHouse`).
pub const TXT_HEADER: &str = "HM3D Semantic Annotations";
/// Categories that are part of the building, never goals (lower case, exact).
pub const STRUCTURE_CATEGORIES: &[&str] = &[
    "wall",
    "floor",
    "ceiling",
    "door frame",
    "doorframe",
    "window frame",
    "frame",
    "beam",
    "column",
    "pillar",
    "baseboard",
    "unknown",
];
/// The key of the floor height in a scene's `source`.
pub const FLOOR_Y_KEY: &str = "habitat_floor_y_m=";
/// Triangles whose centre lies this far below the floor belong to a lower storey.
const BELOW_FLOOR_M: f64 = 0.3;
/// A level of upward triangles this far above the floor is the next storey's floor.
const MIN_STOREY_M: f64 = 1.8;
/// Height bins of the floor-level histogram.
const LEVEL_BIN_M: f64 = 0.05;
/// A level counts as a floor if it holds this share of the largest level's area.
const LEVEL_SHARE: f64 = 0.1;
/// The basis and the semantic mesh must agree on their extent within this.
const EXTENT_TOLERANCE_M: f64 = 0.5;

/// One line of a `*.semantic.txt`.
#[derive(Clone, Debug, PartialEq)]
pub struct Annotation {
    pub id: u32,
    pub rgb: [u8; 3],
    /// As annotated (case and spacing kept): habitat names instances
    /// `<category>_<id>` from it, and GOAT-Bench's object ids are those names.
    pub category: String,
    /// -1: no region.
    pub region: i32,
}

impl Annotation {
    /// The instance's object id: habitat-sim's instance name, which GOAT-Bench uses.
    pub fn object_id(&self) -> String {
        format!("{}_{}", self.category, self.id)
    }

    fn category_key(&self) -> String {
        self.category.trim().to_lowercase()
    }

    pub fn is_structure(&self) -> bool {
        STRUCTURE_CATEGORIES.contains(&self.category_key().as_str())
    }
}

/// Parses a `*.semantic.txt`. Lines: `ID,HEX,"CATEGORY",REGION` (the category may hold
/// commas, so it is taken between the first and the last double quote, as habitat-sim
/// does); `HEX` is six hex digits, optionally `0x`-prefixed. Errors name the line.
pub fn parse_semantic_txt(file: &str, text: &str) -> Result<Vec<Annotation>, MeshImportError> {
    let mut lines = text.lines().enumerate();
    let header = lines.next().map(|(_, l)| l).unwrap_or("");
    if !header.contains(TXT_HEADER) {
        return Err(MeshImportError::bad(
            file,
            format!("line 1: expected the header '{TXT_HEADER}', got '{header}'"),
        ));
    }
    let mut out = Vec::new();
    let mut ids = HashMap::new();
    let mut colours = HashMap::new();
    for (n, line) in lines {
        if line.trim().is_empty() {
            continue;
        }
        let a = parse_txt_line(line)
            .map_err(|what| MeshImportError::bad(file, format!("line {}: {what}", n + 1)))?;
        if let Some(first) = ids.insert(a.id, n + 1) {
            return Err(MeshImportError::bad(
                file,
                format!(
                    "line {}: id {} is already used on line {first}",
                    n + 1,
                    a.id
                ),
            ));
        }
        if let Some(first) = colours.insert(a.rgb, n + 1) {
            return Err(MeshImportError::bad(
                file,
                format!(
                    "line {}: colour {} is already used on line {first}",
                    n + 1,
                    hex(a.rgb)
                ),
            ));
        }
        out.push(a);
    }
    Ok(out)
}

fn hex(rgb: [u8; 3]) -> String {
    format!("#{:02X}{:02X}{:02X}", rgb[0], rgb[1], rgb[2])
}

fn parse_txt_line(line: &str) -> Result<Annotation, String> {
    let expected = || format!("expected ID,HEX,\"CATEGORY\",REGION, got '{line}'");
    let (Some(open), Some(close)) = (line.find('"'), line.rfind('"')) else {
        return Err(expected());
    };
    if close <= open {
        return Err(expected());
    }
    let head: Vec<&str> = line[..open].split(',').map(str::trim).collect();
    let [id, colour, ""] = head.as_slice() else {
        return Err(expected());
    };
    let category = line[open + 1..close].to_owned();
    let region = line[close + 1..]
        .trim()
        .strip_prefix(',')
        .ok_or_else(expected)?
        .trim();
    let id: u32 = id
        .parse()
        .map_err(|_| format!("id '{id}' is not a non-negative integer"))?;
    let digits = colour.strip_prefix("0x").unwrap_or(colour);
    let value = u32::from_str_radix(digits, 16)
        .ok()
        .filter(|_| digits.len() == 6)
        .ok_or_else(|| format!("colour '{colour}' is not six hex digits"))?;
    let region: i32 = region
        .parse()
        .map_err(|_| format!("region '{region}' is not an integer"))?;
    if category.trim().is_empty() {
        return Err("empty category".into());
    }
    Ok(Annotation {
        id,
        rgb: [(value >> 16) as u8, (value >> 8) as u8, value as u8],
        category,
        region,
    })
}

/// A whole mesh as one triangle soup (world frame, z up), with a colour per vertex.
#[derive(Clone, Debug, Default)]
pub struct ColouredSoup {
    pub vertices: Vec<[f32; 3]>,
    pub colours: Vec<[u8; 3]>,
    pub triangles: Vec<[u32; 3]>,
}

/// Reads every triangle primitive of a GLB/glTF with node transforms, y-up → z-up.
/// `colours`: read `COLOR_0` (refused where missing); else colours are left empty.
pub fn read_soup(
    file: &str,
    bytes: &[u8],
    dir: &Path,
    colours: bool,
) -> Result<ColouredSoup, MeshImportError> {
    let bad = |what: String| MeshImportError::bad(file, what);
    let (gltf, buffers) = open_document(file, bytes, dir)?;
    let mut soup = ColouredSoup::default();
    for (node, world) in mesh_nodes(file, &gltf)? {
        let Some(mesh) = node.mesh() else { continue };
        for primitive in mesh.primitives() {
            let what = format!("node {} primitive {}", node.index(), primitive.index());
            if primitive.mode() != Mode::Triangles {
                return Err(bad(format!(
                    "{what}: mode {:?} is not supported (triangles only)",
                    primitive.mode()
                )));
            }
            let reader = primitive.reader(|b| buffers.get(b.index()).map(Vec::as_slice));
            let base = soup.vertices.len();
            let positions = reader
                .read_positions()
                .ok_or_else(|| bad(format!("{what}: no readable POSITION")))?;
            for (i, p) in positions.enumerate() {
                if p.iter().any(|c| !c.is_finite()) {
                    return Err(bad(format!("{what}: vertex {i} is not finite: {p:?}")));
                }
                let [x, y, z] = transform(&world, p);
                soup.vertices.push([x, -z, y]);
            }
            let count = soup.vertices.len() - base;
            if colours {
                let read = reader
                    .read_colors(0)
                    .ok_or_else(|| bad(format!("{what}: no COLOR_0 (per-vertex colours)")))?;
                soup.colours.extend(read.into_rgb_u8());
                if soup.colours.len() != soup.vertices.len() {
                    return Err(bad(format!(
                        "{what}: COLOR_0 has {} entries for {count} vertices",
                        soup.colours.len() + count - soup.vertices.len()
                    )));
                }
            }
            let start = soup.triangles.len();
            let base = base as u32;
            match reader.read_indices() {
                Some(ix) => {
                    let mut ix = ix.into_u32();
                    while let Some(a) = ix.next() {
                        let (Some(b), Some(c)) = (ix.next(), ix.next()) else {
                            return Err(bad(format!("{what}: indices are not whole triangles")));
                        };
                        soup.triangles.push([base + a, base + b, base + c]);
                    }
                }
                None => {
                    if !count.is_multiple_of(3) {
                        return Err(bad(format!(
                            "{what}: {count} vertices are not whole triangles"
                        )));
                    }
                    let n = count as u32;
                    soup.triangles.extend(
                        (0..n / 3).map(|t| [base + 3 * t, base + 3 * t + 1, base + 3 * t + 2]),
                    );
                }
            }
            let limit = soup.vertices.len() as u32;
            if let Some(t) = soup.triangles[start..]
                .iter()
                .position(|t| t.iter().any(|&k| k >= limit))
            {
                return Err(bad(format!(
                    "{what}: triangle {t} indexes past the {count} vertices"
                )));
            }
        }
    }
    if soup.triangles.is_empty() {
        return Err(bad("has 0 triangles".into()));
    }
    Ok(soup)
}

/// What `import-hm3d` is given besides the files.
#[derive(Clone, Debug, Default)]
pub struct Hm3dOptions {
    pub scene_id: String,
    /// The storey's floor height (habitat y); default: estimated.
    pub floor_y_m: Option<f64>,
    /// Treat vertex colours the txt does not list as unannotated surface instead of
    /// refusing the file (habitat-sim gives them fresh ids and reports them).
    pub unlisted_as_unannotated: bool,
}

/// The imported scene and what the import left out.
#[derive(Clone, Debug)]
pub struct Hm3dImport {
    pub scene: Scene,
    pub floor_y_m: f64,
    /// Where the storey was cut off above (habitat y), if another storey lies above.
    pub top_y_m: Option<f64>,
    /// Annotated instances without triangles on this storey.
    pub instances_elsewhere: usize,
    /// Triangles dropped for lying on other storeys.
    pub triangles_elsewhere: usize,
    /// Triangles whose colour the txt does not list (only with
    /// `unlisted_as_unannotated`).
    pub unlisted_triangles: usize,
    /// A warning when the basis and the semantic mesh disagree on their extent.
    pub extent_warning: Option<String>,
}

/// Reads the three files of an HM3D scene and builds the scene.
pub fn read_hm3d(
    basis: &Path,
    semantic: &Path,
    txt: &Path,
    options: &Hm3dOptions,
) -> Result<Hm3dImport, MeshImportError> {
    let read = |path: &Path| {
        std::fs::read(path).map_err(|source| MeshImportError::Io {
            file: path.display().to_string(),
            source,
        })
    };
    let dir = |path: &Path| path.parent().unwrap_or(Path::new(".")).to_path_buf();
    let txt_file = txt.display().to_string();
    let text = String::from_utf8(read(txt)?)
        .map_err(|_| MeshImportError::bad(&txt_file, "is not UTF-8 text"))?;
    let annotations = parse_semantic_txt(&txt_file, &text)?;
    let semantic_file = semantic.display().to_string();
    let soup = read_soup(&semantic_file, &read(semantic)?, &dir(semantic), true)?;
    let basis_file = basis.display().to_string();
    let shell = read_soup(&basis_file, &read(basis)?, &dir(basis), false)?;
    let mut import = hm3d_scene(&semantic_file, &soup, &annotations, options)?;
    import.extent_warning = extent_mismatch(&shell, &soup).map(|d| {
        format!(
            "{basis_file} and {semantic_file} differ in extent by {d:.2} m: are they the same scene?"
        )
    });
    Ok(import)
}

/// The largest difference between the two meshes' bounds, if over the tolerance.
fn extent_mismatch(a: &ColouredSoup, b: &ColouredSoup) -> Option<f64> {
    let (alo, ahi) = bounds(a.vertices.iter().copied());
    let (blo, bhi) = bounds(b.vertices.iter().copied());
    let d = (0..3)
        .map(|k| (alo[k] - blo[k]).abs().max((ahi[k] - bhi[k]).abs()))
        .fold(0.0, f64::max);
    (d > EXTENT_TOLERANCE_M).then_some(d)
}

/// Instance index of triangles whose colour is black and not in the txt: HM3D leaves
/// unannotated surface black (habitat-sim's instance 0, "Unknown").
const UNANNOTATED: u32 = u32::MAX;

/// Each triangle's instance (index into `annotations`, or `UNANNOTATED`), by the
/// colour of its first vertex, and how many had a colour the txt does not list (refused
/// unless `unlisted_ok`).
fn triangle_instances(
    file: &str,
    soup: &ColouredSoup,
    annotations: &[Annotation],
    unlisted_ok: bool,
) -> Result<(Vec<u32>, usize), MeshImportError> {
    let by_colour: HashMap<[u8; 3], u32> = annotations
        .iter()
        .enumerate()
        .map(|(i, a)| (a.rgb, i as u32))
        .collect();
    let mut out = Vec::with_capacity(soup.triangles.len());
    let mut unlisted = 0;
    for (t, tri) in soup.triangles.iter().enumerate() {
        let rgb = soup.colours[tri[0] as usize];
        match by_colour.get(&rgb) {
            Some(&i) => out.push(i),
            None if rgb == [0, 0, 0] => out.push(UNANNOTATED),
            None if unlisted_ok => {
                unlisted += 1;
                out.push(UNANNOTATED);
            }
            None => {
                return Err(MeshImportError::bad(
                    file,
                    format!(
                        "triangle {t} (vertex {}) has colour {}, which the semantic txt does not list",
                        tri[0],
                        hex(rgb)
                    ),
                ));
            }
        }
    }
    Ok((out, unlisted))
}

/// Twice the area and the unit normal's z of a triangle, and its centre's z.
fn triangle_shape(soup: &ColouredSoup, t: &[u32; 3]) -> (f64, f64, f64) {
    let [a, b, c] = t.map(|i| soup.vertices[i as usize].map(f64::from));
    let n = triangle_normal(a, b, c);
    let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
    let nz = if len > 0.0 { n[2] / len } else { 0.0 };
    (len, nz, (a[2] + b[2] + c[2]) / 3.0)
}

/// Horizontal-surface area per height bin (of floor instances if there are any, else of
/// every upward triangle): the storeys' floor levels.
fn floor_levels(
    soup: &ColouredSoup,
    instances: &[u32],
    annotations: &[Annotation],
) -> Vec<(f64, f64)> {
    let is_floor = |i: u32| {
        annotations
            .get(i as usize)
            .is_some_and(|a| a.category_key() == "floor")
    };
    let any_floor = instances.iter().any(|&i| is_floor(i));
    let mut bins: BTreeMap<i64, (f64, f64)> = BTreeMap::new();
    for (t, &i) in soup.triangles.iter().zip(instances) {
        if any_floor && !is_floor(i) {
            continue;
        }
        let (area2, nz, z) = triangle_shape(soup, t);
        if nz < 0.9 {
            continue;
        }
        let e = bins.entry((z / LEVEL_BIN_M).floor() as i64).or_default();
        e.0 += area2;
        e.1 += area2 * z;
    }
    bins.values()
        .filter(|(a, _)| *a > 0.0)
        .map(|&(a, az)| (az / a, a / 2.0))
        .collect()
}

/// Palette colour of a category: fixed for the building's parts, else a stable hash
/// (textures are not read, so this only tells instances apart).
fn category_colour(category: &str) -> &'static str {
    match category {
        "wall" | "ceiling" => "white",
        "floor" => "tan",
        "unannotated" | "unknown" => "grey",
        _ => {
            let h = category.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
                (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
            });
            PALETTE[(h % PALETTE.len() as u64) as usize].0
        }
    }
}

/// A room kind guessed from the categories in a region (HM3D names no rooms).
fn room_kind<'a>(categories: impl Iterator<Item = &'a str>) -> &'static str {
    let rules: [(&str, &[&str]); 6] = [
        ("bathroom", &["toilet", "shower", "bathtub"]),
        (
            "kitchen",
            &[
                "stove",
                "oven",
                "refrigerator",
                "kitchen cabinet",
                "dishwasher",
            ],
        ),
        ("bedroom", &["bed"]),
        ("dining room", &["dining table"]),
        ("living room", &["sofa", "couch", "tv", "fireplace"]),
        ("office", &["desk"]),
    ];
    let present: Vec<&str> = categories.collect();
    rules
        .iter()
        .find(|(_, words)| words.iter().any(|w| present.contains(w)))
        .map_or("unknown", |(kind, _)| kind)
}

/// Triangles of one instance compacted into a mesh (shared `remap`, reset after use).
fn compact(soup: &ColouredSoup, tris: &[u32], lift: f32, remap: &mut [u32]) -> MeshData {
    let mut vertices = Vec::new();
    let mut triangles = Vec::with_capacity(tris.len());
    let mut used = Vec::new();
    for &t in tris {
        let tri = soup.triangles[t as usize].map(|i| {
            let slot = &mut remap[i as usize];
            if *slot == u32::MAX {
                *slot = vertices.len() as u32;
                let v = soup.vertices[i as usize];
                vertices.push([v[0], v[1], v[2] - lift]);
                used.push(i);
            }
            *slot
        });
        triangles.push(tri);
    }
    for i in used {
        remap[i as usize] = u32::MAX;
    }
    MeshData {
        vertices,
        triangles,
        triangle_rgb: Vec::new(),
    }
}

/// The storey's floor height (habitat y) and the next storey's floor level above it.
fn storey(
    file: &str,
    levels: &[(f64, f64)],
    floor_y_m: Option<f64>,
) -> Result<(f64, Option<f64>), MeshImportError> {
    let floor_y = match floor_y_m {
        Some(y) if y.is_finite() => y,
        Some(y) => {
            return Err(MeshImportError::bad(
                file,
                format!("floor height {y} is not finite"),
            ));
        }
        None => levels
            .iter()
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .map(|l| l.0)
            .ok_or_else(|| {
                MeshImportError::bad(
                    file,
                    "has no upward-facing floor triangles to find the floor",
                )
            })?,
    };
    let largest = levels.iter().map(|l| l.1).fold(0.0, f64::max);
    let top_y = levels
        .iter()
        .filter(|l| l.0 > floor_y + MIN_STOREY_M && l.1 >= LEVEL_SHARE * largest)
        .map(|l| l.0)
        .reduce(f64::min);
    Ok((floor_y, top_y))
}

/// The storey's triangles bucketed by instance slot (annotation index; the last slot is
/// unannotated surface): a counting sort, no allocation per triangle.
struct Buckets {
    start: Vec<u32>,
    order: Vec<u32>,
    /// Triangles left out (other storeys).
    elsewhere: usize,
}

impl Buckets {
    fn new(soup: &ColouredSoup, slots: &[u32], n_slots: usize, band: (f64, f64)) -> Self {
        let mut start = vec![0u32; n_slots + 1];
        let mut keep = vec![false; soup.triangles.len()];
        let mut elsewhere = 0usize;
        for (t, tri) in soup.triangles.iter().enumerate() {
            let z = triangle_shape(soup, tri).2;
            if z < band.0 || z > band.1 {
                elsewhere += 1;
                continue;
            }
            keep[t] = true;
            start[slots[t] as usize + 1] += 1;
        }
        for k in 1..start.len() {
            start[k] += start[k - 1];
        }
        let mut order = vec![0u32; start[n_slots] as usize];
        let mut next = start.clone();
        for (t, &kept) in keep.iter().enumerate() {
            if kept {
                let s = slots[t] as usize;
                order[next[s] as usize] = t as u32;
                next[s] += 1;
            }
        }
        Self {
            start,
            order,
            elsewhere,
        }
    }

    fn of(&self, slot: usize) -> &[u32] {
        &self.order[self.start[slot] as usize..self.start[slot + 1] as usize]
    }
}

/// The corners of triangles.
fn corners<'a>(soup: &'a ColouredSoup, tris: &'a [u32]) -> impl Iterator<Item = [f32; 3]> + 'a {
    tris.iter()
        .flat_map(|&t| soup.triangles[t as usize].map(|i| soup.vertices[i as usize]))
}

/// A region's floor-plan footprint and the categories in it.
struct Region {
    lo: [f64; 2],
    hi: [f64; 2],
    categories: Vec<String>,
}

/// One room per region: the footprint of its objects' and floors' triangles in the
/// storey's lower part (a slab's underside is no room of this storey).
fn region_rooms(
    soup: &ColouredSoup,
    annotations: &[Annotation],
    buckets: &Buckets,
    floor_y: f64,
) -> Vec<Room> {
    let mut regions: BTreeMap<i32, Region> = BTreeMap::new();
    for (s, a) in annotations.iter().enumerate() {
        let key = a.category_key();
        if a.region < 0 || (a.is_structure() && key != "floor") {
            continue;
        }
        let low: Vec<u32> = buckets
            .of(s)
            .iter()
            .copied()
            .filter(|&t| {
                triangle_shape(soup, &soup.triangles[t as usize]).2 < floor_y + MIN_STOREY_M
            })
            .collect();
        if low.is_empty() {
            continue;
        }
        let (lo, hi) = bounds(corners(soup, &low));
        let r = regions.entry(a.region).or_insert(Region {
            lo: [f64::INFINITY; 2],
            hi: [f64::NEG_INFINITY; 2],
            categories: Vec::new(),
        });
        for k in 0..2 {
            r.lo[k] = r.lo[k].min(lo[k]);
            r.hi[k] = r.hi[k].max(hi[k]);
        }
        r.categories.push(key);
    }
    regions
        .into_iter()
        .filter(|(_, r)| r.hi[0] - r.lo[0] > 0.05 && r.hi[1] - r.lo[1] > 0.05)
        .map(|(id, r)| Room {
            name: format!("region_{id}"),
            kind: room_kind(r.categories.iter().map(String::as_str)).into(),
            min_m: r.lo,
            max_m: r.hi,
            floor_colour: "tan".into(),
        })
        .collect()
}

/// A mesh object of one instance: its triangles, their bounds as its box, its region's
/// room (else the room holding its centre).
fn instance_object(a: &Annotation, mesh: MeshData, rooms: &[Room]) -> SceneObject {
    let (lo, hi) = bounds(mesh.vertices.iter().copied());
    let centre = [0, 1, 2].map(|k| (lo[k] + hi[k]) / 2.0);
    let region = format!("region_{}", a.region);
    let room = if rooms.iter().any(|r| r.name == region) {
        region
    } else {
        rooms
            .iter()
            .find(|r| r.contains([centre[0], centre[1]]))
            .map_or_else(|| "building".to_owned(), |r| r.name.clone())
    };
    let key = a.category_key();
    SceneObject {
        id: a.object_id(),
        attributes: Attributes {
            colour: category_colour(&key).into(),
            material: None,
            size: None,
        },
        category: key,
        room,
        parent: None,
        shape: OrientedBox {
            centre_m: centre,
            half_extents_m: [0, 1, 2].map(|k| ((hi[k] - lo[k]) / 2.0).max(0.005)),
            yaw_rad: 0.0,
        },
        mesh: Some(MeshShape {
            source: MeshSource::Inline(mesh),
            pose: MeshPose::default(),
        }),
    }
}

/// Builds the scene from the semantic mesh and the annotations.
pub fn hm3d_scene(
    file: &str,
    soup: &ColouredSoup,
    annotations: &[Annotation],
    options: &Hm3dOptions,
) -> Result<Hm3dImport, MeshImportError> {
    let (instances, unlisted_triangles) =
        triangle_instances(file, soup, annotations, options.unlisted_as_unannotated)?;
    let levels = floor_levels(soup, &instances, annotations);
    let (floor_y, top_y) = storey(file, &levels, options.floor_y_m)?;
    let unannotated = annotations.len();
    let slots: Vec<u32> = instances
        .iter()
        .map(|&i| {
            if i == UNANNOTATED {
                unannotated as u32
            } else {
                i
            }
        })
        .collect();
    let band = (
        floor_y - BELOW_FLOOR_M,
        top_y.map_or(f64::INFINITY, |top| top - LEVEL_BIN_M),
    );
    let buckets = Buckets::new(soup, &slots, unannotated + 1, band);
    if buckets.order.is_empty() {
        return Err(MeshImportError::bad(
            file,
            format!("has no triangles on the storey at habitat y = {floor_y:.2} m"),
        ));
    }
    let (all_lo, all_hi) = bounds(corners(soup, &buckets.order));
    let mut rooms = region_rooms(soup, annotations, &buckets, floor_y);
    // Last, so regions win in `room_at`: the whole storey, so that floor outside every
    // region (halls, region -1) is floor too.
    rooms.push(Room {
        name: "building".into(),
        kind: "unknown".into(),
        min_m: [all_lo[0], all_lo[1]],
        max_m: [
            all_hi[0].max(all_lo[0] + 0.1),
            all_hi[1].max(all_lo[1] + 0.1),
        ],
        floor_colour: "tan".into(),
    });
    let lift = floor_y as f32;
    let mut remap = vec![u32::MAX; soup.vertices.len()];
    let mut objects = Vec::new();
    let mut structure: BTreeMap<String, Vec<u32>> = BTreeMap::new();
    let mut instances_elsewhere = 0;
    for (s, a) in annotations.iter().enumerate() {
        let tris = buckets.of(s);
        if tris.is_empty() {
            instances_elsewhere += 1;
        } else if a.is_structure() {
            structure.entry(a.category_key()).or_default().extend(tris);
        } else {
            let mesh = compact(soup, tris, lift, &mut remap);
            objects.push(instance_object(a, mesh, &rooms));
        }
    }
    if !buckets.of(unannotated).is_empty() {
        structure
            .entry("unannotated".into())
            .or_default()
            .extend(buckets.of(unannotated));
    }
    let structure_meshes = structure
        .into_iter()
        .map(|(category, tris)| StructureMesh {
            mesh: MeshShape {
                source: MeshSource::Inline(compact(soup, &tris, lift, &mut remap)),
                pose: MeshPose::default(),
            },
            colour: category_colour(&category).into(),
        })
        .collect();
    let top = top_y.map_or(all_hi[2], |t| t - LEVEL_BIN_M);
    let scene = Scene {
        format_version: SCENE_FORMAT_VERSION,
        scene_id: options.scene_id.clone(),
        source: format!("hm3d {file}; {FLOOR_Y_KEY}{floor_y}"),
        wall_height_m: (top - floor_y).max(2.0),
        rooms,
        walls: vec![],
        doors: vec![],
        objects,
        structure_meshes,
    };
    scene.validate().map_err(|source| MeshImportError::Scene {
        file: file.into(),
        source,
    })?;
    Ok(Hm3dImport {
        scene,
        floor_y_m: floor_y,
        top_y_m: top_y,
        instances_elsewhere,
        triangles_elsewhere: buckets.elsewhere,
        unlisted_triangles,
        extent_warning: None,
    })
}

/// The habitat floor height an HM3D import put at z = 0 (`None`: not an HM3D import).
pub fn floor_y_m(scene: &Scene) -> Option<f64> {
    let (_, rest) = scene.source.split_once(FLOOR_Y_KEY)?;
    rest.split(|c: char| c.is_whitespace() || c == ';')
        .next()?
        .parse()
        .ok()
        .filter(|y: &f64| y.is_finite())
}
