//! Wavefront OBJ: `v`, `f` (any polygon, fanned; `v`, `v/t`, `v//n`, `v/t/n`, negative
//! indices), `o`/`g` (element names), `usemtl`, `mtllib` (`newmtl` and `Kd` read; other
//! statements ignored). Errors name the file and the line.

use std::collections::BTreeMap;

use crate::error::MeshImportError;
use crate::model::Element;

/// Parses MTL text into material name → sRGB diffuse colour.
pub fn parse_mtl(file: &str, text: &str) -> Result<BTreeMap<String, [u8; 3]>, MeshImportError> {
    let mut out = BTreeMap::new();
    let mut current: Option<String> = None;
    for (n, line) in text.lines().enumerate() {
        let mut words = line.split_whitespace();
        match words.next() {
            Some("newmtl") => {
                let name = words.collect::<Vec<_>>().join(" ");
                out.insert(name.clone(), [200, 200, 200]);
                current = Some(name);
            }
            Some("Kd") => {
                let values: Vec<f32> = words.take(3).filter_map(|w| w.parse().ok()).collect();
                let (Some(name), [r, g, b]) = (&current, values.as_slice()) else {
                    return Err(MeshImportError::bad(
                        file,
                        format!("line {}: Kd needs a newmtl and three numbers", n + 1),
                    ));
                };
                if ![r, g, b].iter().all(|c| c.is_finite()) {
                    return Err(MeshImportError::bad(
                        file,
                        format!("line {}: Kd is not finite", n + 1),
                    ));
                }
                out.insert(
                    name.clone(),
                    [*r, *g, *b].map(|c| (c.clamp(0.0, 1.0) * 255.0).round() as u8),
                );
            }
            _ => {}
        }
    }
    Ok(out)
}

/// Parses OBJ text. `read_mtl(name)` returns an `mtllib`'s text (the caller resolves it
/// next to the OBJ); `None` means "not available" and leaves those materials grey.
pub fn parse_obj(
    file: &str,
    text: &str,
    mut read_mtl: impl FnMut(&str) -> Option<String>,
) -> Result<Vec<Element>, MeshImportError> {
    let bad =
        |n: usize, what: String| MeshImportError::bad(file, format!("line {}: {what}", n + 1));
    let mut vertices: Vec<[f32; 3]> = Vec::new();
    let mut materials: BTreeMap<String, [u8; 3]> = BTreeMap::new();
    let mut colour = [200u8, 200, 200];
    // Element name, triangles (global vertex indices), their colours.
    type Group = (String, Vec<[u32; 3]>, Vec<[u8; 3]>);
    let mut elements: Vec<Group> = Vec::new();
    let mut current: Option<usize> = None;
    for (n, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("");
        let mut words = line.split_whitespace();
        match words.next() {
            Some("v") => {
                let values: Vec<&str> = words.collect();
                if values.len() < 3 {
                    return Err(bad(n, "a vertex needs three coordinates".into()));
                }
                let mut v = [0f32; 3];
                for (slot, text) in v.iter_mut().zip(&values) {
                    *slot = text
                        .parse()
                        .map_err(|_| bad(n, format!("'{text}' is not a number")))?;
                }
                if v.iter().any(|c| !c.is_finite()) {
                    return Err(bad(
                        n,
                        format!("vertex {} is not finite: {v:?}", vertices.len() + 1),
                    ));
                }
                vertices.push(v);
            }
            Some("o") | Some("g") => {
                let name = words.collect::<Vec<_>>().join(" ");
                let name = if name.is_empty() {
                    "default".into()
                } else {
                    name
                };
                current = Some(match elements.iter().position(|e| e.0 == name) {
                    Some(i) => i,
                    None => {
                        elements.push((name, Vec::new(), Vec::new()));
                        elements.len() - 1
                    }
                });
            }
            Some("mtllib") => {
                for lib in words {
                    if let Some(text) = read_mtl(lib) {
                        materials.extend(parse_mtl(lib, &text)?);
                    }
                }
            }
            Some("usemtl") => {
                let name = words.collect::<Vec<_>>().join(" ");
                colour = materials.get(&name).copied().unwrap_or([200, 200, 200]);
            }
            Some("f") => {
                let mut face = Vec::new();
                for w in words {
                    let index = w.split('/').next().unwrap_or("");
                    let i: i64 = index
                        .parse()
                        .map_err(|_| bad(n, format!("'{w}' is not a vertex index")))?;
                    let count = vertices.len() as i64;
                    let resolved = if i > 0 { i - 1 } else { count + i };
                    if i == 0 || resolved < 0 || resolved >= count {
                        return Err(bad(
                            n,
                            format!("vertex index {i} is outside the {count} vertices so far"),
                        ));
                    }
                    face.push(resolved as u32);
                }
                if face.len() < 3 {
                    return Err(bad(n, "a face needs at least three vertices".into()));
                }
                let e = match current {
                    Some(e) => e,
                    None => {
                        elements.push(("default".into(), Vec::new(), Vec::new()));
                        current = Some(elements.len() - 1);
                        elements.len() - 1
                    }
                };
                for k in 1..face.len() - 1 {
                    elements[e].1.push([face[0], face[k], face[k + 1]]);
                    elements[e].2.push(colour);
                }
            }
            _ => {}
        }
    }
    let out: Vec<Element> = elements
        .into_iter()
        .filter(|(_, t, _)| !t.is_empty())
        .map(|(name, triangles, colours)| {
            Element::from_indexed(name, &vertices, &triangles, colours)
        })
        .collect();
    if out.is_empty() {
        return Err(MeshImportError::bad(file, "has 0 triangles"));
    }
    Ok(out)
}
