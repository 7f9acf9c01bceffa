//! glTF 2.0 (`.gltf` + external `.bin`) and GLB: the default scene's node tree with its
//! transforms, triangle primitives, base-colour factors as triangle colours. Textures,
//! skins, morph targets and non-triangle primitives are not read (the last are refused
//! by name, so nothing silently disappears). Errors name the file and the node/primitive.

use std::path::Path;

use gltf::mesh::Mode;

use crate::error::MeshImportError;
use crate::model::Element;

pub(crate) type Mat4 = [[f32; 4]; 4];

fn mul(a: &Mat4, b: &Mat4) -> Mat4 {
    // Column-major: (a·b)[c][r] = Σ_k a[k][r]·b[c][k].
    let mut out = [[0f32; 4]; 4];
    for (c, col) in out.iter_mut().enumerate() {
        for (r, v) in col.iter_mut().enumerate() {
            *v = (0..4).map(|k| a[k][r] * b[c][k]).sum();
        }
    }
    out
}

pub(crate) fn transform(m: &Mat4, p: [f32; 3]) -> [f32; 3] {
    [0, 1, 2].map(|r| m[0][r] * p[0] + m[1][r] * p[1] + m[2][r] * p[2] + m[3][r])
}

/// Linear base-colour factor to sRGB bytes.
fn srgb(c: [f32; 4]) -> [u8; 3] {
    [c[0], c[1], c[2]].map(|v| {
        let v = v.clamp(0.0, 1.0);
        let s = if v <= 0.003_130_8 {
            12.92 * v
        } else {
            1.055 * v.powf(1.0 / 2.4) - 0.055
        };
        (s * 255.0).round() as u8
    })
}

/// Required extensions that only concern textures, which the importers never decode:
/// HM3D's `*.basis.glb` files require `KHR_texture_basisu`.
const TEXTURE_ONLY_EXTENSIONS: &[&str] = &["KHR_texture_basisu", "EXT_texture_webp"];

/// Parses and validates a glTF/GLB document and loads its buffers (`dir` resolves
/// external URIs). Validation is the gltf crate's, except that a required texture-only
/// extension is accepted (textures are not read); any other error is refused by path.
pub(crate) fn open_document(
    file: &str,
    bytes: &[u8],
    dir: &Path,
) -> Result<(gltf::Gltf, Vec<Vec<u8>>), MeshImportError> {
    use gltf::json::validation::Validate;
    let bad = |what: String| MeshImportError::bad(file, what);
    let gltf = gltf::Gltf::from_slice_without_validation(bytes)
        .map_err(|e| bad(format!("not a readable glTF/GLB file: {e}")))?;
    let root = gltf.document.as_json();
    let mut errors = Vec::new();
    root.validate(root, gltf::json::Path::new, &mut |path, error| {
        errors.push((path(), error))
    });
    errors.retain(|(path, _)| {
        !(path.as_str().starts_with("extensionsRequired")
            && TEXTURE_ONLY_EXTENSIONS
                .iter()
                .any(|ext| path.as_str().contains(ext)))
    });
    if let Some((path, error)) = errors.first() {
        return Err(bad(format!(
            "not a readable glTF/GLB file: {path}: {error}"
        )));
    }
    let mut buffers: Vec<Vec<u8>> = Vec::new();
    for buffer in gltf.buffers() {
        let data = match buffer.source() {
            gltf::buffer::Source::Bin => gltf.blob.clone().ok_or_else(|| {
                bad(format!(
                    "buffer {} refers to a missing BIN chunk",
                    buffer.index()
                ))
            })?,
            gltf::buffer::Source::Uri(uri) if uri.starts_with("data:") => {
                return Err(bad(format!(
                    "buffer {}: data: URIs are not supported (convert to GLB)",
                    buffer.index()
                )));
            }
            gltf::buffer::Source::Uri(uri) => {
                let path = dir.join(uri);
                std::fs::read(&path).map_err(|source| MeshImportError::Io {
                    file: path.display().to_string(),
                    source,
                })?
            }
        };
        if data.len() < buffer.length() {
            return Err(bad(format!(
                "buffer {} holds {} bytes, the file declares {} (truncated?)",
                buffer.index(),
                data.len(),
                buffer.length()
            )));
        }
        buffers.push(data);
    }
    Ok((gltf, buffers))
}

