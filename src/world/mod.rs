//! Obstacles and maps in the mission frame's horizontal plane.
//!
//! The signatures of [`ObstacleHit`], [`World::obstacles_near`],
//! [`World::clearance`] and [`World::add_virtual_circle`] are the contract
//! the controller (`apf`, `swarm`), `sim` and `commander` build against.
//!
//! The controller is planar: it flies at a cruise altitude and an obstacle
//! blocks when it is taller than that altitude minus a vertical clearance
//! (`clearance_m`, default 5 m); lower ones are flown over. Distances are
//! exact closest-point distances to circles, simple polygons (concave
//! allowed) and boxes; occupancy grids (ROS map_server maps) are read
//! through an exact Euclidean distance transform, interpolated.
//!
//! Pieces: [`geometry`] (boxes, segments, polygons), [`shape`] (obstacle
//! shapes and queries), [`edt`] and [`grid`] (distance fields, rasters),
//! [`ros`] (map_server loading), [`map`] (TOML / GeoJSON config),
//! [`index`] (the spatial index).

#![warn(missing_docs)]

pub mod edt;
pub mod error;
pub mod geometry;
pub mod grid;
pub mod index;
pub mod map;
pub mod ros;
pub mod shape;

pub use error::MapError;
pub use geometry::{Aabb, Polygon, PolygonError};
pub use grid::{DistanceGrid, OccupancyRaster};
pub use map::{GeoJsonOptions, GeoJsonUnits, MapConfig, ObstacleConfig, ObstacleKind, UnknownCells};
pub use shape::{Obstacle, Shape, ShapeQuery};

use crate::frame::{Geodetic, Vec2};
use index::SpatialIndex;
use std::path::Path;

/// Index of an obstacle in a [`World`] (static or virtual). Ids are stable:
/// removing a virtual obstacle never renumbers the others.
pub type ObstacleId = usize;

/// Default vertical clearance, metres.
pub const DEFAULT_CLEARANCE_M: f64 = 5.0;

/// What one obstacle looks like from a query point: the exact closest point
/// of its boundary, the distance to it (0 inside), and the unit direction
/// from the obstacle to the point (well defined inside too: toward the
/// nearest way out).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObstacleHit {
    /// Which obstacle.
    pub id: ObstacleId,
    /// Distance from the query point to the obstacle, metres; 0 when inside.
    pub distance_m: f64,
    /// The closest boundary point, mission frame.
    pub closest: Vec2,
    /// Unit vector from the obstacle toward the query point (out of it).
    pub away: Vec2,
    /// True for virtual obstacles (backtracking fills, operator no-fly zones).
    pub is_virtual: bool,
}

/// One obstacle as the plotter and the report see it.
#[derive(Debug, Clone, Copy)]
pub struct ObstacleView<'a> {
    /// Its id.
    pub id: ObstacleId,
    /// Shape, height and label (match on `obstacle.shape` to draw it).
    pub obstacle: &'a Obstacle,
    /// Added at run time.
    pub is_virtual: bool,
}

#[derive(Debug, Clone)]
struct Entry {
    obstacle: Obstacle,
    is_virtual: bool,
    bbox: Option<Aabb>,
}

/// The obstacles of a mission: static ones from maps, virtual ones added at
/// run time, and a spatial index over both.
#[derive(Debug, Clone)]
pub struct World {
    entries: Vec<Option<Entry>>,
    clearance_m: f64,
    index: SpatialIndex,
    /// Cached union of every live obstacle's box.
    bounds: Option<Aabb>,
}

impl Default for World {
    fn default() -> Self {
        Self::new(Vec::new())
    }
}

impl World {
    /// A world of static obstacles, vertical clearance 5 m.
    pub fn new(obstacles: Vec<Obstacle>) -> Self {
        Self::with_index_cell(obstacles, index::DEFAULT_CELL_M)
    }

