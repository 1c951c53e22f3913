//! Fleet configuration: the TOML file of `swarmcore emulator --config` and the
//! generator shared with the command line and the in-process demo.
//!
//! ```toml
//! vehicles = 3
//! autopilot = "ardupilot"        # or "px4"
//! mode = "client"                # SITL udpclient: vehicles send to `gcs`
//! gcs = "127.0.0.1:14550"
//! bind_ip = "127.0.0.1"
//! base_port = 5760               # vehicle i binds base_port + i (0: any)
//! base_sysid = 1
//! origin = [-35.363261, 149.165230, 584.0]   # field origin: lat, lon, alt
//! spacing_m = 8.0                # homes on a grid this far apart, jittered
//! speedup = 1.0
//! seed = 1
//!
//! [params]                       # autopilot behaviour of every vehicle
//! startup_s = 5.0
//!
//! [faults]                       # link faults of every vehicle
//! loss = 0.02
//!
//! [[vehicle]]                    # per-vehicle overrides, by index
//! index = 1
//! autopilot = "px4"
//! faults = { loss = 0.1, events = [{ kind = "cut", at_s = 30, until_s = 35 }] }
//! ```

use super::fault::FaultConfig;
use super::fleet::{EmulatedFleetConfig, EmulatedTransport, EmulatedVehicleConfig, SitlError};
use super::vehicle::{AutopilotParams, VehicleSpec};
use crate::autopilot::Autopilot;
use crate::clock::ScaledClock;
use crate::frame::{Geodetic, NedFrame, Vec3};
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use std::net::{IpAddr, SocketAddr};

/// How the vehicles' sockets meet the GCS.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TransportMode {
    /// Vehicles send to the GCS address (SITL `udpclient`; commander `udpin`).
    Client,
    /// Vehicles listen on their port; the GCS sends first (commander `udpout`).
    Listen,
}

/// Per-vehicle overrides in a fleet file.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VehicleOverride {
    /// Which vehicle (0-based).
    pub index: usize,
    /// Its sysid.
    pub sysid: Option<u8>,
    /// Its autopilot.
    pub autopilot: Option<Autopilot>,
    /// Its home `[lat, lon, alt_m]`.
    pub home: Option<[f64; 3]>,
    /// Its own port.
    pub port: Option<u16>,
    /// Its faults (replace the fleet-wide ones).
    pub faults: Option<FaultConfig>,
    /// Its start-up period, s.
    pub startup_s: Option<f64>,
    /// Its battery's charge at boot, percent.
    pub battery_start_pct: Option<f64>,
    /// Its signing passphrase (replaces the fleet-wide one).
    pub signing_passphrase: Option<String>,
}

/// A fleet as written in TOML (and built from the command line).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FleetFile {
    /// Number of vehicles.
    pub vehicles: usize,
    /// Autopilot of every vehicle.
    pub autopilot: Autopilot,
    /// Socket mode.
    pub mode: TransportMode,
    /// GCS address (client mode).
    pub gcs: SocketAddr,
    /// Client mode: vehicle i sends to the GCS port + i (one GCS socket per
    /// vehicle) instead of all to one port.
    pub gcs_port_per_vehicle: bool,
    /// Address the vehicles bind.
    pub bind_ip: IpAddr,
    /// Vehicle i binds base_port + i; 0 means any free port.
    pub base_port: u16,
    /// Vehicle i has sysid base_sysid + i.
    pub base_sysid: u8,
    /// Field origin `[lat, lon, alt_m]`; homes are spread around it.
    pub origin: [f64; 3],
    /// Grid spacing of the homes, m (each home is also jittered by up to a
    /// quarter of it, so origins differ irregularly, as on a real field).
    pub spacing_m: f64,
    /// Simulated-time speed-up (SITL --speedup).
    pub speedup: f64,
    /// Seed of home jitter and faults.
    pub seed: u64,
    /// MAVLink 2 signing passphrase (key = SHA-256 of it, as MAVProxy).
    pub signing_passphrase: Option<String>,
    /// Autopilot behaviour (defaults: the autopilot's).
    pub params: Option<AutopilotParams>,
    /// Faults of every vehicle.
    pub faults: FaultConfig,
    /// Per-vehicle overrides.
    pub vehicle: Vec<VehicleOverride>,
}

