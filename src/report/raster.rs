//! A blocked-cell raster of the map (for plots) and the grid wavefront that
//! gives the shortest obstacle-free path a run's path length is compared to.
//!
//! It samples only `World::clearance`, so it works for every obstacle kind
//! (circles, footprints, boxes, occupancy grids) without knowing their shapes.

use crate::frame::Vec2;
use crate::world::World;
use serde::{Deserialize, Serialize};
use std::cmp::Reverse;
use std::collections::BinaryHeap;

/// Blocked cells of the map at one altitude, stored as row runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Raster {
    /// South-west corner `[north, east]` of cell (0, 0), metres.
    pub origin: [f64; 2],
    /// Cell side, metres.
    pub cell_m: f64,
    /// Cells along north (rows).
    pub rows: usize,
    /// Cells along east (columns).
    pub cols: usize,
    /// Blocked runs `(row, first_col, last_col_inclusive)`; row index grows
    /// with north, column index with east.
    pub runs: Vec<(usize, usize, usize)>,
}

/// Cell side for a map extent: about 300 cells across, at least 0.5 m.
pub(super) fn default_cell(bounds: [f64; 4]) -> f64 {
    let ext = (bounds[2] - bounds[0]).max(bounds[3] - bounds[1]);
    (ext / 300.0).max(0.5)
}

impl Raster {
    /// Samples `world.clearance` at every cell centre inside `bounds`
    /// (`[min_n, min_e, max_n, max_e]`); a cell is blocked when the centre
    /// is inside or on an obstacle.
    pub fn from_world(world: &World, bounds: [f64; 4], cell_m: f64, alt_m: f64) -> Self {
        let cell_m = if cell_m.is_finite() && cell_m > 0.0 { cell_m } else { 1.0 };
        let span_n = (bounds[2] - bounds[0]).max(cell_m);
        let span_e = (bounds[3] - bounds[1]).max(cell_m);
        // Cap the grid at 4 M cells whatever the caller asks.
        let rows = ((span_n / cell_m).ceil() as usize).clamp(1, 2000);
        let cols = ((span_e / cell_m).ceil() as usize).clamp(1, 2000);
        let origin = [bounds[0], bounds[1]];
        let mut runs = Vec::new();
        for r in 0..rows {
            let mut start: Option<usize> = None;
            for c in 0..cols {
                let p =
                    Vec2::new(origin[0] + (r as f64 + 0.5) * cell_m, origin[1] + (c as f64 + 0.5) * cell_m);
                let blocked = world.clearance(p, alt_m) <= 0.0;
                match (blocked, start) {
                    (true, None) => start = Some(c),
                    (false, Some(s)) => {
                        runs.push((r, s, c - 1));
                        start = None;
                    }
                    _ => {}
                }
            }
            if let Some(s) = start {
                runs.push((r, s, cols - 1));
            }
        }
        Self { origin, cell_m, rows, cols, runs }
    }

    /// Dense blocked mask, row-major.
    fn mask(&self) -> Vec<bool> {
        let mut m = vec![false; self.rows * self.cols];
        for &(r, a, b) in &self.runs {
            if r < self.rows {
                for c in a..=b.min(self.cols.saturating_sub(1)) {
                    m[r * self.cols + c] = true;
                }
            }
        }
        m
    }

    fn cell_of(&self, p: Vec2) -> Option<(usize, usize)> {
        let r = ((p.x - self.origin[0]) / self.cell_m).floor();
        let c = ((p.y - self.origin[1]) / self.cell_m).floor();
        if r.is_finite() && c.is_finite() && r >= 0.0 && c >= 0.0 {
            let (r, c) = (r as usize, c as usize);
            if r < self.rows && c < self.cols {
                return Some((r, c));
            }
        }
        None
    }
}

/// Length of the shortest 8-connected path over the free cells of `grid`
/// from `start` to `goal`, metres (no corner cutting past blocked cells), or
/// `None` when either end is off the grid or blocked, or no path exists. An
/// 8-connected path overestimates the any-angle shortest path by at most
/// about 8%.
pub fn wavefront_length_m(grid: &Raster, start: Vec2, goal: Vec2) -> Option<f64> {
    let (sr, sc) = grid.cell_of(start)?;
    let (gr, gc) = grid.cell_of(goal)?;
    let mask = grid.mask();
    let cols = grid.cols;
    let idx = |r: usize, c: usize| r * cols + c;
    if mask[idx(sr, sc)] || mask[idx(gr, gc)] {
        return None;
    }
    let mut dist = vec![f64::INFINITY; mask.len()];
    let mut heap = BinaryHeap::new();
    dist[idx(sr, sc)] = 0.0;
    // Non-negative f64 order equals its bit pattern's order.
    heap.push(Reverse((0f64.to_bits(), idx(sr, sc))));
    let diag = std::f64::consts::SQRT_2;
    while let Some(Reverse((db, k))) = heap.pop() {
        let d = f64::from_bits(db);
        if d > dist[k] {
            continue;
        }
        let (r, c) = (k / cols, k % cols);
        if (r, c) == (gr, gc) {
            // Grid steps between cell centres; never shorter than the straight line.
            let exact = d * grid.cell_m;
            return Some(exact.max((goal - start).norm()));
        }
        for (dr, dc) in [(-1i64, -1i64), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)] {
            let nr = r as i64 + dr;
            let nc = c as i64 + dc;
            if nr < 0 || nc < 0 || nr >= grid.rows as i64 || nc >= cols as i64 {
                continue;
            }
            let (nr, nc) = (nr as usize, nc as usize);
            if mask[idx(nr, nc)] {
                continue;
            }
            let step = if dr != 0 && dc != 0 {
                if mask[idx(r, nc)] || mask[idx(nr, c)] {
                    continue;
                }
                diag
            } else {
                1.0
            };
            let nd = d + step;
            let nk = idx(nr, nc);
            if nd < dist[nk] {
                dist[nk] = nd;
                heap.push(Reverse((nd.to_bits(), nk)));
            }
        }
    }
    None
}
