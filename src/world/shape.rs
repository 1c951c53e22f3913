//! Obstacle shapes and their exact closest-point queries.

use super::geometry::{distance_to_segment, Aabb, Polygon, EPS_M};
use super::grid::DistanceGrid;
use crate::frame::Vec2;
use std::sync::Arc;

/// The footprint of an obstacle in the horizontal plane. This is also what
/// a plotter draws (see [`crate::world::World::obstacles`]).
#[derive(Debug, Clone)]
pub enum Shape {
    /// A disc.
    Circle {
        /// Centre, mission frame.
        center: Vec2,
        /// Radius, metres.
        radius_m: f64,
    },
    /// A simple polygon (concave allowed), counter-clockwise.
    Polygon(Polygon),
    /// An axis-aligned rectangle (its corners: [`Aabb::corners`]).
    Box(Aabb),
    /// An occupancy grid with its distance field; shared, since it can be
    /// large and worlds are cloned per simulation run.
    Grid(Arc<DistanceGrid>),
}

/// One obstacle: a footprint and how tall it is.
#[derive(Debug, Clone)]
pub struct Obstacle {
    /// The footprint.
    pub shape: Shape,
    /// Height above the mission origin's altitude, metres; `None` blocks at
    /// every altitude.
    pub height_m: Option<f64>,
    /// A label for plots and logs (building id, feature index...).
    pub name: Option<String>,
}

/// Signed distance (negative inside), closest boundary point and outward
/// unit direction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShapeQuery {
    /// Metres, negative inside.
    pub signed_distance_m: f64,
    /// The nearest boundary point.
    pub closest: Vec2,
    /// Unit vector out of the obstacle toward the query point (inside: the
    /// nearest way out).
    pub away: Vec2,
}

impl Obstacle {
    /// A circle.
    pub fn circle(center: Vec2, radius_m: f64, height_m: Option<f64>) -> Self {
        Self { shape: Shape::Circle { center, radius_m }, height_m, name: None }
    }

    /// A polygon footprint.
    pub fn polygon(polygon: Polygon, height_m: Option<f64>) -> Self {
        Self { shape: Shape::Polygon(polygon), height_m, name: None }
    }

    /// An axis-aligned box from two corners in any order.
    pub fn rect(a: Vec2, b: Vec2, height_m: Option<f64>) -> Self {
        Self { shape: Shape::Box(Aabb::new(a, b)), height_m, name: None }
    }

    /// An occupancy grid obstacle.
    pub fn grid(grid: DistanceGrid, height_m: Option<f64>) -> Self {
        Self { shape: Shape::Grid(Arc::new(grid)), height_m, name: None }
    }

    /// The same obstacle with a label.
    pub fn named(mut self, name: impl Into<String>) -> Self {
        self.name = Some(name.into());
        self
    }

    /// Whether it blocks flight at `alt_m` given the vertical `clearance_m`:
    /// taller than `alt_m - clearance_m`, or of unknown height.
    pub fn blocks_at(&self, alt_m: f64, clearance_m: f64) -> bool {
        self.height_m.is_none_or(|h| h > alt_m - clearance_m)
    }

    /// The bounding box of the footprint (for a grid: of its occupied
    /// cells; `None` for a grid with none).
    pub fn bbox(&self) -> Option<Aabb> {
        match &self.shape {
            Shape::Circle { center, radius_m } => Some(Aabb::new(
                center - Vec2::new(*radius_m, *radius_m),
                center + Vec2::new(*radius_m, *radius_m),
            )),
            Shape::Polygon(p) => Some(p.bbox()),
            Shape::Box(b) => Some(*b),
            Shape::Grid(g) => g.occupied_bbox(),
        }
    }

    /// Exact closest-point query (grids: interpolated distance field).
    pub fn query(&self, p: Vec2) -> ShapeQuery {
        match &self.shape {
            Shape::Circle { center, radius_m } => {
                let d = p - center;
                let n = d.norm();
                let away = if n > EPS_M { d / n } else { Vec2::new(1.0, 0.0) };
                ShapeQuery { signed_distance_m: n - radius_m, closest: center + away * *radius_m, away }
            }
            Shape::Polygon(poly) => {
                let (sd, q, away) = poly.query(p);
                ShapeQuery { signed_distance_m: sd, closest: q, away }
            }
            Shape::Box(b) => box_query(b, p),
            Shape::Grid(g) => {
                let (sd, away) = g.query(p);
                let closest = if sd.is_finite() { p - away * sd } else { p };
                ShapeQuery { signed_distance_m: sd, closest, away }
            }
        }
    }

    /// Whether [`Obstacle::signed_distance`] is the exact Euclidean one
    /// (circles, polygons, boxes; not a grid's interpolated field): then it
    /// changes by at most the distance moved.
    pub fn distance_is_exact(&self) -> bool {
        !matches!(self.shape, Shape::Grid(_))
    }

    /// Signed distance only (negative inside).
    pub fn signed_distance(&self, p: Vec2) -> f64 {
        match &self.shape {
            Shape::Grid(g) => g.signed_distance(p),
            _ => self.query(p).signed_distance_m,
        }
    }

    /// Distance from the segment `a`-`b` to the footprint, 0 when the
    /// segment enters it. Exact for circles, polygons and boxes; for a grid,
    /// the minimum of the field sampled every quarter cell (clamped at 0).
    pub fn segment_distance(&self, a: Vec2, b: Vec2) -> f64 {
        match &self.shape {
            Shape::Circle { center, radius_m } => (distance_to_segment(*center, a, b) - radius_m).max(0.0),
            Shape::Polygon(poly) => poly.segment_distance(a, b),
            Shape::Box(bx) => {
                if bx.contains(a) || bx.contains(b) {
                    return 0.0;
                }
                let c = bx.corners();
                (0..4)
                    .map(|i| super::geometry::segment_segment_distance(a, b, c[i], c[(i + 1) % 4]))
                    .fold(f64::INFINITY, f64::min)
            }
            Shape::Grid(g) => {
                let step = 0.25 * g.raster().cell_m;
                let n = (((b - a).norm() / step).ceil() as usize).clamp(1, 1_000_000);
                (0..=n)
                    .map(|k| g.signed_distance(a + (b - a) * (k as f64 / n as f64)))
                    .fold(f64::INFINITY, f64::min)
                    .max(0.0)
            }
        }
    }
}

fn box_query(b: &Aabb, p: Vec2) -> ShapeQuery {
    let inside = b.contains(p);
    if !inside {
        let q = Vec2::new(p.x.clamp(b.min.x, b.max.x), p.y.clamp(b.min.y, b.max.y));
        let d = p - q;
        let n = d.norm();
        // n > 0 here unless p is on the boundary, which counts as inside.
        let away = if n > EPS_M { d / n } else { Vec2::new(1.0, 0.0) };
        return ShapeQuery { signed_distance_m: n, closest: q, away };
    }
    // Inside: the nearest face.
    let faces = [
        (p.x - b.min.x, Vec2::new(-1.0, 0.0), Vec2::new(b.min.x, p.y)),
        (b.max.x - p.x, Vec2::new(1.0, 0.0), Vec2::new(b.max.x, p.y)),
        (p.y - b.min.y, Vec2::new(0.0, -1.0), Vec2::new(p.x, b.min.y)),
        (b.max.y - p.y, Vec2::new(0.0, 1.0), Vec2::new(p.x, b.max.y)),
    ];
    let mut best = faces[0];
    for f in &faces[1..] {
        if f.0 < best.0 {
            best = *f;
        }
    }
    ShapeQuery { signed_distance_m: -best.0, closest: best.2, away: best.1 }
}
