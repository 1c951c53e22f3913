//! Grid wavefront: shortest obstacle-free path length over a boolean raster.
//!
//! Used by backtracking-filling (a fill must leave a way to the goal) and by
//! the simulator's shortest-path-ratio metric. 8-connected, diagonal steps
//! cost sqrt(2) cells and may not cut a blocked corner, so the length is the
//! octile distance around obstacles (within about 8% of the Euclidean
//! shortest path in open space, exact along the axes and diagonals).

use crate::frame::Vec2;
use crate::world::OccupancyRaster;
use std::cmp::Ordering;
use std::collections::BinaryHeap;

/// A boolean occupancy raster over the horizontal plane: cell `(ix, iy)`
/// covers `origin + [ix, ix+1) * resolution` in x (north) and the same in y
/// (east); `blocked[iy * width + ix]`.
#[derive(Debug, Clone, PartialEq)]
pub struct BoolRaster {
    /// South-west corner (minimum x, minimum y) of cell (0, 0), metres.
    pub origin: Vec2,
    /// Cell side, metres.
    pub resolution_m: f64,
    /// Cells along x.
    pub width: usize,
    /// Cells along y.
    pub height: usize,
    /// Row-major (y rows of x cells) blocked flags, `width * height` long.
    pub blocked: Vec<bool>,
}

impl BoolRaster {
    /// A raster whose cell is blocked when `is_blocked(cell centre)`.
    pub fn from_fn(
        origin: Vec2,
        resolution_m: f64,
        width: usize,
        height: usize,
        mut is_blocked: impl FnMut(Vec2) -> bool,
    ) -> Self {
        let mut blocked = Vec::with_capacity(width * height);
        for iy in 0..height {
            for ix in 0..width {
                let c =
                    origin + Vec2::new((ix as f64 + 0.5) * resolution_m, (iy as f64 + 0.5) * resolution_m);
                blocked.push(is_blocked(c));
            }
        }
        Self { origin, resolution_m, width, height, blocked }
    }

    /// The cell containing `p`, `None` outside the raster.
    pub fn cell_of(&self, p: Vec2) -> Option<(usize, usize)> {
        if !(self.resolution_m > 0.0) {
            return None;
        }
        let f = (p - self.origin) / self.resolution_m;
        if !(f.x >= 0.0 && f.y >= 0.0) {
            return None;
        }
        let (ix, iy) = (f.x.floor() as usize, f.y.floor() as usize);
        (ix < self.width && iy < self.height).then_some((ix, iy))
    }

    /// Centre of cell `(ix, iy)`.
    pub fn center(&self, ix: usize, iy: usize) -> Vec2 {
        self.origin + Vec2::new((ix as f64 + 0.5) * self.resolution_m, (iy as f64 + 0.5) * self.resolution_m)
    }

    /// Whether a cell is blocked (outside the raster counts as blocked).
    pub fn is_blocked(&self, ix: usize, iy: usize) -> bool {
        ix >= self.width
            || iy >= self.height
            || self.blocked.get(iy * self.width + ix).copied().unwrap_or(true)
    }

    /// The world's occupancy raster ([`crate::world::World::rasterize`]:
    /// rows north, columns east) in this layout.
    pub fn from_occupancy(r: &OccupancyRaster) -> Self {
        let (w, h) = (r.rows, r.cols);
        let mut blocked = vec![true; w * h];
        if r.cells.len() == w * h {
            for ix in 0..w {
                for iy in 0..h {
                    blocked[iy * w + ix] = r.cells[ix * h + iy];
                }
            }
        }
        Self { origin: r.origin, resolution_m: r.cell_m, width: w, height: h, blocked }
    }

    /// Marks a cell free (used to open the start and goal cells of a query).
    pub fn set_free(&mut self, ix: usize, iy: usize) {
        if ix < self.width && iy < self.height {
            self.blocked[iy * self.width + ix] = false;
        }
    }
}

