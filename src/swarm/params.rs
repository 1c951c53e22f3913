//! Controller parameters: every gain, range and limit of the swarm
//! controller, with the default that reproduces the paper's figures.

use serde::{Deserialize, Serialize};

/// The largest group the paper flies (eq. 11-13 and its figures): up to
/// this size a group is held by the core spring alone, as the paper's are.
/// Larger groups spread over a disc that grows with them (see
/// [`ControllerParams::formation_spread_m`]), and their core spring's gain
/// counts at most this many members: `n xi` for a group of 100 moves a
/// member at full speed for 5 cm out of place, stiffer than a vehicle with
/// a 0.3 s lag can follow, so the formation chattered at 1-1.3 m/s around
/// its target instead of settling.
pub const PAPER_GROUP_MAX: usize = 4;

/// Every tunable of the controller. Deserialised from a scenario's
/// `[controller]` table (unknown keys are an error, so a typo is caught);
/// every field has a default, so a table may name only what it changes.
///
/// Force units are the paper's (gain x metres); the resultant force is
/// mapped to a speed by `v_max_mps * min(|F| / force_saturation, 1)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerParams {
    /// Goal attraction gain xi of eq. 21-22 (force units per metre). Default 1.
    pub xi_goal: f64,
    /// Positive weight mu_p of eq. 28 (dimensionless). Default 1.
    pub mu_p: f64,
    /// Distance beyond which the goal attraction's magnitude stops growing,
    /// metres. Default 10 m (magnitude capped at `xi_goal * 10`).
    pub goal_saturation_m: f64,
    /// Inter-UAV attraction gain xi of eq. 8-13; the core term is
    /// `n * xi_core * (core - q)`. Default 1.
    pub xi_core: f64,
    /// Inter-UAV repulsion gain eta of eq. 17-19 (force units x m^3).
    /// Default 1518: three UAVs settle 3.00 m from their core.
    pub eta_uav: f64,
    /// Inter-UAV repulsion range rho_0 of eq. 17, metres. Default 10 m. Also
    /// the cell size of the neighbour grid.
    pub rho0_uav_m: f64,
    /// Obstacle repulsion gain eta of eq. 23 (force units x m^3). Default 2000.
    pub eta_obstacle: f64,
    /// Obstacle repulsion range rho_1 (eq. 23's rho_0), metres. Default 10 m.
    pub rho0_obstacle_m: f64,
    /// Exponent sigma of eq. 23's goal-distance factor. Default 2.
    pub sigma: f64,
    /// Normalisation distance of the goal factor: the factor is ~1 beyond
    /// it and fades as (rho_goal / this)^sigma inside it, metres. Default 10 m.
    pub goal_factor_m: f64,
    /// Horizontal speed cap of the output, m/s. Default 4 m/s.
    pub v_max_mps: f64,
    /// Force magnitude at which the commanded speed reaches `v_max_mps`.
    /// Default 5 (force units).
    pub force_saturation: f64,
    /// Acceleration limit of the commanded velocity, m/s^2. Default 2 m/s^2.
    pub a_max_mps2: f64,
    /// Safety distance between two UAVs, metres: each brakes its closing
    /// speed so it can stop before it (on with `uav_repulsion`). Default 2 m.
    pub min_separation_m: f64,
    /// Safety distance to an obstacle, metres: the closing speed toward it
    /// is braked so the UAV can stop before it. Default 1.5 m.
    pub min_clearance_m: f64,
    /// Velocity response lag of the vehicles, seconds: how long a changed
    /// velocity setpoint takes to show (quad's first-order tau_s, about
    /// 0.3 s for ArduCopter/PX4 position control). The braking law adds it,
    /// plus one control tick, to the distance covered before braking starts.
    /// Default 0.3 s.
    pub response_lag_s: f64,
    /// How far ahead of the UAV the position setpoint is placed, seconds of
    /// commanded velocity. Default 0.1 s (one tick at 10 Hz).
    pub lead_s: f64,
    /// A group has arrived when every live member is within this of its
    /// target, metres. Default 5 m.
    pub arrival_radius_m: f64,
    /// Cruise altitude used when a group is formed without one (dispatch of
    /// UAVs that had none, k-means groups), metres up. Default 10 m.
    pub default_cruise_alt_m: f64,
    /// A joining UAV starts pulling its group's core once it is within this
    /// of the core, metres. Default 8 m.
    pub formation_radius_m: f64,
    /// Spacing the members of a group larger than the paper's (more than
    /// [`PAPER_GROUP_MAX`] UAVs) keep, metres: such a group spreads over
    /// the disc that holds its members at this hexagonal spacing (see
    /// [`ControllerParams::formation_spread_m`]). 0 flies every group by
    /// the paper's law alone. Default 8 m.
    pub formation_spacing_m: f64,
    /// A group of more members flies as k-means clusters of about this
    /// many (eq. 14-16), each about a core of its own and with its own
    /// stall, fills and backtrack, all one group for the operator: a
    /// cluster caught in a trap backs out of it while the rest flies on
    /// round. Default 10.
    pub cluster_size_max: usize,
    /// Stall window t_0 of eq. 29: progress toward the goal is judged over
    /// this long, seconds. Default 5 s.
    pub stall_window_s: f64,
    /// Stall threshold v_0 of eq. 29: less net approach than this speed over
    /// the window is a stall, m/s (never more than 30% of `v_max_mps`).
    /// Default 0.3 m/s.
    pub stall_speed_mps: f64,
    /// Growth rate epsilon of the disturbance mu_t while stalled, 1/s.
    /// Default 0.2 /s.
    pub mu_t_rate_per_s: f64,
    /// Cap of mu_t (dimensionless). Default 3 (attraction up to 4x).
    pub mu_t_max: f64,
    /// Tangential nudge while stalled, as a fraction of the attraction's
    /// magnitude: breaks the collinear obstacle-goal case. Default 0.3.
    pub nudge_fraction: f64,
    /// Radius R1 of a backtracking fill (virtual obstacle), metres. Default 8 m.
    pub fill_radius_m: f64,
    /// Backtracking distance R2: each member backs off along its trail to a
    /// point at least this far from the fill's centre, metres. Must be
    /// at least R1 + rho0_obstacle. Default 18 m.
    pub backtrack_radius_m: f64,
    /// ... and at least this far from every obstacle, when its trail has
    /// such a point, metres. Default 3 m.
    pub backtrack_clearance_m: f64,
    /// How long a group must sit stalled at the mu_t cap before a fill,
    /// seconds. Default 5 s.
    pub fill_hold_s: f64,
    /// Fraction of 16 probe rays around a stalled UAV that must hit an
    /// obstacle within `trap_probe_m` to call it a dense concave trap (and
    /// fill without waiting for the cap). Default 0.6.
    pub trap_coverage: f64,
    /// Length of the trap probe rays, metres. Default 15 m.
    pub trap_probe_m: f64,
    /// Probe-ray fraction from which a stalled group's surroundings count
    /// as dense (the paper judges the kind of minimum "by searching the
    /// number of obstacles around"). Dense: the stall holds until a fill
    /// or real progress (`stall_exit_m`), and a fill may go in front of
    /// earlier fills. Sparse: a fill after the cap goes only where no fill
    /// lies within R2 (fills in front of a filled trap chained back toward
    /// the start), and the nudge sweeps from side to side instead.
    /// Default 0.5.
    pub dense_coverage: f64,
    /// In dense surroundings a stall ends only once the group's best
    /// distance to the target has improved this much since it began,
    /// metres: sliding along a wall in a trap is not progress (each reset
    /// restarted the disturbance and delayed the fill). Default 3 m.
    pub stall_exit_m: f64,
    /// Most fills the swarm places in a mission. Default 40.
    pub max_fills: u32,
    /// Most total fill area, m^2. Default 10000 m^2.
    pub max_fill_area_m2: f64,
    /// Cell size of the wavefront raster that checks a fill leaves a way to
    /// the goal, metres (coarsened on big maps). Default 1 m.
    pub fill_check_resolution_m: f64,
    /// Half-width a corridor needs to count as open in that check, metres.
    /// Default 1 m.
    pub corridor_half_width_m: f64,
    /// Give up backtracking (and resume) after this long, seconds. Default 60 s.
    pub backtrack_timeout_s: f64,
    /// Spacing of the recorded trail points, metres. Default 1 m.
    pub trail_spacing_m: f64,
    /// Most trail points kept per UAV (oldest dropped). Default 4096.
    pub trail_max_points: usize,
    /// Re-run k-means over k-means-made groups this often, seconds; 0 = never
    /// (groups keep the membership they were formed with). Default 0.
    pub recluster_period_s: f64,
    /// Seed of k-means' initial centres. Default 1.
    pub kmeans_seed: u64,
    /// Inter-UAV repulsion on (`--no-uav-repulsion` turns it off).
    pub uav_repulsion: bool,
    /// Virtual-core attraction on (`--no-core`).
    pub core_attraction: bool,
    /// Backtracking-filling on (`--no-fill`).
    pub fill: bool,
    /// Disturbance mu_t and tangential nudge on (`--no-disturbance`).
    pub disturbance: bool,
}

