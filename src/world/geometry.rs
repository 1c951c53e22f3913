//! Planar geometry in the mission frame: bounding boxes, segments and simple
//! polygons, with exact closest-point queries.

use crate::frame::Vec2;

/// Lengths below this are treated as zero (metres): directions are not
/// normalised from shorter vectors, so no query can return NaN.
pub const EPS_M: f64 = 1e-12;

/// An axis-aligned rectangle in the mission frame (`x` north, `y` east).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    /// South-west corner (smallest north, smallest east).
    pub min: Vec2,
    /// North-east corner.
    pub max: Vec2,
}

impl Aabb {
    /// The box spanning two corners given in any order.
    pub fn new(a: Vec2, b: Vec2) -> Self {
        Self { min: Vec2::new(a.x.min(b.x), a.y.min(b.y)), max: Vec2::new(a.x.max(b.x), a.y.max(b.y)) }
    }

    /// The smallest box holding every point; `None` for no points.
    pub fn from_points(points: &[Vec2]) -> Option<Self> {
        let first = *points.first()?;
        Some(points.iter().fold(Self { min: first, max: first }, |b, p| b.include(*p)))
    }

    /// This box grown to hold `p`.
    pub fn include(self, p: Vec2) -> Self {
        Self {
            min: Vec2::new(self.min.x.min(p.x), self.min.y.min(p.y)),
            max: Vec2::new(self.max.x.max(p.x), self.max.y.max(p.y)),
        }
    }

    /// The smallest box holding both.
    pub fn union(self, o: Self) -> Self {
        self.include(o.min).include(o.max)
    }

    /// This box grown by `m` metres on every side.
    pub fn inflate(self, m: f64) -> Self {
        Self { min: self.min - Vec2::new(m, m), max: self.max + Vec2::new(m, m) }
    }

    /// Distance from `p` to the box (0 inside): a lower bound on the distance
    /// to anything the box holds, which is what lets the spatial index skip
    /// obstacles.
    pub fn distance(&self, p: Vec2) -> f64 {
        let (dx, dy) = self.gaps(p);
        dx.hypot(dy)
    }

    /// `self.distance(p) <= r`, deciding most boxes without the `hypot`
    /// (a call into libm, on a hot path of the spatial index): the
    /// distance is at least each axis gap (rounding cannot take `hypot`
    /// below the larger one) and is exactly the other gap when one is zero.
    #[inline]
    pub fn within(&self, p: Vec2, r: f64) -> bool {
        let (dx, dy) = self.gaps(p);
        if dx > r || dy > r {
            return false;
        }
        if dx == 0.0 {
            return dy <= r;
        }
        if dy == 0.0 {
            return dx <= r;
        }
        dx.hypot(dy) <= r
    }

    /// How far `p` is outside the box along each axis (0 inside its span).
    #[inline]
    fn gaps(&self, p: Vec2) -> (f64, f64) {
        let dx = (self.min.x - p.x).max(p.x - self.max.x).max(0.0);
        let dy = (self.min.y - p.y).max(p.y - self.max.y).max(0.0);
        (dx, dy)
    }

    /// True when the boxes overlap (touching counts).
    pub fn intersects(&self, o: &Self) -> bool {
        self.min.x <= o.max.x && o.min.x <= self.max.x && self.min.y <= o.max.y && o.min.y <= self.max.y
    }

    /// True when `p` is inside or on the box.
    pub fn contains(&self, p: Vec2) -> bool {
        p.x >= self.min.x && p.x <= self.max.x && p.y >= self.min.y && p.y <= self.max.y
    }

    /// The four corners, counter-clockwise in (north, east) coordinates
    /// starting at `min`.
    pub fn corners(&self) -> [Vec2; 4] {
        [self.min, Vec2::new(self.max.x, self.min.y), self.max, Vec2::new(self.min.x, self.max.y)]
    }

    /// Width along north and east, metres.
    pub fn size(&self) -> Vec2 {
        self.max - self.min
    }
}

