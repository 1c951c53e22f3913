//! Cost of one `Swarm::tick` on the 1 km urban map.
//!
//! - `swarm_tick/virtual_core/N`: N = 10 ... 10000 UAVs in groups of ten
//!   (the scaling targets: N = 1000 under 1 ms, N = 10000 under 15 ms).
//!   They stand still; `swarm_tick_moving/virtual_core/N` is the same
//!   swarm flying at 4 m/s (a longer brake reach, more pairs to look at).
//! - `swarm_tick_moving/one_group/1000`: ONE group of 1000 in formation
//!   (8 m apart, the formation's spacing) cruising at 4 m/s with 10 %
//!   jitter: its spread, its 100 k-means clusters and their cores.
//! - `paper_vs_core/{virtual_core,paper_pairwise}/N`, N up to 1000: the
//!   comparison with the paper. The paper computes eq. 10-11 (attraction)
//!   and eq. 17-20 (repulsion) between every pair of UAVs of a group, so the
//!   comparison flies all N UAVs as ONE group: `paper_pairwise` sums the
//!   pairwise springs over all N - 1 others and the repulsion over every
//!   other UAV, O(N^2); `virtual_core` does one centroid and the neighbour
//!   grid, O(N). (With 100 groups of 10 the springs would cost only 9 terms
//!   per UAV, which makes the paper artificially cheap.) Target: the
//!   virtual-core tick at least 20x faster at N = 1000.
//!
//! With `SWARMCORE_TICK_PROFILE=N,K` set the binary skips criterion and
//! runs K ticks of the moving swarm of N only, and prints a hash of every
//! setpoint's bits (which a pure speed-up must keep), for a profiler with
//! repeatable counts: `SWARMCORE_TICK_PROFILE=10000,20 valgrind
//! --tool=callgrind target/release/deps/tick-*` (then `callgrind_annotate`).

use criterion::{black_box, criterion_group, BenchmarkId, Criterion};
use rand::{Rng, SeedableRng};
use std::time::Duration;
use swarmcore::frame::{Vec2, Vec3};
use swarmcore::swarm::{ControllerParams, GroupSpec, Swarm, TickMethod, UavState};
use swarmcore::world::{Obstacle, World};

fn urban() -> World {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/maps/urban.toml");
    World::from_toml_file(&path, None).unwrap_or_else(|_| {
        // No map on disk: 24 building footprints on a 5 x 5 block grid.
        let mut obs = Vec::new();
        for k in 0..25 {
            if k == 12 {
                continue;
            }
            let (i, j) = ((k / 5) as f64, (k % 5) as f64);
            let c = Vec2::new(130.0 + 170.0 * i, 130.0 + 170.0 * j);
            obs.push(Obstacle::rect(c - Vec2::new(45.0, 45.0), c + Vec2::new(45.0, 45.0), Some(50.0)));
        }
        World::new(obs)
    })
}

/// `n` UAVs spread over the map outside the buildings, in groups of ten
/// (neighbouring ids, close together), each group with its own target.
fn setup(n: usize, method: TickMethod, group_size: usize) -> (Swarm, Vec<UavState>) {
    let world = urban();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut states = Vec::with_capacity(n);
    let mut id = 1u32;
    while states.len() < n {
        let base = Vec2::new(rng.random_range(0.0..1000.0), rng.random_range(0.0..1000.0));
        for _ in 0..10 {
            if states.len() == n {
                break;
            }
            let p = base + Vec2::new(rng.random_range(-8.0..8.0), rng.random_range(-8.0..8.0));
            if world.clearance(p, 15.0) > 2.0 {
                states.push(UavState { id, pos: Vec3::new(p.x, p.y, -15.0), vel: Vec3::zeros() });
                id += 1;
            }
        }
    }
    // The UAVs stand still between ticks, so every group would soon count
    // as stalled and try fills (a rare, separately costed event in flight):
    // measure the steady tick without them.
    let params = ControllerParams { fill: false, ..ControllerParams::default() };
    let mut swarm = Swarm::new(params, world);
    swarm.set_method(method);
    for chunk in states.chunks(group_size) {
        let target = Vec2::new(900.0, 900.0);
        swarm
            .add_group(GroupSpec {
                members: chunk.iter().map(|s| s.id).collect(),
                target,
                cruise_alt_m: 15.0,
            })
            .unwrap_or_else(|e| panic!("bench set-up: {e}"));
    }
    (swarm, states)
}

/// The swarm of `n` of [`setup`] flying: every UAV at 4 m/s (v_max) in a
/// random direction.
fn moving(n: usize) -> (Swarm, Vec<UavState>) {
    let (s, mut states) = setup(n, TickMethod::VirtualCore, 10);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    for x in &mut states {
        let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
        x.vel = Vec3::new(4.0 * a.cos(), 4.0 * a.sin(), 0.0);
    }
    (s, states)
}

