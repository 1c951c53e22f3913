//! The far mark: 1000 UAVs in 10 groups of 100 across the 1 km urban map
//! (`swarmcore::sim::scale::far_mark`: each group from a field of bases on
//! a ring about the centre to the point opposite, so every group crosses
//! the others), flown offline on the sim's quadrotors, and every control
//! tick timed. Prints the tick's time (min / median / p99 / max), when
//! every group arrived, and the closest pair of the whole flight with the
//! pairs under the brake's and the collision distance.
//!
//! `cargo bench --bench far_mark` (`-- --groups G --per-group N` for
//! another size). Timings are of this machine; the flight itself is
//! deterministic.

use std::time::Instant;
use swarmcore::frame::{Vec2, Vec3};
use swarmcore::quad::{Quad, QuadTarget};
use swarmcore::sim::adapter;
use swarmcore::sim::scale::far_mark;
use swarmcore::swarm::UavState;
use swarmcore::world::World;

fn arg(name: &str, default: usize) -> usize {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .map(|v| v.parse().unwrap_or_else(|_| panic!("{name} {v}: want a number")))
        .unwrap_or(default)
}

/// The closest pair among `pts` and how many pairs are under `a` and `b`
/// metres, by a grid of `b`-metre cells (O(N)).
fn pairs(pts: &[Vec2], a: f64, b: f64) -> (f64, usize, usize) {
    let mut cells: std::collections::HashMap<(i64, i64), Vec<usize>> = std::collections::HashMap::new();
    let key = |p: &Vec2| ((p.x / b).floor() as i64, (p.y / b).floor() as i64);
    for (i, p) in pts.iter().enumerate() {
        cells.entry(key(p)).or_default().push(i);
    }
    let (mut min, mut under_a, mut under_b) = (f64::INFINITY, 0, 0);
    for (i, p) in pts.iter().enumerate() {
        let (cx, cy) = key(p);
        for dx in -1..=1 {
            for dy in -1..=1 {
                for &j in cells.get(&(cx + dx, cy + dy)).map_or(&[][..], |v| &v[..]) {
                    if j <= i {
                        continue;
                    }
                    let d = (pts[j] - p).norm();
                    min = min.min(d);
                    under_a += usize::from(d < a);
                    under_b += usize::from(d < b);
                }
            }
        }
    }
    (min, under_a, under_b)
}

fn main() {
    if std::env::args().any(|a| a == "--list" || a == "--test") {
        return; // `cargo test --benches` and criterion's listing: nothing to run.
    }
    let (groups, per_group) = (arg("--groups", 10), arg("--per-group", 100));
    let maps = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/maps");
    let s = far_mark(&maps, groups, per_group).unwrap_or_else(|e| panic!("far mark: {e}"));
    let world =
        World::from_config_at(&s.world, &s.path, s.base_dir(), None).unwrap_or_else(|e| panic!("{e}"));
    let plan = adapter::initial_groups(&s);
    let mut quads: Vec<(u32, Quad)> =
        s.uavs.iter().map(|u| (u.id, Quad::new(s.quad, Vec3::new(u.start[0], u.start[1], -15.0)))).collect();
    let states = |q: &[(u32, Quad)]| -> Vec<UavState> {
        q.iter().map(|(id, q)| UavState { id: *id, pos: q.pos, vel: q.vel }).collect()
    };
    let mut swarm = adapter::build(&s, world, &plan, &states(&quads)).unwrap_or_else(|e| panic!("{e}"));
    let (dt, substeps) = (0.1, 2);
    let (brake_m, collision_m) = (s.controller.min_separation_m, 1.0);
    let mut times_ms = Vec::new();
    let (mut closest, mut under_brake, mut under_collision) = (f64::INFINITY, 0usize, 0usize);
    let mut arrived_at = None;
    let max_ticks = (s.sim.duration_s / dt) as usize;
    eprintln!("far mark: {} UAVs in {groups} groups across the urban map", quads.len());
    for k in 0..max_ticks {
        let t = k as f64 * dt;
        let st = states(&quads);
        let start = Instant::now();
        let out = swarm.tick(&st, t);
        times_ms.push(start.elapsed().as_secs_f64() * 1e3);
        for sp in &out {
            let (_, q) = &mut quads[sp.id as usize - 1];
            for _ in 0..substeps {
                q.step(&QuadTarget::PositionVelocity(sp.pos, sp.vel), dt / substeps as f64);
            }
        }
        let pts: Vec<Vec2> = quads.iter().map(|(_, q)| q.pos.xy()).collect();
        let (m, a, b) = pairs(&pts, collision_m, brake_m);
        closest = closest.min(m);
        under_collision += a;
        under_brake += b;
        if arrived_at.is_none() && swarm.all_arrived() {
            arrived_at = Some(t);
            break;
        }
        if k % 500 == 0 {
            eprintln!("  t = {t:.0} s, tick {:.2} ms", times_ms[k]);
        }
    }
    let over_10 = times_ms.iter().filter(|t| **t > 10.0).count();
    times_ms.sort_by(f64::total_cmp);
    let pct = |p: f64| times_ms[((times_ms.len() - 1) as f64 * p) as usize];
    println!(
        "far mark: {} UAVs, {groups} groups: {} ticks ({over_10} over 10 ms), tick ms min {:.2} / median {:.2} / p99 {:.2} / max {:.2}",
        quads.len(),
        times_ms.len(),
        pct(0.0),
        pct(0.5),
        pct(0.99),
        pct(1.0)
    );
    println!(
        "every group arrived: {}; closest pair {closest:.2} m; pair-ticks under the brake distance ({brake_m} m): \
         {under_brake}, under {collision_m} m: {under_collision}",
        arrived_at.map_or("no".into(), |t| format!("at {t:.1} s"))
    );
}