impl Default for FleetFile {
    fn default() -> Self {
        Self {
            vehicles: 3,
            autopilot: Autopilot::ArduPilot,
            mode: TransportMode::Client,
            gcs: SocketAddr::from(([127, 0, 0, 1], 14550)),
            gcs_port_per_vehicle: false,
            bind_ip: IpAddr::from([127, 0, 0, 1]),
            base_port: 5760,
            base_sysid: 1,
            // ArduPilot SITL's default home (CMAC, Canberra).
            origin: [-35.363261, 149.165230, 584.0],
            spacing_m: 8.0,
            speedup: 1.0,
            seed: 1,
            signing_passphrase: None,
            params: None,
            faults: FaultConfig::default(),
            vehicle: Vec::new(),
        }
    }
}

/// A MAVLink signing key from a passphrase: SHA-256, as MAVProxy does.
pub fn key_from_passphrase(passphrase: &str) -> [u8; 32] {
    crate::link::codec::SigningKey::from_passphrase(passphrase).0
}

/// `n` homes on a jittered grid about `origin`, `spacing_m` apart: distinct
/// EKF origins a few to tens of metres apart, deterministic in `seed`.
pub fn spread_homes(origin: Geodetic, n: usize, spacing_m: f64, seed: u64) -> Vec<Geodetic> {
    let frame = NedFrame::new(origin);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_4013e);
    let cols = (n as f64).sqrt().ceil().max(1.0) as usize;
    let jitter = spacing_m.abs() / 4.0;
    (0..n)
        .map(|i| {
            let (r, c) = ((i / cols) as f64, (i % cols) as f64);
            let mut j = || if jitter > 0.0 { rng.random_range(-jitter..=jitter) } else { 0.0 };
            let ned = Vec3::new(r * spacing_m + j(), c * spacing_m + j(), j() * 0.1);
            frame.to_geodetic(ned)
        })
        .collect()
}