/// The default scene's nodes that carry a mesh, each with its world transform.
pub(crate) fn mesh_nodes<'a>(
    file: &str,
    gltf: &'a gltf::Gltf,
) -> Result<Vec<(gltf::Node<'a>, Mat4)>, MeshImportError> {
    let scene = gltf
        .default_scene()
        .or_else(|| gltf.scenes().next())
        .ok_or_else(|| MeshImportError::bad(file, "has no scene"))?;
    let identity: Mat4 = [
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ];
    let mut out = Vec::new();
    let mut stack: Vec<(gltf::Node, Mat4)> = scene.nodes().map(|n| (n, identity)).collect();
    let mut visited = 0usize;
    while let Some((node, parent)) = stack.pop() {
        visited += 1;
        if visited > 1_000_000 {
            return Err(MeshImportError::bad(file, "node tree too deep or cyclic"));
        }
        let world = mul(&parent, &node.transform().matrix());
        for child in node.children() {
            stack.push((child, world));
        }
        if node.mesh().is_some() {
            out.push((node, world));
        }
    }
    // The order the importer has always produced elements in (the scene's first root
    // first for flat node lists).
    out.reverse();
    Ok(out)
}

/// Reads a glTF or GLB document. `dir` resolves external buffer URIs (`.gltf`).
pub fn parse_gltf(file: &str, bytes: &[u8], dir: &Path) -> Result<Vec<Element>, MeshImportError> {
    let bad = |what: String| MeshImportError::bad(file, what);
    let (gltf, buffers) = open_document(file, bytes, dir)?;
    let mut out = Vec::new();
    for (node, world) in mesh_nodes(file, &gltf)? {
        let Some(mesh) = node.mesh() else { continue };
        let name = node
            .name()
            .or(mesh.name())
            .map_or_else(|| format!("node_{}", node.index()), str::to_owned);
        let mut vertices: Vec<[f32; 3]> = Vec::new();
        let mut triangles: Vec<[u32; 3]> = Vec::new();
        let mut colours = Vec::new();
        for primitive in mesh.primitives() {
            let what = format!("node '{name}' primitive {}", primitive.index());
            if primitive.mode() != Mode::Triangles {
                return Err(bad(format!(
                    "{what}: mode {:?} is not supported (triangles only)",
                    primitive.mode()
                )));
            }
            let reader = primitive.reader(|b| buffers.get(b.index()).map(Vec::as_slice));
            let positions: Vec<[f32; 3]> = reader
                .read_positions()
                .ok_or_else(|| bad(format!("{what}: no readable POSITION")))?
                .collect();
            if let Some(i) = positions
                .iter()
                .position(|p| p.iter().any(|c| !c.is_finite()))
            {
                return Err(bad(format!(
                    "{what}: vertex {i} is not finite: {:?}",
                    positions[i]
                )));
            }
            let indices: Vec<u32> = match reader.read_indices() {
                Some(ix) => ix.into_u32().collect(),
                None => (0..positions.len() as u32).collect(),
            };
            if !indices.len().is_multiple_of(3) {
                return Err(bad(format!(
                    "{what}: {} indices are not whole triangles",
                    indices.len()
                )));
            }
            if let Some(&i) = indices.iter().find(|&&i| i as usize >= positions.len()) {
                return Err(bad(format!(
                    "{what}: index {i} is outside the {} vertices",
                    positions.len()
                )));
            }
            let rgb = srgb(
                primitive
                    .material()
                    .pbr_metallic_roughness()
                    .base_color_factor(),
            );
            let base = vertices.len() as u32;
            vertices.extend(positions.iter().map(|&p| transform(&world, p)));
            for t in indices.chunks_exact(3) {
                triangles.push([base + t[0], base + t[1], base + t[2]]);
                colours.push(rgb);
            }
        }
        if !triangles.is_empty() {
            out.push(Element::from_indexed(name, &vertices, &triangles, colours));
        }
    }
    if out.is_empty() {
        return Err(bad("has 0 triangles".into()));
    }
    Ok(out)
}
