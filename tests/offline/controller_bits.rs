//! The tick's output to the bit: a moving swarm of about 1000 over the urban map
//! (groups, obstacles, brakes, fills, a failure, a dispatch and a join),
//! closed over kinematic quadrotors, hashed over every setpoint's f64 bits.
//! The expected hash is what the code produced before the tick's speed-ups
//! (issue 16); a speed-up that changes a single bit of any setpoint fails
//! here. A deliberate change of the controller's arithmetic must update it
//! (and say so in its commit). At 1000 UAVs the tick splits its pair pass
//! and its velocities over two threads on a machine with two processors,
//! so this also holds the split to the bits of one thread.

use swarmcore::frame::{Vec2, Vec3};
use swarmcore::quad::{Quad, QuadParams, QuadTarget};
use swarmcore::swarm::{ControllerParams, GroupSpec, Setpoint, Swarm, UavState};
use swarmcore::world::World;

/// FNV-1a, 64 bits: enough to tell two runs apart, no crate needed.
struct Fnv(u64);

impl Fnv {
    fn word(&mut self, w: u64) {
        for b in w.to_le_bytes() {
            self.0 ^= b as u64;
            self.0 = self.0.wrapping_mul(0x100_0000_01b3);
        }
    }

    fn setpoint(&mut self, s: &Setpoint) {
        self.word(s.id as u64);
        let f = &s.forces;
        for v in [s.pos.x, s.pos.y, s.pos.z, s.vel.x, s.vel.y, s.vel.z] {
            self.word(v.to_bits());
        }
        for v in [f.attraction, f.obstacle, f.uav, f.core] {
            self.word(v.x.to_bits());
            self.word(v.y.to_bits());
        }
    }
}

fn lcg(s: &mut u64) -> f64 {
    *s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    (*s >> 11) as f64 / (1u64 << 53) as f64
}

/// The hash of every setpoint of `ticks` ticks at 10 Hz, and how many
/// setpoints that was.
fn run(ticks: usize) -> (u64, usize) {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/maps/urban.toml");
    let world = World::from_toml_file(&path, None).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut seed = 16u64;
    // 100 clusters of ten, each outside the buildings, flying to a target
    // across the map (so that groups cross each other and the streets).
    let mut quads: Vec<(u32, Quad)> = Vec::new();
    let mut specs = Vec::new();
    while quads.len() < 1000 {
        let base = Vec2::new(1000.0 * lcg(&mut seed), 1000.0 * lcg(&mut seed));
        let mut members = Vec::new();
        let mut tries = 0;
        while members.len() < 10 && tries < 100 {
            tries += 1;
            let p = base + Vec2::new(16.0 * lcg(&mut seed) - 8.0, 16.0 * lcg(&mut seed) - 8.0);
            if world.clearance(p, 15.0) > 2.0 {
                let id = quads.len() as u32 + 1;
                quads.push((id, Quad::new(QuadParams::default(), Vec3::new(p.x, p.y, -15.0))));
                members.push(id);
            }
        }
        if !members.is_empty() {
            let target = Vec2::new(1000.0 - base.x, 1000.0 - base.y);
            specs.push(GroupSpec { members, target, cruise_alt_m: 15.0 });
        }
    }
    let mut swarm = Swarm::new(ControllerParams::default(), world);
    for spec in specs {
        swarm.add_group(spec).unwrap_or_else(|e| panic!("{e}"));
    }
    let (mut h, mut n) = (Fnv(0xcbf2_9ce4_8422_2325), 0);
    let dt = 0.1;
    for k in 0..ticks {
        match k {
            100 => swarm.fail(7).unwrap_or_else(|e| panic!("{e}")),
            150 => {
                swarm.dispatch(&[21, 22, 23], Vec2::new(500.0, 20.0)).unwrap_or_else(|e| panic!("{e}"));
            }
            200 => {
                swarm.join(24, swarm.group_of(21)).unwrap_or_else(|e| panic!("{e}"));
            }
            _ => {}
        }
        let states: Vec<UavState> =
            quads.iter().map(|(id, q)| UavState { id: *id, pos: q.pos, vel: q.vel }).collect();
        let out = swarm.tick(&states, k as f64 * dt);
        for s in &out {
            h.setpoint(s);
            // Ids are 1..=N in order.
            let (_, q) = &mut quads[s.id as usize - 1];
            q.step(&QuadTarget::PositionVelocity(s.pos, s.vel), dt);
        }
        n += out.len();
    }
    (h.0, n)
}

#[test]
fn a_moving_swarm_of_1000_gives_the_same_setpoints_to_the_bit() {
    let (hash, n) = run(300);
    // The UAVs really moved through 300 ticks of setpoints.
    assert!(n > 290_000, "{n} setpoints");
    assert_eq!(hash, EXPECTED, "setpoint hash {hash:#018x} over {n} setpoints");
}

/// `run(300)` with pair brakes that also allow for the neighbour's last
/// command (the last change of the controller's behaviour;
/// 0xa851_87f6_0356_431e before it): a speed-up must leave it unchanged.
const EXPECTED: u64 = 0x70ae_0f58_83fa_19a8;
