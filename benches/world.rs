//! World query costs: the occupancy-grid distance field (target: a 1000 x
//! 1000 grid under 60 ms) and `obstacles_near` on the 24-building urban map.

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use rand::{Rng, SeedableRng};
use swarmcore::frame::Vec2;
use swarmcore::world::{DistanceGrid, OccupancyRaster, World};

fn random_raster(rows: usize, cols: usize, seed: u64) -> OccupancyRaster {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut r = OccupancyRaster::new(Vec2::zeros(), 0.1, rows, cols);
    // Blocky obstacles (rooms and walls), about 15 % occupied.
    for _ in 0..400 {
        let (i, j) = (rng.random_range(0..rows), rng.random_range(0..cols));
        let (h, w) = (rng.random_range(1..40), rng.random_range(1..40));
        for a in i..(i + h).min(rows) {
            for b in j..(j + w).min(cols) {
                r.set(a, b, true);
            }
        }
    }
    r
}

fn urban() -> World {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/maps/urban.toml");
    match World::from_toml_file(&path, None) {
        Ok(w) => w,
        Err(e) => {
            // Fall back to a generated 24-building layout if the map is absent.
            eprintln!("{e}; using a generated 24-building layout");
            let obs = (0..24)
                .map(|k| {
                    let (i, j) = ((k / 5) as f64, (k % 5) as f64);
                    let lo = Vec2::new(80.0 + 180.0 * i, 80.0 + 180.0 * j);
                    swarmcore::world::Obstacle::rect(lo, lo + Vec2::new(90.0, 60.0), Some(50.0))
                })
                .collect();
            World::new(obs)
        }
    }
}

fn bench_world(c: &mut Criterion) {
    let raster = random_raster(1000, 1000, 7);
    let mut g = c.benchmark_group("distance_field");
    g.sample_size(20);
    g.bench_function("edt_1000x1000", |b| b.iter(|| DistanceGrid::new(black_box(raster.clone()))));
    g.finish();

    let grid = DistanceGrid::new(raster);
    c.bench_function("grid_query_with_gradient", |b| {
        let mut k = 0u64;
        b.iter(|| {
            k = k.wrapping_add(1);
            let p = Vec2::new((k % 997) as f64 * 0.1, (k % 991) as f64 * 0.1);
            black_box(grid.query(p))
        })
    });

    let world = urban();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let points: Vec<Vec2> =
        (0..1024).map(|_| Vec2::new(rng.random_range(0.0..1000.0), rng.random_range(0.0..1000.0))).collect();
    let mut hits = Vec::with_capacity(64);
    for range_m in [30.0, 100.0] {
        c.bench_function(&format!("urban_obstacles_near_{range_m}m"), |b| {
            let mut k = 0usize;
            b.iter(|| {
                k = (k + 1) % points.len();
                hits.clear();
                world.obstacles_near(black_box(points[k]), 20.0, range_m, &mut hits);
                black_box(hits.len())
            })
        });
    }
    c.bench_function("urban_clearance", |b| {
        let mut k = 0usize;
        b.iter(|| {
            k = (k + 1) % points.len();
            black_box(world.clearance(black_box(points[k]), 20.0))
        })
    });
}

criterion_group!(benches, bench_world);
criterion_main!(benches);