#[derive(PartialEq)]
struct Node(f64, usize);
impl Eq for Node {}
impl PartialOrd for Node {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Node {
    fn cmp(&self, other: &Self) -> Ordering {
        // Min-heap on cost, ties by index for determinism.
        other.0.total_cmp(&self.0).then_with(|| other.1.cmp(&self.1))
    }
}

/// The wavefront from `source`: path length in cells from `source` to every
/// cell (`f64::INFINITY` where unreachable or blocked). A blocked source
/// reaches nothing.
pub fn wavefront(r: &BoolRaster, source: (usize, usize)) -> Vec<f64> {
    let n = r.width * r.height;
    let mut dist = vec![f64::INFINITY; n];
    if n == 0 || r.blocked.len() != n || r.is_blocked(source.0, source.1) {
        return dist;
    }
    let w = r.width as isize;
    let h = r.height as isize;
    let s = source.1 * r.width + source.0;
    dist[s] = 0.0;
    let mut heap = BinaryHeap::new();
    heap.push(Node(0.0, s));
    const D: f64 = std::f64::consts::SQRT_2;
    let steps: [(isize, isize, f64); 8] = [
        (1, 0, 1.0),
        (-1, 0, 1.0),
        (0, 1, 1.0),
        (0, -1, 1.0),
        (1, 1, D),
        (1, -1, D),
        (-1, 1, D),
        (-1, -1, D),
    ];
    while let Some(Node(c, i)) = heap.pop() {
        if c > dist[i] {
            continue;
        }
        let (x, y) = ((i % r.width) as isize, (i / r.width) as isize);
        for &(dx, dy, cost) in &steps {
            let (nx, ny) = (x + dx, y + dy);
            if nx < 0 || ny < 0 || nx >= w || ny >= h {
                continue;
            }
            let j = (ny * w + nx) as usize;
            if r.blocked[j] {
                continue;
            }
            // No corner cutting: a diagonal needs both side cells free.
            if dx != 0 && dy != 0 && (r.blocked[(y * w + nx) as usize] || r.blocked[(ny * w + x) as usize]) {
                continue;
            }
            let nc = c + cost;
            if nc < dist[j] {
                dist[j] = nc;
                heap.push(Node(nc, j));
            }
        }
    }
    dist
}

/// Shortest obstacle-free path length from `start` to `goal` in metres over
/// the raster, `None` when there is no way (or either point is outside).
/// The start and goal cells are treated as free even when blocked (a UAV
/// hugging a wall still has a way out). The length is measured between the
/// two cells' centres.
pub fn shortest_path_length_m(r: &BoolRaster, start: Vec2, goal: Vec2) -> Option<f64> {
    let s = r.cell_of(start)?;
    let g = r.cell_of(goal)?;
    let mut r2;
    let rr = if r.is_blocked(s.0, s.1) || r.is_blocked(g.0, g.1) {
        r2 = r.clone();
        r2.set_free(s.0, s.1);
        r2.set_free(g.0, g.1);
        &r2
    } else {
        r
    };
    let d = wavefront(rr, s);
    let cells = d[g.1 * r.width + g.0];
    if !cells.is_finite() {
        return None;
    }
    if s == g {
        return Some((goal - start).norm());
    }
    Some(cells * r.resolution_m)
}

/// Whether `goal` is reachable from `start` over the raster, with the
/// start and goal cells free as in [`shortest_path_length_m`]. A flood fill
/// over the four side neighbours that stops at the goal: a diagonal step
/// needs both its side cells free, so it joins nothing the side steps do
/// not, and the answer is the wavefront's without its heap (the fill
/// check's corridor test runs this on rasters of 250 000 cells).
pub fn reachable(r: &BoolRaster, start: Vec2, goal: Vec2) -> bool {
    let (Some(s), Some(g)) = (r.cell_of(start), r.cell_of(goal)) else {
        return false;
    };
    let n = r.width * r.height;
    if r.blocked.len() != n {
        return false;
    }
    let (s, g) = (s.1 * r.width + s.0, g.1 * r.width + g.0);
    let w = r.width;
    // Seen cells; the goal cell is open even when blocked.
    let mut seen = r.blocked.clone();
    seen[g] = false;
    seen[s] = true;
    let mut stack = vec![s];
    while let Some(i) = stack.pop() {
        if i == g {
            return true;
        }
        let x = i % w;
        let side = [
            (x + 1 < w).then_some(i + 1),
            (x > 0).then(|| i - 1),
            (i + w < n).then_some(i + w),
            i.checked_sub(w),
        ];
        for j in side.into_iter().flatten() {
            if !seen[j] {
                seen[j] = true;
                stack.push(j);
            }
        }
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn open_grid_is_octile_distance() {
        let r = BoolRaster::from_fn(Vec2::zeros(), 1.0, 20, 20, |_| false);
        let d = shortest_path_length_m(&r, Vec2::new(0.5, 0.5), Vec2::new(10.5, 0.5)).unwrap();
        assert!((d - 10.0).abs() < 1e-9);
        let d = shortest_path_length_m(&r, Vec2::new(0.5, 0.5), Vec2::new(10.5, 10.5)).unwrap();
        assert!((d - 10.0 * std::f64::consts::SQRT_2).abs() < 1e-9);
    }

    #[test]
    fn wall_forces_a_detour_and_a_closed_wall_blocks() {
        // Wall at x in [10,11) from y = 0 to 15; gap above.
        let r = BoolRaster::from_fn(Vec2::zeros(), 1.0, 20, 20, |c| c.x > 10.0 && c.x < 11.0 && c.y < 15.0);
        let d = shortest_path_length_m(&r, Vec2::new(5.5, 2.5), Vec2::new(15.5, 2.5)).unwrap();
        assert!(d > 20.0, "{d}");
        let closed = BoolRaster::from_fn(Vec2::zeros(), 1.0, 20, 20, |c| c.x > 10.0 && c.x < 11.0);
        assert!(!reachable(&closed, Vec2::new(5.5, 2.5), Vec2::new(15.5, 2.5)));
    }

    #[test]
    fn reachable_agrees_with_the_wavefront() {
        // Random fields (a fixed LCG), blocked start or goal included.
        let mut x: u64 = 12345;
        let mut next = move || {
            x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (x >> 33) as f64 / (1u64 << 31) as f64
        };
        for density in [0.2, 0.35, 0.45, 0.55] {
            for _ in 0..40 {
                let cells: Vec<bool> = (0..30 * 20).map(|_| next() < density).collect();
                let r = BoolRaster::from_fn(Vec2::zeros(), 1.0, 30, 20, |c| {
                    cells[(c.y.floor() as usize) * 30 + c.x.floor() as usize]
                });
                let a = Vec2::new(next() * 30.0, next() * 20.0);
                let b = Vec2::new(next() * 30.0, next() * 20.0);
                assert_eq!(reachable(&r, a, b), shortest_path_length_m(&r, a, b).is_some(), "{a:?} {b:?}");
            }
        }
        let r = BoolRaster::from_fn(Vec2::zeros(), 1.0, 4, 4, |_| false);
        assert!(!reachable(&r, Vec2::new(0.5, 0.5), Vec2::new(9.0, 0.5)));
    }

    #[test]
    fn no_corner_cutting() {
        // Two blocked cells touching diagonally seal the diagonal.
        let r = BoolRaster::from_fn(Vec2::zeros(), 1.0, 2, 2, |c| (c.x < 1.0) != (c.y < 1.0));
        assert!(!reachable(&r, Vec2::new(0.5, 0.5), Vec2::new(1.5, 1.5)));
    }
}