impl Default for ControllerParams {
    fn default() -> Self {
        Self {
            xi_goal: 1.0,
            mu_p: 1.0,
            goal_saturation_m: 10.0,
            xi_core: 1.0,
            eta_uav: 1518.0,
            rho0_uav_m: 10.0,
            eta_obstacle: 2000.0,
            rho0_obstacle_m: 10.0,
            sigma: 2.0,
            goal_factor_m: 10.0,
            v_max_mps: 4.0,
            force_saturation: 5.0,
            a_max_mps2: 2.0,
            min_separation_m: 2.0,
            min_clearance_m: 1.5,
            response_lag_s: 0.3,
            lead_s: 0.1,
            arrival_radius_m: 5.0,
            default_cruise_alt_m: 10.0,
            formation_radius_m: 8.0,
            formation_spacing_m: 8.0,
            cluster_size_max: 10,
            stall_window_s: 5.0,
            stall_speed_mps: 0.3,
            mu_t_rate_per_s: 0.2,
            mu_t_max: 3.0,
            nudge_fraction: 0.3,
            fill_radius_m: 8.0,
            backtrack_radius_m: 18.0,
            backtrack_clearance_m: 3.0,
            fill_hold_s: 5.0,
            trap_coverage: 0.6,
            trap_probe_m: 15.0,
            dense_coverage: 0.5,
            stall_exit_m: 3.0,
            max_fills: 40,
            max_fill_area_m2: 10000.0,
            fill_check_resolution_m: 1.0,
            corridor_half_width_m: 1.0,
            backtrack_timeout_s: 60.0,
            trail_spacing_m: 1.0,
            trail_max_points: 4096,
            recluster_period_s: 0.0,
            kmeans_seed: 1,
            uav_repulsion: true,
            core_attraction: true,
            fill: true,
            disturbance: true,
        }
    }
}

