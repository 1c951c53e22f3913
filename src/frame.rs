//! Mission frame: NED metres about a geodetic origin, and WGS84 <-> NED.
//!
//! Every vehicle reports `LOCAL_POSITION_NED` about its own EKF origin; the
//! commander converts those to one mission frame so that vehicles with
//! different homes fly one formation. Conversions go through ECEF (exact on
//! the WGS84 ellipsoid), not a flat-earth approximation, so that origins tens
//! of kilometres apart still align to the millimetre.

use serde::{Deserialize, Serialize};

/// A horizontal vector in the mission frame: `x` north, `y` east, metres.
pub type Vec2 = nalgebra::Vector2<f64>;
/// A vector in the mission frame: north, east, down, metres.
pub type Vec3 = nalgebra::Vector3<f64>;

const WGS84_A: f64 = 6_378_137.0;
const WGS84_F: f64 = 1.0 / 298.257_223_563;
const WGS84_E2: f64 = WGS84_F * (2.0 - WGS84_F);
/// The Earth's mean radius (IUGG), metres: for great-circle distances.
const MEAN_EARTH_RADIUS_M: f64 = 6_371_008.8;

/// A point on the WGS84 ellipsoid: degrees, and metres above mean sea level.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Geodetic {
    /// Latitude, degrees north.
    pub lat_deg: f64,
    /// Longitude, degrees east.
    pub lon_deg: f64,
    /// Altitude above mean sea level, metres (treated as ellipsoidal height:
    /// the geoid offset is common to nearby origins and cancels out).
    pub alt_m: f64,
}

impl Geodetic {
    /// A geodetic point from degrees and metres.
    pub fn new(lat_deg: f64, lon_deg: f64, alt_m: f64) -> Self {
        Self { lat_deg, lon_deg, alt_m }
    }

    /// From MAVLink integer fields: degE7 and millimetres (GPS_GLOBAL_ORIGIN,
    /// HOME_POSITION, GLOBAL_POSITION_INT).
    pub fn from_mavlink(lat_e7: i32, lon_e7: i32, alt_mm: i32) -> Self {
        Self::new(lat_e7 as f64 * 1e-7, lon_e7 as f64 * 1e-7, alt_mm as f64 * 1e-3)
    }

    /// To MAVLink integer fields: (degE7, degE7, millimetres).
    pub fn to_mavlink(&self) -> (i32, i32, i32) {
        (
            (self.lat_deg * 1e7).round() as i32,
            (self.lon_deg * 1e7).round() as i32,
            (self.alt_m * 1e3).round() as i32,
        )
    }

    /// True when every field is finite and the angles are in range.
    pub fn is_valid(&self) -> bool {
        self.lat_deg.is_finite()
            && self.lon_deg.is_finite()
            && self.alt_m.is_finite()
            && self.lat_deg.abs() <= 90.0
            && self.lon_deg.abs() <= 180.0
    }

    /// Great-circle distance to `other` along the surface, metres (a
    /// sphere of the Earth's mean radius: 0.5 % at worst, enough to tell a
    /// field from another continent; altitude ignored).
    pub fn surface_distance_m(&self, other: &Geodetic) -> f64 {
        let (la1, la2) = (self.lat_deg.to_radians(), other.lat_deg.to_radians());
        let dla = la2 - la1;
        let dlo = (other.lon_deg - self.lon_deg).to_radians();
        let h = (dla / 2.0).sin().powi(2) + la1.cos() * la2.cos() * (dlo / 2.0).sin().powi(2);
        2.0 * MEAN_EARTH_RADIUS_M * h.sqrt().min(1.0).asin()
    }

    fn to_ecef(self) -> Vec3 {
        let (lat, lon) = (self.lat_deg.to_radians(), self.lon_deg.to_radians());
        let n = WGS84_A / (1.0 - WGS84_E2 * lat.sin().powi(2)).sqrt();
        Vec3::new(
            (n + self.alt_m) * lat.cos() * lon.cos(),
            (n + self.alt_m) * lat.cos() * lon.sin(),
            (n * (1.0 - WGS84_E2) + self.alt_m) * lat.sin(),
        )
    }

    fn from_ecef(p: Vec3) -> Self {
        // Bowring's iteration: converges to sub-millimetre in a few steps.
        let lon = p.y.atan2(p.x);
        let r = (p.x * p.x + p.y * p.y).sqrt();
        let mut lat = p.z.atan2(r * (1.0 - WGS84_E2));
        let mut alt = 0.0;
        for _ in 0..6 {
            let n = WGS84_A / (1.0 - WGS84_E2 * lat.sin().powi(2)).sqrt();
            alt = r / lat.cos() - n;
            lat = p.z.atan2(r * (1.0 - WGS84_E2 * n / (n + alt)));
        }
        Self::new(lat.to_degrees(), lon.to_degrees(), alt)
    }
}

/// A local NED tangent frame about a geodetic origin: the mission frame, or
/// one vehicle's EKF frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NedFrame {
    origin: Geodetic,
    origin_ecef: Vec3,
    /// Rows: north, east, down unit vectors in ECEF.
    rot: nalgebra::Matrix3<f64>,
}