    /// As [`World::new`] with a chosen spatial-index cell edge (metres).
    pub fn with_index_cell(obstacles: Vec<Obstacle>, cell_m: f64) -> Self {
        let entries: Vec<Option<Entry>> = obstacles
            .into_iter()
            .map(|obstacle| {
                let bbox = obstacle.bbox();
                Some(Entry { obstacle, is_virtual: false, bbox })
            })
            .collect();
        // Size the table by the compact obstacles; huge ones go to overflow.
        let extent = entries.iter().flatten().filter_map(|e| e.bbox).reduce(Aabb::union);
        let mut index = SpatialIndex::new(extent, cell_m);
        for (id, e) in entries.iter().enumerate() {
            index.insert(id, e.as_ref().and_then(|e| e.bbox));
        }
        Self { entries, clearance_m: DEFAULT_CLEARANCE_M, index, bounds: extent }
    }

    /// Builds the world a `[world]` table describes. Relative paths resolve
    /// against `base_dir` (the config file's folder); `origin` is the
    /// mission origin that lon/lat GeoJSON is converted about (falling back
    /// to the table's `geojson_origin`).
    pub fn from_config(cfg: &MapConfig, base_dir: &Path, origin: Option<Geodetic>) -> Result<Self, MapError> {
        Self::from_config_at(cfg, &base_dir.join("[world]"), base_dir, origin)
    }

    /// As [`World::from_config`], naming `config_path` (the file holding
    /// the table) in errors about inline obstacles.
    pub fn from_config_at(
        cfg: &MapConfig,
        config_path: &Path,
        base_dir: &Path,
        origin: Option<Geodetic>,
    ) -> Result<Self, MapError> {
        let clearance = cfg.clearance_m();
        if !(clearance.is_finite() && clearance >= 0.0) {
            return Err(MapError::invalid(
                config_path,
                "clearance_m",
                format!("must be >= 0 metres, got {clearance}"),
            ));
        }
        let obstacles = map::build_obstacles(cfg, config_path, base_dir, origin, 0)?;
        let mut w = Self::with_index_cell(obstacles, cfg.index_cell_m.unwrap_or(index::DEFAULT_CELL_M));
        w.clearance_m = clearance;
        Ok(w)
    }

    /// Loads a standalone map TOML file.
    pub fn from_toml_file(path: &Path, origin: Option<Geodetic>) -> Result<Self, MapError> {
        let cfg = MapConfig::from_toml_file(path)?;
        let base = path.parent().unwrap_or(Path::new(""));
        Self::from_config_at(&cfg, path, base, origin)
    }

    /// The vertical clearance, metres.
    pub fn clearance_m(&self) -> f64 {
        self.clearance_m
    }

    /// Sets the vertical clearance, metres (negative or NaN is taken as 0).
    pub fn set_clearance_m(&mut self, clearance_m: f64) {
        self.clearance_m = if clearance_m.is_finite() { clearance_m.max(0.0) } else { 0.0 };
    }

    /// The world with a different vertical clearance.
    pub fn with_clearance_m(mut self, clearance_m: f64) -> Self {
        self.set_clearance_m(clearance_m);
        self
    }

    /// Number of live obstacles (static and virtual).
    pub fn len(&self) -> usize {
        self.entries.iter().flatten().count()
    }

    /// True when there is no obstacle at all.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The obstacle `id`, if it exists (removed virtual ones do not).
    pub fn get(&self, id: ObstacleId) -> Option<&Obstacle> {
        self.entries.get(id).and_then(|e| e.as_ref()).map(|e| &e.obstacle)
    }

    /// When obstacle `id` is a concave polygon and `p` is outside it: each
    /// of its edges' closest points within `range_m` of `p`, as `(distance,
    /// unit direction toward p)` (see [`Polygon::faces_near`]), and true;
    /// false (and nothing) otherwise, where the nearest point alone is the
    /// obstacle's one face toward `p`.
    pub fn concave_faces(&self, id: ObstacleId, p: Vec2, range_m: f64, f: impl FnMut(f64, Vec2)) -> bool {
        let Some(Shape::Polygon(poly)) = self.get(id).map(|o| &o.shape) else { return false };
        if !poly.is_concave() || poly.contains(p) {
            return false;
        }
        poly.faces_near(p, range_m, f);
        true
    }

