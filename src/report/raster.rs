//! A blocked-cell raster of the map (for plots) and the grid wavefront that
//! gives the shortest obstacle-free path a run's path length is compared to.
//!
//! It samples only `World::clearance`, so it works for every obstacle kind
//! (circles, footprints, boxes, occupancy grids) without knowing their shapes.

use crate::frame::Vec2;
use crate::world::World;
use serde::{Deserialize, Serialize};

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
}

/// Length of the shortest 8-connected path over the free cells of `grid`
/// from `start` to `goal`, metres, or `None` when either end is off the
/// grid or no path exists: the controller's `swarm::wavefront` (octile
/// steps, no corner cutting, within about 8% of the any-angle length),
/// never shorter than the straight line.
pub fn wavefront_length_m(grid: &Raster, start: Vec2, goal: Vec2) -> Option<f64> {
    use crate::swarm::wavefront::{shortest_path_length_m, BoolRaster};
    let mask = grid.mask();
    // BoolRaster: x = north (ix, our row), y = east (iy, our column), blocked[iy * width + ix].
    let (width, height) = (grid.rows, grid.cols);
    let mut blocked = vec![false; width * height];
    for r in 0..grid.rows {
        for c in 0..grid.cols {
            blocked[c * width + r] = mask[r * grid.cols + c];
        }
    }
    let b = BoolRaster {
        origin: Vec2::new(grid.origin[0], grid.origin[1]),
        resolution_m: grid.cell_m,
        width,
        height,
        blocked,
    };
    shortest_path_length_m(&b, start, goal).map(|d| d.max((goal - start).norm()))
}