/// One group of `n` on a square grid 8 m apart (the formation's spacing)
/// in the open north-west of the map, cruising toward (900, 900) at 4 m/s
/// with 10 % jitter in speed and heading: the formation of a large group.
fn formation(n: usize) -> (Swarm, Vec<UavState>) {
    let world = urban();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let side = (n as f64).sqrt().ceil() as usize;
    let mut states = Vec::with_capacity(n);
    let mut k = 0usize;
    while states.len() < n && k < 4 * n {
        let p = Vec2::new(20.0 + 8.0 * (k / side) as f64, 20.0 + 8.0 * (k % side) as f64);
        k += 1;
        if world.clearance(p, 15.0) > 2.0 {
            let a = std::f64::consts::FRAC_PI_4 + rng.random_range(-0.1..0.1);
            let v = 4.0 * rng.random_range(0.9..1.1);
            states.push(UavState {
                id: states.len() as u32 + 1,
                pos: Vec3::new(p.x, p.y, -15.0),
                vel: Vec3::new(v * a.cos(), v * a.sin(), 0.0),
            });
        }
    }
    let params = ControllerParams { fill: false, ..ControllerParams::default() };
    let mut swarm = Swarm::new(params, world);
    let members = states.iter().map(|s| s.id).collect();
    swarm
        .add_group(GroupSpec { members, target: Vec2::new(900.0, 900.0), cruise_alt_m: 15.0 })
        .unwrap_or_else(|e| panic!("bench set-up: {e}"));
    (swarm, states)
}

/// `SWARMCORE_TICK_PROFILE=N,K`: K ticks of the moving swarm of N (see the
/// module doc); false when the variable is unset.
fn profile_run() -> bool {
    let Ok(v) = std::env::var("SWARMCORE_TICK_PROFILE") else { return false };
    let parse = |s: Option<&str>| s.and_then(|s| s.trim().parse::<usize>().ok());
    let mut it = v.split(',');
    let (Some(n), Some(k)) = (parse(it.next()), parse(it.next())) else {
        panic!("SWARMCORE_TICK_PROFILE={v}: want N,K");
    };
    let (mut s, states) = moving(n);
    // FNV-1a over every setpoint's bits: a change that must keep the
    // setpoints bit-identical keeps this hash.
    let mut hash = 0xcbf2_9ce4_8422_2325u64;
    for t in 0..k {
        let out = s.tick(black_box(&states), 0.1 * (t + 1) as f64);
        for o in &out {
            for v in [o.pos.x, o.pos.y, o.pos.z, o.vel.x, o.vel.y, o.vel.z] {
                hash = (hash ^ v.to_bits()).wrapping_mul(0x0100_0000_01b3);
            }
        }
    }
    eprintln!("{k} ticks of N = {n}: setpoint hash {hash:016x}");
    true
}

/// One `<name>/N` measurement per swarm, in its own group.
fn bench_swarms(c: &mut Criterion, group: &str, swarms: Vec<(&str, usize, Swarm, Vec<UavState>)>) {
    let mut g = c.benchmark_group(group);
    g.measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_millis(500)).sample_size(20);
    for (name, n, mut s, states) in swarms {
        let mut t = 0.0;
        g.bench_with_input(BenchmarkId::new(name, n), &n, |b, _| {
            b.iter(|| {
                t += 0.1;
                black_box(s.tick(black_box(&states), t))
            })
        });
    }
    g.finish();
}

fn tick(c: &mut Criterion) {
    let standing = [10usize, 100, 1000, 10000]
        .iter()
        .map(|&n| {
            let (s, states) = setup(n, TickMethod::VirtualCore, 10);
            ("virtual_core", n, s, states)
        })
        .collect();
    bench_swarms(c, "swarm_tick", standing);
    // The same swarms in flight: every UAV at 4 m/s (v_max) in a random
    // direction. The standing swarms above let the neighbour grid clip its
    // queries to rho_0 (no brake can bind between UAVs at rest beyond it);
    // moving ones need the pair brake's longer reach.
    let mut moving: Vec<_> = [1000usize, 10000]
        .iter()
        .map(|&n| {
            let (s, states) = moving(n);
            ("virtual_core", n, s, states)
        })
        .collect();
    let (s, states) = formation(1000);
    moving.push(("one_group", 1000, s, states));
    bench_swarms(c, "swarm_tick_moving", moving);
    let mut g = c.benchmark_group("paper_vs_core");
    g.measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_millis(500)).sample_size(20);
    for &n in &[100usize, 1000] {
        for (name, method) in
            [("virtual_core", TickMethod::VirtualCore), ("paper_pairwise", TickMethod::Paper)]
        {
            // One group of all N: the paper's every pair of UAVs.
            let (mut s, states) = setup(n, method, n);
            let mut t = 0.0;
            g.bench_with_input(BenchmarkId::new(name, n), &n, |b, _| {
                b.iter(|| {
                    t += 0.1;
                    black_box(s.tick(black_box(&states), t))
                })
            });
        }
    }
    g.finish();
}

criterion_group!(benches, tick);

fn main() {
    if profile_run() {
        return;
    }
    benches();
    Criterion::default().configure_from_args().final_summary();
}