    /// Every live obstacle, in id order, for plotting and reports.
    pub fn obstacles(&self) -> impl Iterator<Item = ObstacleView<'_>> + '_ {
        self.entries.iter().enumerate().filter_map(|(id, e)| {
            e.as_ref().map(|e| ObstacleView { id, obstacle: &e.obstacle, is_virtual: e.is_virtual })
        })
    }

    /// The bounding box of every obstacle (virtual ones included), `None`
    /// for an empty world.
    pub fn bounds(&self) -> Option<Aabb> {
        self.bounds
    }

    fn recompute_bounds(&mut self) {
        self.bounds = self.entries.iter().flatten().filter_map(|e| e.bbox).reduce(Aabb::union);
    }

    /// Adds a static obstacle (map edits, tests).
    pub fn push(&mut self, obstacle: Obstacle) -> ObstacleId {
        self.push_entry(obstacle, false)
    }

    fn push_entry(&mut self, obstacle: Obstacle, is_virtual: bool) -> ObstacleId {
        let id = self.entries.len();
        let bbox = obstacle.bbox();
        self.index.insert(id, bbox);
        self.entries.push(Some(Entry { obstacle, is_virtual, bbox }));
        if let Some(b) = bbox {
            self.bounds = Some(self.bounds.map_or(b, |a| a.union(b)));
        }
        id
    }

    /// Every obstacle that blocks flight at `alt_m` metres up (its height is
    /// above `alt_m - clearance`) and lies within `range_m` of `p`, appended
    /// to `out`. Uses the spatial index: cost depends on the obstacles in
    /// range, not on the map's size.
    pub fn obstacles_near(&self, p: Vec2, alt_m: f64, range_m: f64, out: &mut Vec<ObstacleHit>) {
        self.for_each_near(p, alt_m, range_m, |id, e, q| {
            out.push(ObstacleHit {
                id,
                distance_m: q.signed_distance_m.max(0.0),
                closest: q.closest,
                away: q.away,
                is_virtual: e.is_virtual,
            });
        });
    }

    /// As [`World::obstacles_near`], with each hit's signed distance
    /// (negative inside: how deep) beside it.
    pub fn obstacles_near_signed(
        &self,
        p: Vec2,
        alt_m: f64,
        range_m: f64,
        out: &mut Vec<(ObstacleHit, f64)>,
    ) {
        self.for_each_near(p, alt_m, range_m, |id, e, q| {
            let hit = ObstacleHit {
                id,
                distance_m: q.signed_distance_m.max(0.0),
                closest: q.closest,
                away: q.away,
                is_virtual: e.is_virtual,
            };
            out.push((hit, q.signed_distance_m));
        });
    }

    fn for_each_near(
        &self,
        p: Vec2,
        alt_m: f64,
        range_m: f64,
        mut f: impl FnMut(ObstacleId, &Entry, ShapeQuery),
    ) {
        if !(p.x.is_finite() && p.y.is_finite()) {
            return;
        }
        self.index.for_each_near(p, range_m, |id| {
            let Some(Some(e)) = self.entries.get(id) else { return };
            if !e.obstacle.blocks_at(alt_m, self.clearance_m) {
                return;
            }
            let q = e.obstacle.query(p);
            if q.signed_distance_m.max(0.0) <= range_m {
                f(id, e, q);
            }
        });
    }

