//! The loader step: every mesh file reference of a scene becomes inline triangles.

use std::path::Path;

use cgfm_sim::scene::{MeshData, MeshSource, Scene};

use crate::error::MeshImportError;
use crate::model::read_model;

/// Inlines every `MeshSource::File` of `scene` (paths relative to `scene_dir`; all of a
/// file's elements merged into one mesh with their colours), then validates the scene
/// again: the meshes must lie inside their objects' boxes.
pub fn resolve_mesh_files(scene: &mut Scene, scene_dir: &Path) -> Result<(), MeshImportError> {
    let mut any = false;
    for mesh in scene.meshes_mut() {
        let MeshSource::File(file) = &mesh.source else {
            continue;
        };
        any = true;
        let path = scene_dir.join(&file.path);
        let elements = read_model(&path, &file.up_axis)?;
        let mut data = MeshData {
            vertices: Vec::new(),
            triangles: Vec::new(),
            triangle_rgb: Vec::new(),
        };
        for e in elements {
            let base = data.vertices.len() as u32;
            data.vertices.extend(e.mesh.vertices);
            data.triangles
                .extend(e.mesh.triangles.iter().map(|t| t.map(|i| base + i)));
            data.triangle_rgb.extend(e.mesh.triangle_rgb);
        }
        mesh.source = MeshSource::Inline(data);
    }
    if any {
        scene.validate().map_err(|source| MeshImportError::Scene {
            file: format!("scene '{}'", scene.scene_id),
            source,
        })?;
    }
    Ok(())
}