/// The closest point to `p` on segment `a`-`b` and its parameter in [0, 1].
pub fn closest_on_segment(p: Vec2, a: Vec2, b: Vec2) -> (Vec2, f64) {
    let d = b - a;
    let len2 = d.norm_squared();
    if len2 <= EPS_M * EPS_M {
        return (a, 0.0);
    }
    let t = ((p - a).dot(&d) / len2).clamp(0.0, 1.0);
    (a + d * t, t)
}

/// Distance from `p` to the segment `a`-`b`.
pub fn distance_to_segment(p: Vec2, a: Vec2, b: Vec2) -> f64 {
    (p - closest_on_segment(p, a, b).0).norm()
}

fn cross(a: Vec2, b: Vec2) -> f64 {
    a.x * b.y - a.y * b.x
}

fn orient(a: Vec2, b: Vec2, c: Vec2) -> f64 {
    cross(b - a, c - a)
}

fn on_segment(p: Vec2, a: Vec2, b: Vec2) -> bool {
    p.x >= a.x.min(b.x) && p.x <= a.x.max(b.x) && p.y >= a.y.min(b.y) && p.y <= a.y.max(b.y)
}

/// True when segments `a`-`b` and `c`-`d` share at least one point.
pub fn segments_intersect(a: Vec2, b: Vec2, c: Vec2, d: Vec2) -> bool {
    let (d1, d2, d3, d4) = (orient(c, d, a), orient(c, d, b), orient(a, b, c), orient(a, b, d));
    if ((d1 > 0.0 && d2 < 0.0) || (d1 < 0.0 && d2 > 0.0))
        && ((d3 > 0.0 && d4 < 0.0) || (d3 < 0.0 && d4 > 0.0))
    {
        return true;
    }
    (d1 == 0.0 && on_segment(a, c, d))
        || (d2 == 0.0 && on_segment(b, c, d))
        || (d3 == 0.0 && on_segment(c, a, b))
        || (d4 == 0.0 && on_segment(d, a, b))
}

/// Distance between segments `a`-`b` and `c`-`d` (0 when they cross).
pub fn segment_segment_distance(a: Vec2, b: Vec2, c: Vec2, d: Vec2) -> f64 {
    if segments_intersect(a, b, c, d) {
        return 0.0;
    }
    distance_to_segment(a, c, d)
        .min(distance_to_segment(b, c, d))
        .min(distance_to_segment(c, a, b))
        .min(distance_to_segment(d, a, b))
}

/// Why a list of points is not a usable polygon footprint.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PolygonError {
    /// Fewer than three distinct vertices remain after dropping repeats.
    #[error("a polygon needs at least 3 distinct points, got {0}")]
    TooFewPoints(usize),
    /// A coordinate is NaN or infinite.
    #[error("point {0} is not finite")]
    NotFinite(usize),
    /// All points on one line: no inside.
    #[error("the polygon has zero area (its points are collinear)")]
    ZeroArea,
    /// Two edges that are not neighbours touch or cross.
    #[error("the polygon is not simple: edge {0} (from point {0}) meets edge {1} (from point {1})")]
    SelfIntersecting(usize, usize),
}

/// A simple polygon (concave allowed), stored counter-clockwise in
/// (north, east) coordinates so that every edge's outward normal is the edge
/// direction turned clockwise.
#[derive(Debug, Clone, PartialEq)]
pub struct Polygon {
    points: Vec<Vec2>,
    /// Unit outward normal of edge i (points i -> i+1).
    normals: Vec<Vec2>,
    bbox: Aabb,
    area_m2: f64,
    /// It has a reflex vertex: a point outside it may be near two of its
    /// edges at once (see [`Polygon::faces_near`]).
    concave: bool,
}

/// Twice the signed area, positive for counter-clockwise in (x, y).
fn signed_area2(points: &[Vec2]) -> f64 {
    let n = points.len();
    (0..n).map(|i| cross(points[i], points[(i + 1) % n])).sum()
}