impl NedFrame {
    /// The NED frame whose origin is `origin`.
    pub fn new(origin: Geodetic) -> Self {
        let (lat, lon) = (origin.lat_deg.to_radians(), origin.lon_deg.to_radians());
        let (sl, cl, so, co) = (lat.sin(), lat.cos(), lon.sin(), lon.cos());
        #[rustfmt::skip]
        let rot = nalgebra::Matrix3::new(
            -sl * co, -sl * so, cl,
            -so, co, 0.0,
            -cl * co, -cl * so, -sl,
        );
        Self { origin, origin_ecef: origin.to_ecef(), rot }
    }

    /// The frame's geodetic origin.
    pub fn origin(&self) -> Geodetic {
        self.origin
    }

    /// A geodetic point in this frame, NED metres.
    pub fn to_ned(&self, p: Geodetic) -> Vec3 {
        self.rot * (p.to_ecef() - self.origin_ecef)
    }

    /// The geodetic point at NED metres `ned` of this frame.
    pub fn to_geodetic(&self, ned: Vec3) -> Geodetic {
        Geodetic::from_ecef(self.origin_ecef + self.rot.transpose() * ned)
    }
}

/// Maps one vehicle's local NED frame (about its EKF origin) to the mission
/// frame and back. Over a field of a few kilometres the two tangent planes
/// differ by a rotation of under 0.01 degree, so the map is the exact offset
/// of the two origins plus that small rotation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameMap {
    /// The vehicle's EKF origin expressed in the mission frame.
    offset: Vec3,
    /// Rotation from vehicle-local NED axes to mission NED axes.
    rot: nalgebra::Matrix3<f64>,
}

impl FrameMap {
    /// The map from the local frame about `vehicle_origin` to `mission`.
    pub fn new(mission: &NedFrame, vehicle_origin: Geodetic) -> Self {
        let local = NedFrame::new(vehicle_origin);
        Self { offset: mission.to_ned(vehicle_origin), rot: mission.rot * local.rot.transpose() }
    }

    /// The identity map: the vehicle's origin is the mission origin.
    pub fn identity() -> Self {
        Self { offset: Vec3::zeros(), rot: nalgebra::Matrix3::identity() }
    }

    /// A pure offset, for GPS-less setups with a configured origin offset.
    pub fn from_offset(offset: Vec3) -> Self {
        Self { offset, rot: nalgebra::Matrix3::identity() }
    }

    /// The vehicle's EKF origin in the mission frame.
    pub fn offset(&self) -> Vec3 {
        self.offset
    }

    /// A position in vehicle-local NED to the mission frame.
    pub fn to_mission(&self, local: Vec3) -> Vec3 {
        self.offset + self.rot * local
    }

    /// A position in the mission frame to vehicle-local NED.
    pub fn to_local(&self, mission: Vec3) -> Vec3 {
        self.rot.transpose() * (mission - self.offset)
    }

    /// A velocity (or any free vector) from vehicle-local to mission axes.
    pub fn vec_to_mission(&self, v: Vec3) -> Vec3 {
        self.rot * v
    }

    /// A velocity (or any free vector) from mission to vehicle-local axes.
    pub fn vec_to_local(&self, v: Vec3) -> Vec3 {
        self.rot.transpose() * v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_is_exact_to_the_millimetre() {
        let f = NedFrame::new(Geodetic::new(39.99, 116.39, 50.0));
        for ned in [Vec3::new(0.0, 0.0, 0.0), Vec3::new(950.0, -420.0, -120.0), Vec3::new(-3e4, 2e4, 5.0)] {
            let back = f.to_ned(f.to_geodetic(ned));
            assert!((back - ned).norm() < 1e-3, "{ned:?} -> {back:?}");
        }
    }

    #[test]
    fn recorded_sitl_homes_are_eight_metres_apart_east() {
        // The two recorded ArduCopter SITL homes of tests/data (lon 116.39 and 116.3900938).
        let m = NedFrame::new(Geodetic::new(39.99, 116.39, 50.0));
        let p = m.to_ned(Geodetic::new(39.99, 116.390_093_8, 50.0));
        assert!((p.y - 8.0).abs() < 0.05 && p.x.abs() < 0.01, "{p:?}");
    }

    #[test]
    fn surface_distance_of_a_field_and_of_a_wrong_unit_home() {
        let zurich = Geodetic::new(47.397742, 8.545594, 488.0);
        let east = NedFrame::new(zurich).to_geodetic(Vec3::new(0.0, 900.0, 0.0));
        assert!((zurich.surface_distance_m(&east) - 900.0).abs() < 5.0);
        // Degrees written where degrees x 1e7 were expected: near 0 N 0 E.
        let d = zurich.surface_distance_m(&Geodetic::new(47e-7, 8e-7, 0.0));
        assert!((d / 1e3 - 5335.1).abs() < 1.0, "{d}");
    }

    #[test]
    fn frame_map_aligns_two_vehicles() {
        let mission = NedFrame::new(Geodetic::new(47.0, 8.0, 400.0));
        let o2 = mission.to_geodetic(Vec3::new(10.0, 40.0, 0.0));
        let map = FrameMap::new(&mission, o2);
        let p = map.to_mission(Vec3::new(1.0, 2.0, -10.0));
        assert!((p - Vec3::new(11.0, 42.0, -10.0)).norm() < 1e-3, "{p:?}");
        assert!((map.to_local(p) - Vec3::new(1.0, 2.0, -10.0)).norm() < 1e-9);
    }
}