    /// The nearest blocking obstacle at `alt_m` (any distance) and its
    /// signed distance (negative inside); `None` when nothing blocks.
    pub fn nearest(&self, p: Vec2, alt_m: f64) -> Option<(ObstacleHit, f64)> {
        if !(p.x.is_finite() && p.y.is_finite()) {
            return None;
        }
        // Grow the search until a hit lies inside it; then no farther
        // obstacle can be nearer. The last round covers everything.
        let reach = self.bounds().map_or(0.0, |b| b.distance(p) + b.size().norm());
        let mut r = self.index.cell_m();
        loop {
            let mut best: Option<(ObstacleHit, f64)> = None;
            self.for_each_near(p, alt_m, r, |id, e, q| {
                if best.is_none_or(|b| q.signed_distance_m < b.1) {
                    let hit = ObstacleHit {
                        id,
                        distance_m: q.signed_distance_m.max(0.0),
                        closest: q.closest,
                        away: q.away,
                        is_virtual: e.is_virtual,
                    };
                    best = Some((hit, q.signed_distance_m));
                }
            });
            if best.is_some() || r > reach {
                return best;
            }
            r *= 4.0;
        }
    }

    /// Whether `p` is strictly outside every obstacle blocking at `alt_m`
    /// (`clearance > 0`, from the obstacles at `p` alone, not a search for
    /// the nearest one).
    fn is_outside_all(&self, p: Vec2, alt_m: f64) -> bool {
        let mut inside = false;
        self.for_each_near(p, alt_m, 0.0, |_, _, _| inside = true);
        !inside
    }

    /// Distance from `p` to the nearest blocking obstacle at `alt_m`,
    /// negative inside one, `f64::INFINITY` when there is none.
    pub fn clearance(&self, p: Vec2, alt_m: f64) -> f64 {
        self.nearest(p, alt_m).map_or(f64::INFINITY, |h| h.1)
    }

    /// The radius of the disc about `center` whose free area (outside every
    /// obstacle blocking at `alt_m`, sampled on a grid of `cell_m`) is at
    /// least `area_m2`, metres: where a formation that needs that much room
    /// settles. At most 4 x the radius of an empty disc of that area (a
    /// centre walled in all round gives that).
    pub fn free_disc_radius(&self, center: Vec2, alt_m: f64, area_m2: f64, cell_m: f64) -> f64 {
        let r0 = (area_m2.max(0.0) / std::f64::consts::PI).sqrt();
        let h = if cell_m.is_finite() && cell_m > 0.0 { cell_m } else { 1.0 };
        if !(r0.is_finite() && r0 > 0.0) || !(center.x.is_finite() && center.y.is_finite()) {
            return r0;
        }
        let r_max = 4.0 * r0;
        let k = (r_max / h).ceil() as i64;
        let mut free: Vec<f64> = Vec::new();
        for i in -k..=k {
            for j in -k..=k {
                let p = center + Vec2::new(i as f64 * h, j as f64 * h);
                let d = (p - center).norm();
                if d <= r_max && self.is_outside_all(p, alt_m) {
                    free.push(d);
                }
            }
        }
        free.sort_by(f64::total_cmp);
        let need = (area_m2 / (h * h)).ceil() as usize;
        free.get(need.saturating_sub(1)).copied().unwrap_or(r_max).max(r0)
    }

    /// Adds a virtual circular obstacle (a backtracking fill, a no-fly zone)
    /// at run time. It blocks at every altitude.
    pub fn add_virtual_circle(&mut self, center: Vec2, radius_m: f64) -> ObstacleId {
        let radius_m = if radius_m.is_finite() { radius_m.max(0.0) } else { 0.0 };
        self.push_entry(Obstacle::circle(center, radius_m, None).named("virtual"), true)
    }

    /// Removes a virtual obstacle; false if `id` is not a live virtual one
    /// (static obstacles cannot be removed this way).
    pub fn remove_virtual(&mut self, id: ObstacleId) -> bool {
        match self.entries.get(id) {
            Some(Some(e)) if e.is_virtual => {
                self.entries[id] = None;
                self.recompute_bounds();
                self.index.remove(id);
                true
            }
            _ => false,
        }
    }

    /// Removes every virtual obstacle.
    pub fn clear_virtual(&mut self) {
        let ids: Vec<ObstacleId> = self.virtual_circles().map(|(id, _, _)| id).collect();
        for id in ids {
            self.remove_virtual(id);
        }
    }