impl ControllerParams {
    /// The spread of a formation of `n` members, metres: the radius of the
    /// disc that holds `n` UAVs at `formation_spacing_m` hexagonal spacing,
    /// less that of [`PAPER_GROUP_MAX`], so 0 for the paper's groups. Inside
    /// it a member feels no pull to its core and aims at its own place
    /// about the target; beyond it, the core pulls it back.
    ///
    /// Why: the paper's core term `n xi (core - q)` is the sum of the n
    /// springs between the members (eq. 11-13). Those springs reach across
    /// the whole group while the repulsion reaches only `rho0_uav_m`, so the
    /// pull grows with n and the repulsion does not: 30 UAVs packed to
    /// 2.2 m, 100 to 0.0 m, and their internal forces (about 130) swamped
    /// the goal's (10), so the group crawled. A group that needs room for
    /// its members is given it.
    pub fn formation_spread_m(&self, n: usize) -> f64 {
        let s = self.formation_spacing_m;
        if !(s.is_finite() && s > 0.0) || n <= PAPER_GROUP_MAX {
            return 0.0;
        }
        // sqrt(sqrt(3) / (2 pi)): a hexagonal lattice's area per UAV is
        // sqrt(3)/2 s^2, and pi R^2 = n sqrt(3)/2 s^2.
        let k = (3f64.sqrt() / (2.0 * std::f64::consts::PI)).sqrt();
        // The members' centres lie half a spacing inside the disc's edge.
        s * (k * (n as f64).sqrt() - 0.5)
    }