impl FleetFile {
    /// Reads a fleet file; errors name the file, key and line.
    pub fn load(path: &std::path::Path) -> Result<Self, SitlError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| SitlError::Config(format!("{}: {e}", path.display())))?;
        toml::from_str(&text).map_err(|e| SitlError::Config(format!("{}: {e}", path.display())))
    }

    /// Resolves the file into one configuration per vehicle.
    pub fn build(&self) -> Result<EmulatedFleetConfig, SitlError> {
        let n = self.vehicles;
        let origin = self.check()?;
        let homes = spread_homes(origin, n, self.spacing_m, self.seed);
        let mut vehicles = Vec::with_capacity(n);
        for (i, home) in homes.into_iter().enumerate() {
            vehicles.push(self.vehicle_config(i, home)?);
        }
        Ok(EmulatedFleetConfig { vehicles, clock: ScaledClock::with_speedup(self.speedup) })
    }
    /// The file's own figures checked (counts, sysids, ports, origin,
    /// spacing, speed-up, overrides' indices); the origin.
    fn check(&self) -> Result<Geodetic, SitlError> {
        let n = self.vehicles;
        if n == 0 {
            return Err(SitlError::Config("vehicles: at least one vehicle".into()));
        }
        if self.base_sysid == 0 || self.base_sysid as usize + n - 1 > 255 {
            return Err(SitlError::Config(format!(
                "base_sysid {} + {n} vehicles: sysids must be 1..=255 (a larger fleet is several fleets)",
                self.base_sysid
            )));
        }
        if self.base_port != 0 && self.base_port as usize + n - 1 > u16::MAX as usize {
            return Err(SitlError::Config(format!(
                "base_port {} + {n} vehicles exceeds 65535",
                self.base_port
            )));
        }
        let origin = Geodetic::new(self.origin[0], self.origin[1], self.origin[2]);
        if !origin.is_valid() {
            return Err(SitlError::Config(format!("origin {:?} is not a valid lat, lon, alt", self.origin)));
        }
        if !(self.spacing_m.is_finite() && self.spacing_m >= 0.0) {
            return Err(SitlError::Config(format!("spacing_m {} must be >= 0", self.spacing_m)));
        }
        if !(self.speedup.is_finite() && self.speedup > 0.0) {
            return Err(SitlError::Config(format!("speedup {} must be > 0", self.speedup)));
        }
        for o in &self.vehicle {
            if o.index >= n {
                return Err(SitlError::Config(format!("vehicle.index {} >= vehicles {n}", o.index)));
            }
        }
        Ok(origin)
    }

    /// Vehicle `i`'s configuration: the file's, its override's, at `home`.
    fn vehicle_config(&self, i: usize, home: Geodetic) -> Result<EmulatedVehicleConfig, SitlError> {
        let ov = self.vehicle.iter().find(|o| o.index == i).cloned().unwrap_or_default();
        let autopilot = ov.autopilot.unwrap_or(self.autopilot);
        let sysid = ov.sysid.unwrap_or(self.base_sysid + i as u8);
        let home = match ov.home {
            Some([lat, lon, alt]) => Geodetic::new(lat, lon, alt),
            None => home,
        };
        if !home.is_valid() {
            return Err(SitlError::Config(format!("vehicle {i}: home is not a valid lat, lon, alt")));
        }
        let mut spec = VehicleSpec::new(sysid, autopilot, home);
        if let Some(p) = &self.params {
            spec.params = p.clone();
        }
        if let Some(s) = ov.startup_s {
            spec.params.startup_s = s;
            spec.params.origin_set_s = spec.params.origin_set_s.min(s);
        }
        if let Some(p) = ov.battery_start_pct {
            if !(0.0..=100.0).contains(&p) {
                return Err(SitlError::Config(format!(
                    "vehicle {i}: battery_start_pct {p} is outside 0-100"
                )));
            }
            spec.params.battery_start_pct = p;
        }
        let pass = ov.signing_passphrase.as_ref().or(self.signing_passphrase.as_ref());
        spec.signing_key = pass.map(|p| key_from_passphrase(p));
        let port = ov.port.unwrap_or(if self.base_port == 0 { 0 } else { self.base_port + i as u16 });
        let bind = SocketAddr::new(self.bind_ip, port);
        let transport = match self.mode {
            TransportMode::Client => {
                let mut gcs = self.gcs;
                if self.gcs_port_per_vehicle {
                    gcs.set_port(self.gcs.port().saturating_add(i as u16));
                }
                EmulatedTransport::Client { bind, gcs }
            }
            TransportMode::Listen => EmulatedTransport::Listen { bind },
        };
        let faults = ov.faults.unwrap_or_else(|| self.faults.clone());
        faults.validate().map_err(|e| SitlError::Config(format!("vehicle {i} faults: {e}")))?;
        Ok(EmulatedVehicleConfig {
            spec,
            transport,
            faults,
            seed: self.seed.wrapping_mul(1_000_003).wrapping_add(i as u64),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_documented_example_parses() {
        let doc: String = include_str!("config.rs")
            .lines()
            .skip_while(|l| !l.starts_with("//! ```toml"))
            .skip(1)
            .take_while(|l| !l.starts_with("//! ```"))
            .map(|l| format!("{}\n", l.trim_start_matches("//!").trim_start()))
            .collect();
        let f: FleetFile = toml::from_str(&doc).expect("documented example");
        let c = f.build().expect("builds");
        assert_eq!(c.vehicles[1].spec.autopilot, Autopilot::Px4);
        assert!(c.vehicles[1].faults.is_cut(31.0));
    }

    #[test]
    fn homes_differ_by_metres() {
        let o = Geodetic::new(47.0, 8.0, 400.0);
        let h = spread_homes(o, 9, 8.0, 3);
        let f = NedFrame::new(o);
        for i in 0..h.len() {
            for j in 0..i {
                let d = (f.to_ned(h[i]) - f.to_ned(h[j])).norm();
                assert!(d > 2.0 && d < 40.0, "{i} {j} {d}");
            }
        }
    }

    #[test]
    fn toml_round_trip_and_errors_name_the_key() {
        let f: FleetFile = toml::from_str(
            "vehicles = 2\nautopilot = \"px4\"\n[faults]\nloss = 0.1\n[[faults.events]]\nkind = \"cut\"\nat_s = 3\nuntil_s = 4\n",
        )
        .expect("valid");
        let c = f.build().expect("builds");
        assert_eq!(c.vehicles.len(), 2);
        assert!(c.vehicles[1].faults.is_cut(3.5));
        let e = toml::from_str::<FleetFile>("vehicles = 2\nlos = 0.1\n").err().map(|e| e.to_string());
        assert!(e.as_deref().is_some_and(|e| e.contains("los") && e.contains("line 2")), "{e:?}");
    }
}