    /// The live virtual circles: (id, centre, radius in metres).
    pub fn virtual_circles(&self) -> impl Iterator<Item = (ObstacleId, Vec2, f64)> + '_ {
        self.obstacles().filter(|v| v.is_virtual).filter_map(|v| match v.obstacle.shape {
            Shape::Circle { center, radius_m } => Some((v.id, center, radius_m)),
            _ => None,
        })
    }

    /// Whether the straight segment `a`-`b` stays at least `margin_m` from
    /// every obstacle blocking at `alt_m`. Exact for circles, polygons and
    /// boxes; grids are sampled every quarter cell.
    pub fn segment_clear(&self, a: Vec2, b: Vec2, alt_m: f64, margin_m: f64) -> bool {
        if !(a.x.is_finite() && a.y.is_finite() && b.x.is_finite() && b.y.is_finite()) {
            return false;
        }
        let mid = (a + b) / 2.0;
        let reach = (b - a).norm() / 2.0 + margin_m.max(0.0);
        let mut clear = true;
        self.index.for_each_near(mid, reach, |id| {
            if !clear {
                return;
            }
            let Some(Some(e)) = self.entries.get(id) else { return };
            if e.obstacle.blocks_at(alt_m, self.clearance_m)
                && e.obstacle.segment_distance(a, b) < margin_m.max(0.0).max(f64::MIN_POSITIVE)
            {
                clear = false;
            }
        });
        clear
    }

    /// Boolean occupancy of `bbox` at `alt_m`, with square cells of
    /// `cell_m`: a cell is blocked when its centre is within `inflate_m` of
    /// (or inside) a blocking obstacle. For the grid wavefront shortest
    /// path; rows run north, columns east from `bbox.min`.
    pub fn rasterize(&self, bbox: Aabb, cell_m: f64, alt_m: f64, inflate_m: f64) -> OccupancyRaster {
        let cell_m = if cell_m.is_finite() && cell_m > 0.0 { cell_m } else { 1.0 };
        let size = bbox.size();
        let rows = ((size.x / cell_m).ceil().max(1.0) as usize).min(1 << 14);
        let cols = ((size.y / cell_m).ceil().max(1.0) as usize).min(1 << 14);
        let mut r = OccupancyRaster::new(bbox.min, cell_m, rows, cols);
        let inflate_m = if inflate_m.is_finite() { inflate_m } else { 0.0 };
        for e in self.entries.iter().flatten() {
            if !e.obstacle.blocks_at(alt_m, self.clearance_m) {
                continue;
            }
            let Some(ob) = e.bbox else { continue };
            let ob = ob.inflate(inflate_m.max(0.0));
            if !ob.intersects(&r.bbox()) {
                continue;
            }
            let lo = ((ob.min - r.origin) / cell_m).map(|v| v.floor().max(0.0));
            let hi = ((ob.max - r.origin) / cell_m).map(|v| v.ceil());
            let (i0, j0) = (lo.x as usize, lo.y as usize);
            let (i1, j1) = ((hi.x.max(0.0) as usize).min(rows), (hi.y.max(0.0) as usize).min(cols));
            let rows_of = RowMarker { obstacle: &e.obstacle, origin: r.origin, cell_m, inflate_m };
            for i in i0..i1 {
                rows_of.mark(i, &mut r.cells[i * cols..(i + 1) * cols], j0, j1);
            }
        }
        r
    }
}

/// Marks one obstacle's cells of a raster row: those whose centre is within
/// `inflate_m` of it. The urban map's fill checks rasterize 250 000 cells at
/// a time with hundreds of fills in them, so a row is not evaluated cell by
/// cell where the shape says which cells must agree.
struct RowMarker<'a> {
    obstacle: &'a Obstacle,
    origin: Vec2,
    cell_m: f64,
    inflate_m: f64,
}

