//! The field engine as it was before the window cache (kept as the benchmark baseline
//! and as a reference the cached engine is tested against): every build computes every
//! source's geodesic window and stores s_i·w_i per source, and each cell's top-K list is
//! an array of K (value, slot) pairs kept sorted by insertion.
//!
//! Only the full rebuild is kept: `cgfm bench core` times it next to
//! [`crate::field::SemanticField::rebuild`] (`field_full_uncached_ms`,
//! `field_goal_switch_uncached_ms`), and the property test checks the two agree bit for bit.

use crate::field::{FieldConfig, FieldSource};
use crate::geodesic::{GeodesicScratch, padded_dijkstra};
use crate::grid::{CellRect, CellState, OccupancyGrid};

/// S(x | q) for every cell of `grid` from `sources`, computed from scratch the old way.
pub fn rebuild_values(
    config: &FieldConfig,
    grid: &OccupancyGrid,
    sources: &[FieldSource],
) -> Vec<f32> {
    let k = config.top_k.clamp(1, 32);
    let n = grid.len();
    let mut top_values = vec![0.0f32; n * k];
    let mut top_ids = vec![0u32; n * k];
    let mut top_len = vec![0u8; n];
    let mut ordered: Vec<FieldSource> = sources.to_vec();
    ordered.sort_by_key(|s| s.id);
    ordered.dedup_by_key(|s| s.id);
    let mut scratch = GeodesicScratch::default();
    let contributions: Vec<(u32, CellRect, Vec<f32>)> = ordered
        .iter()
        .enumerate()
        .map(|(slot, s)| {
            let (rect, values) = contribution(config, grid, s, &mut scratch);
            (slot as u32, rect, values)
        })
        .collect();
    const BAND_ROWS: u32 = 16;
    let w = grid.width() as usize;
    let mut row0 = 0;
    while row0 < grid.height() {
        let row1 = (row0 + BAND_ROWS).min(grid.height());
        for (slot, rect, values) in &contributions {
            if rect.is_empty() || rect.row1 <= row0 || rect.row0 >= row1 {
                continue;
            }
            let rw = (rect.col1 - rect.col0) as usize;
            for row in row0.max(rect.row0)..row1.min(rect.row1) {
                let line = &values[(row - rect.row0) as usize * rw..][..rw];
                let base = row as usize * w + rect.col0 as usize;
                for (c, &v) in line.iter().enumerate() {
                    if v > 0.0 {
                        insert_top(
                            &mut top_values,
                            &mut top_ids,
                            &mut top_len,
                            k,
                            base + c,
                            v,
                            *slot,
                        );
                    }
                }
            }
        }
        row0 = row1;
    }
    (0..n)
        .map(|cell| {
            let mut sum = 0f32;
            for v in &top_values[cell * k..cell * k + top_len[cell] as usize] {
                sum += v;
            }
            sum
        })
        .collect()
}

/// s·w over the reached box of one source (empty without relevance or wave).
fn contribution(
    config: &FieldConfig,
    grid: &OccupancyGrid,
    source: &FieldSource,
    scratch: &mut GeodesicScratch,
) -> (CellRect, Vec<f32>) {
    let empty = (CellRect::EMPTY, Vec::new());
    let cell = grid.world_to_cell(source.x_m, source.y_m);
    let (Some(center), true) = (cell, source.relevance > 0.0 && source.relevance.is_finite())
    else {
        return empty;
    };
    let res = grid.resolution_m();
    let cutoff_cells = (config.cutoff_radius_m / res) as f32;
    let positive = |v: f64| v.is_finite() && v > 0.0;
    if !positive(f64::from(cutoff_cells)) || !positive(config.decay_length_m) {
        return empty;
    }
    let reach = cutoff_cells.ceil() as i64 + 1;
    let (cc, cr) = (i64::from(center.col), i64::from(center.row));
    let col0 = (cc - reach).max(0);
    let row0 = (cr - reach).max(0);
    let col1 = (cc + reach + 1).min(i64::from(grid.width()));
    let row1 = (cr + reach + 1).min(i64::from(grid.height()));
    let (ww, wh) = ((col1 - col0) as usize, (row1 - row0) as usize);
    let pw = ww + 2;
    scratch.reset(pw * (wh + 2));
    let escape_cells = config.source_escape_m / res;
    let escape_sq = (escape_cells * escape_cells).floor() as i64;
    let width = grid.width() as usize;
    let cells = grid.cells();
    for r in 0..wh {
        let row = row0 + r as i64;
        let dr = row - cr;
        let src = row as usize * width + col0 as usize;
        let dst = (r + 1) * pw + 1;
        for c in 0..ww {
            let dc = col0 + c as i64 - cc;
            if cells[src + c] == CellState::Free || dc * dc + dr * dr <= escape_sq {
                scratch.dist[dst + c] = f32::INFINITY;
            }
        }
    }
    let seed_index = ((cr - row0) as usize + 1) * pw + (cc - col0) as usize + 1;
    padded_dijkstra(pw, &[(seed_index, 0.0)], cutoff_cells, scratch);
    let (mut bc0, mut br0, mut bc1, mut br1) = (usize::MAX, usize::MAX, 0usize, 0usize);
    for r in 0..wh {
        let line = &scratch.dist[(r + 1) * pw + 1..(r + 1) * pw + 1 + ww];
        let reached = |d: &f32| d.is_finite() && *d >= 0.0;
        if let Some(first) = line.iter().position(reached) {
            let last = line.iter().rposition(reached).unwrap_or(first);
            bc0 = bc0.min(first);
            bc1 = bc1.max(last + 1);
            br0 = br0.min(r);
            br1 = br1.max(r + 1);
        }
    }
    if bc0 >= bc1 {
        return empty;
    }
    let rect = CellRect {
        col0: (col0 as usize + bc0) as u32,
        row0: (row0 as usize + br0) as u32,
        col1: (col0 as usize + bc1) as u32,
        row1: (row0 as usize + br1) as u32,
    };
    let rw = bc1 - bc0;
    let decay = (res / config.decay_length_m) as f32;
    let mut values = Vec::with_capacity(rw * (br1 - br0));
    for r in br0..br1 {
        let start = (r + 1) * pw + 1 + bc0;
        values.extend(scratch.dist[start..start + rw].iter().map(|&d| {
            if d.is_finite() && d >= 0.0 {
                source.relevance * (-d * decay).exp()
            } else {
                0.0
            }
        }));
    }
    (rect, values)
}

/// Insert (v, id) into a cell's list sorted by value descending, ties by id ascending.
fn insert_top(
    values: &mut [f32],
    ids: &mut [u32],
    len: &mut [u8],
    k: usize,
    cell: usize,
    v: f32,
    id: u32,
) {
    let base = cell * k;
    let n = len[cell] as usize;
    let ranks_before =
        |a_v: f32, a_id: u32, b_v: f32, b_id: u32| a_v > b_v || (a_v == b_v && a_id < b_id);
    if n == k && !ranks_before(v, id, values[base + k - 1], ids[base + k - 1]) {
        return;
    }
    let mut pos = n.min(k - 1);
    while pos > 0 && ranks_before(v, id, values[base + pos - 1], ids[base + pos - 1]) {
        if pos < k {
            values[base + pos] = values[base + pos - 1];
            ids[base + pos] = ids[base + pos - 1];
        }
        pos -= 1;
    }
    values[base + pos] = v;
    ids[base + pos] = id;
    if n < k {
        len[cell] = (n + 1) as u8;
    }
}
