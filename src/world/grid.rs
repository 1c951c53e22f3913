//! Occupancy grids and their signed distance fields.
//!
//! Cells are stored in mission-frame order: row `i` runs north, column `j`
//! runs east, and cell (i, j) has its centre at
//! `origin + ((i + 0.5) res, (j + 0.5) res)` where `origin` is the grid's
//! south-west corner. ROS map loading (see [`crate::world::ros`]) flips the
//! image rows into this order.

use super::edt::squared_edt_into;
use super::geometry::{Aabb, EPS_M};
use crate::frame::Vec2;

/// A boolean raster in the mission frame: the form the grid wavefront
/// (shortest path) and the occupancy-grid distance field work on.
#[derive(Debug, Clone, PartialEq)]
pub struct OccupancyRaster {
    /// South-west corner of cell (0, 0), mission frame.
    pub origin: Vec2,
    /// Cell edge, metres.
    pub cell_m: f64,
    /// Cells along north.
    pub rows: usize,
    /// Cells along east.
    pub cols: usize,
    /// Row-major (`i * cols + j`), true = blocked.
    pub cells: Vec<bool>,
}

impl OccupancyRaster {
    /// An all-free raster.
    pub fn new(origin: Vec2, cell_m: f64, rows: usize, cols: usize) -> Self {
        Self { origin, cell_m, rows, cols, cells: vec![false; rows * cols] }
    }

    /// Whether cell (i north, j east) is blocked; out of range counts as
    /// blocked, so a search never walks off the raster.
    pub fn is_occupied(&self, i: usize, j: usize) -> bool {
        i >= self.rows || j >= self.cols || self.cells[i * self.cols + j]
    }

    /// Marks cell (i, j); out of range is ignored.
    pub fn set(&mut self, i: usize, j: usize, occupied: bool) {
        if i < self.rows && j < self.cols {
            self.cells[i * self.cols + j] = occupied;
        }
    }

    /// Centre of cell (i, j), mission frame.
    pub fn cell_center(&self, i: usize, j: usize) -> Vec2 {
        self.origin + Vec2::new((i as f64 + 0.5) * self.cell_m, (j as f64 + 0.5) * self.cell_m)
    }

    /// The cell holding `p`, or `None` outside the raster.
    pub fn cell_of(&self, p: Vec2) -> Option<(usize, usize)> {
        let u = ((p - self.origin) / self.cell_m).map(f64::floor);
        if !(u.x >= 0.0 && u.y >= 0.0) {
            return None;
        }
        let (i, j) = (u.x as usize, u.y as usize);
        (i < self.rows && j < self.cols).then_some((i, j))
    }

    /// The area the raster covers.
    pub fn bbox(&self) -> Aabb {
        Aabb::new(self.origin, self.origin + Vec2::new(self.rows as f64, self.cols as f64) * self.cell_m)
    }

    /// Number of blocked cells.
    pub fn occupied_count(&self) -> usize {
        self.cells.iter().filter(|c| **c).count()
    }
}

/// An occupancy grid with its exact signed Euclidean distance field: the
/// form a ROS map takes as one obstacle of the world.
///
/// The field at a cell centre is the distance to the nearest occupied cell
/// centre minus half a cell (free cells) or minus the distance to the
/// nearest free cell centre plus half a cell (occupied cells), so its zero
/// level runs along the cell edges between occupied and free cells. Between
/// centres it is interpolated bilinearly (continuous everywhere).
#[derive(Debug, Clone, PartialEq)]
pub struct DistanceGrid {
    raster: OccupancyRaster,
    /// Free cells added on every side before the transform, so the field is
    /// exact for a margin around the map too.
    pad: usize,
    /// Padded dimensions.
    prows: usize,
    pcols: usize,
    /// Signed distance at each padded cell centre, metres, row-major.
    field: Vec<f64>,
    /// Bounding box of the occupied cells (edges), `None` if none.
    occupied_bbox: Option<Aabb>,
}