impl RowMarker<'_> {
    /// How much nearer than its signed distance allows a skipped cell is
    /// kept to the per-cell answer, metres (rounding is ~1e-12).
    const SKIP_MARGIN_M: f64 = 1e-9;

    fn center(&self, i: usize, j: usize) -> Vec2 {
        self.origin + Vec2::new((i as f64 + 0.5) * self.cell_m, (j as f64 + 0.5) * self.cell_m)
    }

    /// Row `i`, columns `j0..j1` (none when the obstacle's box only touches
    /// the raster's edge).
    fn mark(&self, i: usize, row: &mut [bool], j0: usize, j1: usize) {
        if j0 >= j1 {
            return;
        }
        match self.obstacle.shape {
            Shape::Circle { center, radius_m } => self.mark_disc(i, row, j0, j1, center, radius_m),
            _ if self.obstacle.distance_is_exact() => self.mark_by_distance(i, row, j0, j1),
            _ => {
                for (j, cell) in row.iter_mut().enumerate().take(j1).skip(j0) {
                    if !*cell && self.obstacle.signed_distance(self.center(i, j)) <= self.inflate_m {
                        *cell = true;
                    }
                }
            }
        }
    }

    /// A disc crosses a row in one run holding the column nearest its
    /// centre (the cell holding it, or a neighbour on a tie): from any cell
    /// of the run, bisect out to both ends. The distance as the circle's
    /// query computes it.
    fn mark_disc(&self, i: usize, row: &mut [bool], j0: usize, j1: usize, center: Vec2, radius_m: f64) {
        let near = |j: usize| (self.center(i, j) - center).norm() - radius_m <= self.inflate_m;
        let jc =
            ((center.y - self.origin.y) / self.cell_m).floor().clamp(j0 as f64, (j1 - 1) as f64) as usize;
        let pivot = [jc, jc.saturating_sub(1).max(j0), (jc + 1).min(j1 - 1)].into_iter().find(|&j| near(j));
        if let Some(pivot) = pivot {
            let a = first_where(j0, pivot, near);
            let b = first_where(pivot + 1, j1, |j| !near(j));
            row[a..b].fill(true);
        }
    }

    /// A true signed distance changes by at most the distance moved: one
    /// evaluation settles every cell it reaches past or short of the
    /// inflation (less a margin far above rounding).
    fn mark_by_distance(&self, i: usize, row: &mut [bool], j0: usize, j1: usize) {
        let mut j = j0;
        while j < j1 {
            let d = self.obstacle.signed_distance(self.center(i, j));
            j += if d <= self.inflate_m {
                let m = ((self.inflate_m - d - Self::SKIP_MARGIN_M) / self.cell_m).floor().max(0.0) as usize;
                let end = (j + m + 1).min(j1);
                row[j..end].fill(true);
                end - j
            } else {
                let m = ((d - self.inflate_m - Self::SKIP_MARGIN_M) / self.cell_m).ceil() - 1.0;
                1 + if m > 0.0 { m as usize } else { 0 }
            };
        }
    }
}

/// The first `j` in `lo..hi` where `pred` holds, `hi` when none, for a
/// `pred` false and then true along the range.
fn first_where(mut lo: usize, mut hi: usize, pred: impl Fn(usize) -> bool) -> usize {
    while lo < hi {
        let mid = lo + (hi - lo) / 2;
        if pred(mid) {
            hi = mid;
        } else {
            lo = mid + 1;
        }
    }
    lo
}

#[cfg(test)]
mod tests {
    use super::*;

    fn v(x: f64, y: f64) -> Vec2 {
        Vec2::new(x, y)
    }