impl Polygon {
    /// Validates a footprint: finite points, repeats (and a closing point
    /// equal to the first) dropped, at least three vertices, non-zero area,
    /// no two non-adjacent edges touching. Either orientation is accepted and
    /// stored counter-clockwise. The check is O(n^2) in the vertex count,
    /// paid once on load.
    pub fn new(points: Vec<Vec2>) -> Result<Self, PolygonError> {
        if let Some(i) = points.iter().position(|p| !(p.x.is_finite() && p.y.is_finite())) {
            return Err(PolygonError::NotFinite(i));
        }
        let mut pts: Vec<Vec2> = Vec::with_capacity(points.len());
        for p in points {
            if pts.last().is_none_or(|q: &Vec2| (p - q).norm() > 1e-9) {
                pts.push(p);
            }
        }
        while pts.len() > 1 && (pts[0] - pts[pts.len() - 1]).norm() <= 1e-9 {
            pts.pop();
        }
        if pts.len() < 3 {
            return Err(PolygonError::TooFewPoints(pts.len()));
        }
        let a2 = signed_area2(&pts);
        let bbox = Aabb::from_points(&pts).ok_or(PolygonError::TooFewPoints(0))?;
        let scale = bbox.size().norm().max(1e-9);
        if a2.abs() <= 1e-12 * scale * scale {
            return Err(PolygonError::ZeroArea);
        }
        let n = pts.len();
        for i in 0..n {
            let (a, b) = (pts[i], pts[(i + 1) % n]);
            for j in (i + 1)..n {
                let adjacent = j == i + 1 || (i == 0 && j == n - 1);
                if adjacent {
                    // Neighbours share a vertex; they only fail when they
                    // fold back onto each other.
                    let (c, d) = (pts[j], pts[(j + 1) % n]);
                    let (shared, pa, pb) = if j == i + 1 { (b, a, d) } else { (a, b, c) };
                    let (u, v) = (pa - shared, pb - shared);
                    if cross(u, v).abs() <= 1e-12 * u.norm() * v.norm() && u.dot(&v) > 0.0 {
                        return Err(PolygonError::SelfIntersecting(i.min(j), i.max(j)));
                    }
                    continue;
                }
                let (c, d) = (pts[j], pts[(j + 1) % n]);
                if segments_intersect(a, b, c, d) {
                    return Err(PolygonError::SelfIntersecting(i, j));
                }
            }
        }
        if a2 < 0.0 {
            pts.reverse();
        }
        let normals = (0..n)
            .map(|i| {
                let d = pts[(i + 1) % n] - pts[i];
                Vec2::new(d.y, -d.x) / d.norm()
            })
            .collect();
        let concave = (0..n).any(|i| {
            let (a, b, c) = (pts[(i + n - 1) % n], pts[i], pts[(i + 1) % n]);
            cross(b - a, c - b) < 0.0
        });
        Ok(Self { points: pts, normals, bbox, area_m2: a2.abs() / 2.0, concave })
    }

    /// The vertices, counter-clockwise in (north, east), not closed.
    pub fn points(&self) -> &[Vec2] {
        &self.points
    }

    /// The bounding box.
    pub fn bbox(&self) -> Aabb {
        self.bbox
    }

    /// Area, square metres.
    pub fn area_m2(&self) -> f64 {
        self.area_m2
    }

    /// Even-odd point-in-polygon test (boundary points may go either way;
    /// the signed distance there is 0 regardless).
    pub fn contains(&self, p: Vec2) -> bool {
        if !self.bbox.contains(p) {
            return false;
        }
        let n = self.points.len();
        let mut inside = false;
        let mut j = n - 1;
        for i in 0..n {
            let (a, b) = (self.points[i], self.points[j]);
            if (a.y > p.y) != (b.y > p.y) {
                let x = a.x + (p.y - a.y) * (b.x - a.x) / (b.y - a.y);
                if p.x < x {
                    inside = !inside;
                }
            }
            j = i;
        }
        inside
    }

    /// The closest boundary point and the index of the edge it lies on.
    pub fn closest_boundary(&self, p: Vec2) -> (Vec2, usize) {
        let n = self.points.len();
        let mut best = (self.points[0], 0usize, f64::INFINITY);
        for i in 0..n {
            let (q, _) = closest_on_segment(p, self.points[i], self.points[(i + 1) % n]);
            let d2 = (p - q).norm_squared();
            if d2 < best.2 {
                best = (q, i, d2);
            }
        }
        (best.0, best.1)
    }