/// Free margin around the raster, cells.
const PAD_CELLS: usize = 32;

impl DistanceGrid {
    /// Computes the distance field of `raster` (exact EDT, two passes: to
    /// the occupied cells and, for the inside, to the free cells), over the
    /// raster plus a free margin of 32 cells on every side (outside the map
    /// counts as free).
    pub fn new(raster: OccupancyRaster) -> Self {
        let (rows, cols, res) = (raster.rows, raster.cols, raster.cell_m);
        let pad = if rows == 0 || cols == 0 { 0 } else { PAD_CELLS };
        let (prows, pcols) = (rows + 2 * pad, cols + 2 * pad);
        let mut occ = vec![false; prows * pcols];
        for i in 0..rows {
            let src = &raster.cells[i * cols..(i + 1) * cols];
            occ[(i + pad) * pcols + pad..(i + pad) * pcols + pad + cols].copy_from_slice(src);
        }
        let (mut lin, mut field, mut inside) = (Vec::new(), Vec::new(), Vec::new());
        squared_edt_into(&occ, true, prows, pcols, &mut lin, &mut field);
        squared_edt_into(&occ, false, prows, pcols, &mut lin, &mut inside);
        drop(lin);
        let half = 0.5 * res;
        for ((f, &i), &o_cell) in field.iter_mut().zip(&inside).zip(&occ) {
            *f = if o_cell {
                // Every occupied cell has a free one in the margin.
                let d = if i.is_finite() { i.sqrt() } else { (prows + pcols) as f64 };
                -(d * res - half)
            } else if f.is_finite() {
                f.sqrt() * res - half
            } else {
                f64::INFINITY
            };
        }
        let mut occupied_bbox: Option<Aabb> = None;
        for i in 0..rows {
            let row = &raster.cells[i * cols..(i + 1) * cols];
            if let (Some(j0), Some(j1)) = (row.iter().position(|c| *c), row.iter().rposition(|c| *c)) {
                let lo = raster.origin + Vec2::new(i as f64, j0 as f64) * res;
                let hi = raster.origin + Vec2::new((i + 1) as f64, (j1 + 1) as f64) * res;
                let cell = Aabb::new(lo, hi);
                occupied_bbox = Some(occupied_bbox.map_or(cell, |b| b.union(cell)));
            }
        }
        Self { raster, pad, prows, pcols, field, occupied_bbox }
    }

    /// The occupancy the field was computed from (for plotting and paths).
    pub fn raster(&self) -> &OccupancyRaster {
        &self.raster
    }

    /// The bounding box of the occupied cells, `None` for an empty grid.
    pub fn occupied_bbox(&self) -> Option<Aabb> {
        self.occupied_bbox
    }