    #[test]
    fn rasterize_is_every_cell_centre_within_the_inflation() {
        // Each shape (a concave polygon too) skips cells by its signed
        // distance; the raster must still be exactly the cells whose centre
        // is within `inflate` of some obstacle.
        let poly =
            |pts: &[(f64, f64)]| Polygon::new(pts.iter().map(|&(x, y)| v(x, y)).collect()).expect("polygon");
        let obstacles = vec![
            Obstacle::circle(v(3.3, 4.1), 2.7, None),
            // Its box starts exactly on the `touch` window's east edge.
            Obstacle::circle(v(3.0, 4.0), 2.0, None),
            Obstacle::rect(v(-9.0, -2.0), v(-4.5, 6.2), None),
            Obstacle::polygon(poly(&[(10.0, -8.0), (16.0, -6.0), (13.0, -1.0)]), None),
            Obstacle::polygon(
                poly(&[(-5.0, -12.0), (5.0, -12.0), (5.0, -9.0), (-2.0, -9.0), (-2.0, -3.0), (-5.0, -3.0)]),
                None,
            ),
        ];
        let w = World::new(obstacles.clone());
        let whole = Aabb::new(v(-14.0, -15.0), v(20.0, 11.0));
        // A window cutting through every shape (the disc's centre outside it),
        // and one whose east edge a disc's box only touches.
        let cut = Aabb::new(v(-7.0, -10.5), v(14.0, 3.0));
        let touch = Aabb::new(v(0.0, -3.0), v(8.0, 2.0));
        for (bbox, cell, inflate) in [
            (whole, 0.37, 0.0),
            (whole, 0.5, 1.3),
            (whole, 1.1, 2.9),
            (cut, 0.29, 0.7),
            (cut, 0.83, 1.9),
            (touch, 0.5, 0.0),
        ] {
            let r = w.rasterize(bbox, cell, 10.0, inflate);
            for i in 0..r.rows {
                for j in 0..r.cols {
                    let c = r.cell_center(i, j);
                    let want = obstacles.iter().any(|o| o.signed_distance(c) <= inflate);
                    assert_eq!(r.cells[i * r.cols + j], want, "cell {cell} inflate {inflate} at {c:?}");
                }
            }
        }
    }

    #[test]
    fn height_and_clearance_decide_blocking() {
        let w = World::new(vec![
            Obstacle::circle(v(0., 0.), 5.0, Some(20.0)),
            Obstacle::circle(v(30., 0.), 5.0, None),
        ]);
        let mut hits = Vec::new();
        // 20 m tall, cruise 30 m, clearance 5: flown over.
        w.obstacles_near(v(10., 0.), 30.0, 100.0, &mut hits);
        assert_eq!(hits.iter().map(|h| h.id).collect::<Vec<_>>(), vec![1]);
        hits.clear();
        // cruise 24 m: 20 > 19, blocks.
        w.obstacles_near(v(10., 0.), 24.0, 100.0, &mut hits);
        assert_eq!(hits.len(), 2);
        assert!((w.clearance(v(10., 0.), 24.0) - 5.0).abs() < 1e-12);
    }

    #[test]
    fn virtual_circles_are_indexed_and_removable() {
        let mut w = World::new(vec![Obstacle::rect(v(0., 0.), v(10., 10.), None)]);
        let id = w.add_virtual_circle(v(500., 500.), 3.0);
        let mut hits = Vec::new();
        w.obstacles_near(v(505., 500.), 10.0, 4.0, &mut hits);
        assert_eq!(hits.len(), 1);
        assert!(hits[0].is_virtual);
        assert!((hits[0].distance_m - 2.0).abs() < 1e-12);
        assert_eq!(w.virtual_circles().count(), 1);
        assert!(w.remove_virtual(id));
        assert!(!w.remove_virtual(id));
        assert!(!w.remove_virtual(0));
        hits.clear();
        w.obstacles_near(v(505., 500.), 10.0, 4.0, &mut hits);
        assert!(hits.is_empty());
    }

    #[test]
    fn segment_and_raster() {
        let w = World::new(vec![Obstacle::rect(v(10., -5.), v(20., 5.), None)]);
        assert!(!w.segment_clear(v(0., 0.), v(30., 0.), 10.0, 0.0));
        assert!(w.segment_clear(v(0., 10.), v(30., 10.), 10.0, 4.0));
        assert!(!w.segment_clear(v(0., 10.), v(30., 10.), 10.0, 6.0));
        let r = w.rasterize(Aabb::new(v(0., -10.), v(30., 10.)), 1.0, 10.0, 0.0);
        assert_eq!(r.occupied_count(), 100);
        assert!(r.is_occupied(15, 10));
        assert!(!r.is_occupied(5, 10));
    }
}
