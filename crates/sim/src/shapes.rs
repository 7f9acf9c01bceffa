//! Procedural triangle meshes centred at the origin (z up): what the render benchmark
//! tessellates a house with, and what tests build scenes from.

use crate::scene::MeshData;

/// An ellipsoid of semi-axes `half` with `stacks` × `slices` quads (poles fanned):
/// `2 · slices · (stacks − 1)` triangles.
pub fn ellipsoid(half: [f64; 3], stacks: u32, slices: u32) -> MeshData {
    let (stacks, slices) = (stacks.max(2), slices.max(3));
    let mut vertices = Vec::new();
    for i in 0..=stacks {
        let phi = std::f64::consts::PI * f64::from(i) / f64::from(stacks);
        for j in 0..slices {
            let theta = 2.0 * std::f64::consts::PI * f64::from(j) / f64::from(slices);
            vertices.push([
                (half[0] * phi.sin() * theta.cos()) as f32,
                (half[1] * phi.sin() * theta.sin()) as f32,
                (half[2] * phi.cos()) as f32,
            ]);
        }
    }
    let at = |i: u32, j: u32| i * slices + j % slices;
    let mut triangles = Vec::new();
    for i in 0..stacks {
        for j in 0..slices {
            let (a, b, c, d) = (at(i, j), at(i, j + 1), at(i + 1, j), at(i + 1, j + 1));
            if i > 0 {
                triangles.push([a, c, b]);
            }
            if i + 1 < stacks {
                triangles.push([b, c, d]);
            }
        }
    }
    MeshData {
        vertices,
        triangles,
        triangle_rgb: Vec::new(),
    }
}

/// A box of half extents `half` whose six faces are each an `n` × `n` grid of quads:
/// `12 n²` triangles.
pub fn box_mesh(half: [f64; 3], n: u32) -> MeshData {
    let n = n.max(1);
    let mut vertices = Vec::new();
    let mut triangles = Vec::new();
    // Each face: the fixed axis and its sign; the other two axes span the grid.
    for axis in 0..3 {
        for sign in [-1.0, 1.0] {
            let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
            let base = vertices.len() as u32;
            for i in 0..=n {
                for j in 0..=n {
                    let mut p = [0f64; 3];
                    p[axis] = sign * half[axis];
                    p[u] = half[u] * (2.0 * f64::from(i) / f64::from(n) - 1.0);
                    p[v] = half[v] * (2.0 * f64::from(j) / f64::from(n) - 1.0);
                    vertices.push(p.map(|c| c as f32));
                }
            }
            let at = |i: u32, j: u32| base + i * (n + 1) + j;
            for i in 0..n {
                for j in 0..n {
                    triangles.push([at(i, j), at(i + 1, j), at(i + 1, j + 1)]);
                    triangles.push([at(i, j), at(i + 1, j + 1), at(i, j + 1)]);
                }
            }
        }
    }
    MeshData {
        vertices,
        triangles,
        triangle_rgb: Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn triangle_counts_match_the_formulas() {
        assert_eq!(ellipsoid([1.0; 3], 8, 16).triangles.len(), 2 * 16 * 7);
        assert_eq!(box_mesh([1.0; 3], 3).triangles.len(), 12 * 9);
    }
}