    /// Centres of every occupied cell (for plotting).
    pub fn occupied_cells(&self) -> impl Iterator<Item = Vec2> + '_ {
        let r = &self.raster;
        (0..r.rows).flat_map(move |i| {
            (0..r.cols).filter(move |&j| r.cells[i * r.cols + j]).map(move |j| r.cell_center(i, j))
        })
    }

    /// Signed distance at the centre of raster cell (i, j), metres.
    pub fn cell_value(&self, i: usize, j: usize) -> f64 {
        self.field[(i + self.pad) * self.pcols + j + self.pad]
    }

    /// South-west corner of the padded lattice.
    fn padded_origin(&self) -> Vec2 {
        let m = self.pad as f64 * self.raster.cell_m;
        self.raster.origin - Vec2::new(m, m)
    }

    /// The interpolated signed distance on the padded centre lattice, with
    /// `p` clamped onto it.
    fn interp(&self, p: Vec2) -> f64 {
        let o = self.padded_origin();
        let res = self.raster.cell_m;
        let u = ((p.x - o.x) / res - 0.5).clamp(0.0, (self.prows - 1) as f64);
        let v = ((p.y - o.y) / res - 0.5).clamp(0.0, (self.pcols - 1) as f64);
        let (i0, j0) = (u.floor() as usize, v.floor() as usize);
        let (i1, j1) = ((i0 + 1).min(self.prows - 1), (j0 + 1).min(self.pcols - 1));
        let (fu, fv) = (u - i0 as f64, v - j0 as f64);
        let at = |i: usize, j: usize| self.field[i * self.pcols + j];
        let (a, b, c, d) = (at(i0, j0), at(i0, j1), at(i1, j0), at(i1, j1));
        // Lerp written to keep 0-weight infinite corners out (inf * 0 = NaN).
        let lerp = |x: f64, y: f64, t: f64| {
            if t <= 0.0 {
                x
            } else if t >= 1.0 {
                y
            } else {
                x + (y - x) * t
            }
        };
        lerp(lerp(a, b, fv), lerp(c, d, fv), fu)
    }

    /// Signed distance from `p` to the occupied cells, metres (negative
    /// inside, `INFINITY` for a grid with no occupied cell). Exact at cell
    /// centres (EDT) and bilinear between them, over the map and a 32-cell
    /// margin; farther out, the value at the nearest lattice point plus the
    /// distance to it (an upper bound, never below the distance to the
    /// occupied cells' bounding box).
    pub fn signed_distance(&self, p: Vec2) -> f64 {
        let Some(obb) = self.occupied_bbox else {
            return f64::INFINITY;
        };
        let o = self.padded_origin();
        let res = self.raster.cell_m;
        let lo = o + Vec2::new(0.5 * res, 0.5 * res);
        let hi = o + Vec2::new((self.prows as f64 - 0.5) * res, (self.pcols as f64 - 0.5) * res);
        let q = Vec2::new(p.x.clamp(lo.x, hi.x), p.y.clamp(lo.y, hi.y));
        let base = self.interp(q);
        if q == p {
            base
        } else {
            (base + (p - q).norm()).max(obb.distance(p))
        }
    }

    /// Signed distance and outward unit direction at `p`. The direction is
    /// the normalised central-difference gradient of the interpolated field
    /// (step half a cell); where that vanishes (a ridge of the field) it
    /// falls back to a one-sided difference, then to north.
    pub fn query(&self, p: Vec2) -> (f64, Vec2) {
        let d = self.signed_distance(p);
        let h = 0.5 * self.raster.cell_m;
        let (ex, ey) = (Vec2::new(h, 0.0), Vec2::new(0.0, h));
        let g = Vec2::new(
            self.signed_distance(p + ex) - self.signed_distance(p - ex),
            self.signed_distance(p + ey) - self.signed_distance(p - ey),
        );
        let n = g.norm();
        if n > EPS_M && n.is_finite() {
            return (d, g / n);
        }
        let g1 = Vec2::new(self.signed_distance(p + ex) - d, self.signed_distance(p + ey) - d);
        let n1 = g1.norm();
        if n1 > EPS_M && n1.is_finite() {
            return (d, g1 / n1);
        }
        (d, Vec2::new(1.0, 0.0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn field_zero_level_on_cell_edges() {
        let mut r = OccupancyRaster::new(Vec2::zeros(), 1.0, 10, 10);
        for i in 0..10 {
            for j in 0..5 {
                r.set(i, j, true);
            }
        }
        let g = DistanceGrid::new(r);
        // The boundary is the line east = 5.
        assert!(g.signed_distance(Vec2::new(5.0, 5.0)).abs() < 1e-12);
        assert!((g.signed_distance(Vec2::new(5.0, 7.5)) - 2.5).abs() < 1e-12);
        assert!((g.signed_distance(Vec2::new(5.0, 3.5)) + 1.5).abs() < 1e-12);
        let (_, away) = g.query(Vec2::new(5.0, 7.2));
        assert!((away - Vec2::new(0.0, 1.0)).norm() < 1e-9);
    }
}
