//! A uniform-grid spatial index over obstacle bounding boxes, so that a
//! query looks only at obstacles whose box comes within range.

use super::geometry::Aabb;
use super::ObstacleId;
use crate::frame::Vec2;

/// Default cell edge, metres: a few times a typical APF influence range
/// over a building-sized obstacle.
pub const DEFAULT_CELL_M: f64 = 25.0;
/// Most cells the dense table may have; beyond it the cells grow.
const MAX_CELLS: usize = 1 << 22;
/// An obstacle spanning more cells than this is kept in the overflow list
/// (checked on every query by its box) instead of filling the table.
const MAX_SPAN_CELLS: usize = 1024;
/// Free margin (in cells) around the static obstacles' extent, so run-time
/// virtual obstacles near the map still land in the table.
const MARGIN_CELLS: f64 = 8.0;

/// Uniform grid of obstacle ids, each registered in every cell its box
/// touches; obstacles outside the table or too large live in `overflow`.
#[derive(Debug, Clone)]
pub struct SpatialIndex {
    origin: Vec2,
    cell_m: f64,
    rows: usize,
    cols: usize,
    cells: Vec<Vec<ObstacleId>>,
    overflow: Vec<ObstacleId>,
    /// Per obstacle: its cell range (i0, j0, i1, j1) in the table, or
    /// `None` when it is in `overflow` or removed.
    spans: Vec<Option<(usize, usize, usize, usize)>>,
    boxes: Vec<Option<Aabb>>,
}

impl Default for SpatialIndex {
    fn default() -> Self {
        Self::new(None, DEFAULT_CELL_M)
    }
}

impl SpatialIndex {
    /// An empty index whose table covers `extent` (grown by a margin) with
    /// cells of about `cell_m` metres (larger if the table would be huge).
    pub fn new(extent: Option<Aabb>, cell_m: f64) -> Self {
        let cell_m = if cell_m.is_finite() && cell_m > 0.0 { cell_m } else { DEFAULT_CELL_M };
        let extent = extent.unwrap_or(Aabb::new(Vec2::zeros(), Vec2::zeros())).inflate(MARGIN_CELLS * cell_m);
        let size = extent.size();
        let mut cell = cell_m;
        let dims = |c: f64| (((size.x / c).ceil() as usize).max(1), ((size.y / c).ceil() as usize).max(1));
        while {
            let (r, c) = dims(cell);
            r.saturating_mul(c) > MAX_CELLS
        } {
            cell *= 2.0;
        }
        let (rows, cols) = dims(cell);
        Self {
            origin: extent.min,
            cell_m: cell,
            rows,
            cols,
            cells: vec![Vec::new(); rows * cols],
            overflow: Vec::new(),
            spans: Vec::new(),
            boxes: Vec::new(),
        }
    }

    /// The cell edge in use, metres.
    pub fn cell_m(&self) -> f64 {
        self.cell_m
    }

    fn cell_range(&self, b: &Aabb) -> Option<(usize, usize, usize, usize)> {
        let lo = (b.min - self.origin) / self.cell_m;
        let hi = (b.max - self.origin) / self.cell_m;
        if !(lo.x >= 0.0 && lo.y >= 0.0 && hi.x < self.rows as f64 && hi.y < self.cols as f64) {
            return None;
        }
        Some((lo.x.floor() as usize, lo.y.floor() as usize, hi.x.floor() as usize, hi.y.floor() as usize))
    }

    /// Registers obstacle `id` with bounding box `bbox` (`None`: never
    /// returned, e.g. an empty grid).
    pub fn insert(&mut self, id: ObstacleId, bbox: Option<Aabb>) {
        if self.spans.len() <= id {
            self.spans.resize(id + 1, None);
            self.boxes.resize(id + 1, None);
        }
        self.boxes[id] = bbox;
        let Some(b) = bbox else { return };
        match self.cell_range(&b) {
            Some((i0, j0, i1, j1)) if (i1 - i0 + 1) * (j1 - j0 + 1) <= MAX_SPAN_CELLS => {
                for i in i0..=i1 {
                    for j in j0..=j1 {
                        self.cells[i * self.cols + j].push(id);
                    }
                }
                self.spans[id] = Some((i0, j0, i1, j1));
            }
            _ => self.overflow.push(id),
        }
    }

    /// Forgets obstacle `id`.
    pub fn remove(&mut self, id: ObstacleId) {
        if id >= self.spans.len() {
            return;
        }
        if let Some((i0, j0, i1, j1)) = self.spans[id].take() {
            for i in i0..=i1 {
                for j in j0..=j1 {
                    self.cells[i * self.cols + j].retain(|&x| x != id);
                }
            }
        } else {
            self.overflow.retain(|&x| x != id);
        }
        self.boxes[id] = None;
    }

    /// Calls `f` once for every obstacle whose bounding box is within
    /// `range_m` of `p` (by box distance), in a deterministic order.
    pub fn for_each_near(&self, p: Vec2, range_m: f64, mut f: impl FnMut(ObstacleId)) {
        let range_m = if range_m.is_nan() { 0.0 } else { range_m.max(0.0) };
        let near =
            |id: ObstacleId| self.boxes.get(id).copied().flatten().is_some_and(|b| b.within(p, range_m));
        for &id in &self.overflow {
            if near(id) {
                f(id);
            }
        }
        let q = Aabb::new(p - Vec2::new(range_m, range_m), p + Vec2::new(range_m, range_m));
        let lo = (q.min - self.origin) / self.cell_m;
        let hi = (q.max - self.origin) / self.cell_m;
        if !(hi.x >= 0.0 && hi.y >= 0.0 && lo.x < self.rows as f64 && lo.y < self.cols as f64) {
            return;
        }
        // Non-negative here (NaN: 0), so the truncating casts are floors
        // (no call into libm: the baseline x86-64 has no rounding instruction).
        let i0 = lo.x.max(0.0) as usize;
        let j0 = lo.y.max(0.0) as usize;
        let i1 = (hi.x as usize).min(self.rows - 1);
        let j1 = (hi.y as usize).min(self.cols - 1);
        let query_cells = (i1 - i0 + 1).saturating_mul(j1 - j0 + 1);
        if query_cells > self.spans.len().max(16) {
            // A query wider than the obstacle count: a scan is cheaper.
            for id in 0..self.spans.len() {
                if self.spans[id].is_some() && near(id) {
                    f(id);
                }
            }
            return;
        }
        for i in i0..=i1 {
            for j in j0..=j1 {
                for &id in &self.cells[i * self.cols + j] {
                    // Report each obstacle from one cell only: the first
                    // cell of its span inside the query rectangle.
                    let Some((si, sj, _, _)) = self.spans[id] else { continue };
                    if si.max(i0) == i && sj.max(j0) == j && near(id) {
                        f(id);
                    }
                }
            }
        }
    }
}