    /// Whether it has a reflex vertex.
    pub fn is_concave(&self) -> bool {
        self.concave
    }

    /// For a point `p` outside: each edge's closest point within `range_m`
    /// of it, as `(distance, unit direction from that point toward p)`,
    /// edge by edge. Inside a concave polygon's notch a point is near two
    /// walls at once, and the nearest point alone says nothing of the
    /// other.
    pub fn faces_near(&self, p: Vec2, range_m: f64, mut f: impl FnMut(f64, Vec2)) {
        let n = self.points.len();
        for i in 0..n {
            let (q, _) = closest_on_segment(p, self.points[i], self.points[(i + 1) % n]);
            let d = (p - q).norm();
            if d <= range_m {
                f(d, if d > EPS_M { (p - q) / d } else { self.normals[i] });
            }
        }
    }

    /// Outward unit normal of edge `i`.
    pub fn edge_normal(&self, i: usize) -> Vec2 {
        self.normals[i % self.normals.len()]
    }

    /// Signed distance (negative inside), closest boundary point and the
    /// outward unit direction toward `p` (inside: toward the nearest way out).
    pub fn query(&self, p: Vec2) -> (f64, Vec2, Vec2) {
        let (q, edge) = self.closest_boundary(p);
        let d = (p - q).norm();
        let inside = self.contains(p);
        let away = if d > EPS_M {
            if inside {
                (q - p) / d
            } else {
                (p - q) / d
            }
        } else {
            self.edge_normal(edge)
        };
        (if inside { -d } else { d }, q, away)
    }

    /// Distance from segment `a`-`b` to the polygon (0 when it enters).
    pub fn segment_distance(&self, a: Vec2, b: Vec2) -> f64 {
        if self.contains(a) || self.contains(b) {
            return 0.0;
        }
        let n = self.points.len();
        (0..n)
            .map(|i| segment_segment_distance(a, b, self.points[i], self.points[(i + 1) % n]))
            .fold(f64::INFINITY, f64::min)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn v(x: f64, y: f64) -> Vec2 {
        Vec2::new(x, y)
    }

    #[test]
    fn rejects_bowtie_and_accepts_clockwise() {
        let bow = Polygon::new(vec![v(0., 0.), v(2., 2.), v(2., 0.), v(0., 1.)]);
        assert!(matches!(bow, Err(PolygonError::SelfIntersecting(..))));
        let cw = Polygon::new(vec![v(0., 0.), v(0., 1.), v(1., 1.), v(1., 0.), v(0., 0.)]).unwrap();
        assert!(signed_area2(cw.points()) > 0.0);
        assert_eq!(cw.points().len(), 4);
        assert!((cw.area_m2() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn rejects_degenerate() {
        assert!(matches!(Polygon::new(vec![v(0., 0.), v(1., 1.), v(2., 2.)]), Err(PolygonError::ZeroArea)));
        assert!(matches!(
            Polygon::new(vec![v(0., 0.), v(0., 0.), v(1., 1.)]),
            Err(PolygonError::TooFewPoints(2))
        ));
        assert!(matches!(
            Polygon::new(vec![v(0., f64::NAN), v(0., 0.), v(1., 1.)]),
            Err(PolygonError::NotFinite(0))
        ));
    }

    #[test]
    fn inside_points_to_nearest_edge() {
        let sq = Polygon::new(vec![v(0., 0.), v(10., 0.), v(10., 10.), v(0., 10.)]).unwrap();
        let (sd, q, away) = sq.query(v(9., 5.));
        assert!((sd + 1.0).abs() < 1e-12);
        assert!((q - v(10., 5.)).norm() < 1e-12);
        assert!((away - v(1., 0.)).norm() < 1e-12);
        let (sd, _, away) = sq.query(v(10., 5.));
        assert_eq!(sd, 0.0);
        assert!((away - v(1., 0.)).norm() < 1e-12);
    }
}
