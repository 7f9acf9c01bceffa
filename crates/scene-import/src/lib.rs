//! Mesh importers for the simulator: Wavefront OBJ (with MTL diffuse colours) and
//! glTF/GLB (geometry, node transforms, base-colour factors) into `cgfm_sim`'s scene
//! format, HM3D scenes (semantic mesh + annotations, `hm3d`) and GOAT-Bench episode
//! files (`goat`), plus the loader step that inlines a scene's mesh file references.
//!
//! What it must not do: render, move bodies or score. It reads files and returns scene
//! values; every refusal names the file and the element (line, node, primitive, vertex)
//! at fault. Textures are not decoded: a triangle takes its material's base colour.

pub mod error;
pub mod gltf_model;
pub mod goat;
pub mod hm3d;
pub mod model;
pub mod obj;
pub mod resolve;

pub use error::MeshImportError;
pub use model::{CategoryMap, Element, model_scene, read_model};
pub use resolve::resolve_mesh_files;