    /// Problems with these parameters flown at a control step of `dt_s`
    /// seconds, each a sentence for an operator; empty when all is well.
    ///
    /// The paper's step constraints (eq. 34 and 36) say a step `delta` must
    /// stay below `2 (1 + k_att) (F_att / F) rho` for the next point to be
    /// closer to the goal; with `delta = v_max * dt`, at the arrival radius
    /// and with no repulsion (k = 0, F_att = F) that is `delta < 2 *
    /// arrival_radius`. We also flag steps that cross half a repulsion range
    /// in one tick (the repulsion cannot act in time), stopping distances
    /// beyond the repulsion range, and inconsistent fill radii.
    pub fn warnings(&self, dt_s: f64) -> Vec<String> {
        let mut w = Vec::new();
        let finite = [
            ("xi_goal", self.xi_goal),
            ("mu_p", self.mu_p),
            ("goal_saturation_m", self.goal_saturation_m),
            ("xi_core", self.xi_core),
            ("eta_uav", self.eta_uav),
            ("rho0_uav_m", self.rho0_uav_m),
            ("eta_obstacle", self.eta_obstacle),
            ("rho0_obstacle_m", self.rho0_obstacle_m),
            ("sigma", self.sigma),
            ("goal_factor_m", self.goal_factor_m),
            ("v_max_mps", self.v_max_mps),
            ("force_saturation", self.force_saturation),
            ("a_max_mps2", self.a_max_mps2),
            ("lead_s", self.lead_s),
            ("arrival_radius_m", self.arrival_radius_m),
            ("fill_radius_m", self.fill_radius_m),
            ("backtrack_radius_m", self.backtrack_radius_m),
        ];
        for (name, v) in finite {
            if !(v.is_finite() && v > 0.0) {
                w.push(format!("{name} = {v} must be a positive finite number"));
            }
        }
        if !(dt_s.is_finite() && dt_s > 0.0) {
            w.push(format!("control step {dt_s} s must be positive"));
            return w;
        }
        let step = self.v_max_mps * dt_s;
        if step >= 2.0 * self.arrival_radius_m {
            w.push(format!(
                "step v_max*dt = {step:.2} m violates eq. 34 (delta < 2 rho) at the arrival radius {:.2} m: \
                 a UAV can jump across the arrival zone",
                self.arrival_radius_m
            ));
        }
        if step > 0.5 * self.rho0_obstacle_m.min(self.rho0_uav_m) {
            w.push(format!(
                "step v_max*dt = {step:.2} m crosses more than half a repulsion range in one tick \
                 (eq. 36): repulsion cannot act in time; lower v_max_mps or the step"
            ));
        }
        let stop_m = self.v_max_mps * self.v_max_mps / (2.0 * self.a_max_mps2);
        if stop_m > self.rho0_obstacle_m {
            w.push(format!(
                "stopping distance v_max^2/(2 a_max) = {stop_m:.1} m exceeds the obstacle repulsion range \
                 {:.1} m: a UAV cannot stop inside it",
                self.rho0_obstacle_m
            ));
        }
        if self.v_max_mps > 15.0 {
            w.push(format!("v_max_mps = {} is beyond a multirotor's usual cruise speed", self.v_max_mps));
        }
        if self.a_max_mps2 > 8.0 {
            w.push(format!("a_max_mps2 = {} is beyond what a multirotor does smoothly", self.a_max_mps2));
        }
        if self.lead_s > 2.0 {
            w.push(format!("lead_s = {} s puts the position setpoint far ahead of the UAV", self.lead_s));
        }
        if self.backtrack_radius_m < self.fill_radius_m + self.rho0_obstacle_m {
            w.push(format!(
                "backtrack_radius_m R2 = {} < R1 + rho0 = {}: members back off inside the fill's repulsion",
                self.backtrack_radius_m,
                self.fill_radius_m + self.rho0_obstacle_m
            ));
        }
        if self.arrival_radius_m < 3.5 && self.core_attraction && self.uav_repulsion {
            w.push(format!(
                "arrival_radius_m = {} is smaller than a formation's radius (about 3 m for three UAVs): \
                 a group may never count as arrived",
                self.arrival_radius_m
            ));
        }
        if self.disturbance && !(self.mu_t_rate_per_s > 0.0 && self.mu_t_max > 0.0) {
            w.push("disturbance is on but mu_t_rate_per_s or mu_t_max is not positive".into());
        }
        w
    }
}
