//! Occupancy grids: the exact EDT, the signed field, ROS map loading.

use proptest::prelude::*;
use std::path::Path;
use swarmcore::frame::Vec2;
use swarmcore::world::edt::squared_edt;
use swarmcore::world::ros::load_ros_map;
use swarmcore::world::{DistanceGrid, MapConfig, MapError, Obstacle, OccupancyRaster, World};

fn brute_sq(cells: &[bool], rows: usize, cols: usize, want: bool, r: usize, c: usize) -> f64 {
    let mut best = f64::INFINITY;
    for i in 0..rows {
        for j in 0..cols {
            if cells[i * cols + j] == want {
                let d = (i as f64 - r as f64).powi(2) + (j as f64 - c as f64).powi(2);
                best = best.min(d);
            }
        }
    }
    best
}

fn grid_strategy() -> impl Strategy<Value = (usize, usize, Vec<bool>)> {
    (1usize..18, 1usize..18)
        .prop_flat_map(|(r, c)| (Just(r), Just(c), prop::collection::vec(prop::bool::weighted(0.2), r * c)))
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 150, ..ProptestConfig::default() })]

    #[test]
    fn edt_equals_brute_force((rows, cols, cells) in grid_strategy()) {
        let d = squared_edt(&cells, rows, cols);
        for r in 0..rows {
            for c in 0..cols {
                prop_assert_eq!(d[r * cols + c], brute_sq(&cells, rows, cols, true, r, c), "cell ({}, {})", r, c);
            }
        }
    }

    #[test]
    fn signed_field_equals_brute_force((rows, cols, cells) in grid_strategy(), res in 0.1f64..3.0) {
        prop_assume!(cells.iter().any(|c| *c));
        let mut raster = OccupancyRaster::new(Vec2::new(-3.0, 7.0), res, rows, cols);
        raster.cells = cells.clone();
        let g = DistanceGrid::new(raster);
        for r in 0..rows {
            for c in 0..cols {
                let want = if cells[r * cols + c] {
                    // Outside the map counts as free: the nearest free cell may
                    // be just past the border.
                    let border = [r + 1, rows - r, c + 1, cols - c].into_iter().min().unwrap_or(1) as f64;
                    let d = brute_sq(&cells, rows, cols, false, r, c).min(border * border).sqrt();
                    -(d * res - 0.5 * res)
                } else {
                    brute_sq(&cells, rows, cols, true, r, c).sqrt() * res - 0.5 * res
                };
                prop_assert!((g.cell_value(r, c) - want).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn interpolated_field_is_continuous(
        (rows, cols, cells) in grid_strategy(),
        u in -0.5f64..1.5, v in -0.5f64..1.5, du in -0.01f64..0.01, dv in -0.01f64..0.01,
    ) {
        prop_assume!(cells.iter().any(|c| *c));
        let res = 0.5;
        let mut raster = OccupancyRaster::new(Vec2::zeros(), res, rows, cols);
        raster.cells = cells;
        let g = DistanceGrid::new(raster);
        // Anywhere on and around the raster, a small step changes the field by
        // at most a small multiple of its length: no jumps at cell borders.
        let p = Vec2::new(u * rows as f64 * res, v * cols as f64 * res);
        let q = p + Vec2::new(du, dv);
        let (fp, fq) = (g.signed_distance(p), g.signed_distance(q));
        prop_assert!(fp.is_finite() && fq.is_finite());
        prop_assert!((fp - fq).abs() <= 2.0 * (p - q).norm() + 1e-12, "{} vs {}", fp, fq);
        let (_, away) = g.query(p);
        prop_assert!((away.norm() - 1.0).abs() < 1e-9);
    }
}

/// Writes a binary PGM (P5) with `rows` rows top to bottom.
fn write_pgm(path: &Path, pixels: &[Vec<u8>]) {
    let (h, w) = (pixels.len(), pixels[0].len());
    let mut bytes = format!("P5\n{w} {h}\n255\n").into_bytes();
    for row in pixels {
        bytes.extend_from_slice(row);
    }
    std::fs::write(path, bytes).expect("write pgm");
}

fn err_text(e: MapError) -> String {
    e.to_string()
}

#[test]
fn ros_axes_east_is_x_north_is_y() {
    let dir = tempfile::tempdir().expect("tempdir");
    // 10 rows x 20 cols, white (free); one black pixel at column 4, top row.
    let mut px = vec![vec![254u8; 20]; 10];
    px[0][4] = 0;
    px[9][19] = 205; // unknown grey
    write_pgm(&dir.path().join("m.pgm"), &px);
    let yaml = dir.path().join("m.yaml");
    std::fs::write(
        &yaml,
        "image: m.pgm\nresolution: 0.5\norigin: [-5.0, 2.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n",
    )
    .expect("write yaml");
    let r = load_ros_map(&yaml, false).expect("loads");
    assert_eq!((r.rows, r.cols), (10, 20));
    assert_eq!(r.occupied_count(), 1);
    // ROS x = -5 + 4.5 * 0.5 = -2.75 (east); ROS y = 2 + 9.5 * 0.5 = 6.75 (north).
    let (i, j) = r.cell_of(Vec2::new(6.75, -2.75)).expect("inside the map");
    assert!(r.is_occupied(i, j));
    assert_eq!((i, j), (9, 4));
    // Unknown pixels: free by default, occupied on request.
    let r2 = load_ros_map(&yaml, true).expect("loads");
    assert!(r2.is_occupied(0, 19));
    // As a world obstacle: distance to the occupied cell's edge.
    let w = World::new(vec![Obstacle::grid(DistanceGrid::new(r), None)]);
    let p = Vec2::new(6.75, -2.75 + 3.0);
    let mut hits = Vec::new();
    w.obstacles_near(p, 10.0, 10.0, &mut hits);
    assert_eq!(hits.len(), 1);
    assert!((hits[0].distance_m - 2.75).abs() < 1e-9, "{}", hits[0].distance_m);
    assert!((hits[0].away - Vec2::new(0.0, 1.0)).norm() < 1e-9);
    assert!((hits[0].closest - Vec2::new(6.75, -2.5)).norm() < 1e-9);
}

#[test]
fn grid_from_config_and_png() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut img = image::GrayImage::from_pixel(8, 6, image::Luma([0u8]));
    img.put_pixel(0, 0, image::Luma([255u8]));
    img.save(dir.path().join("g.png")).expect("png");
    // negate: white = occupied.
    std::fs::write(
        dir.path().join("g.yaml"),
        "image: g.png\nresolution: 1.0\norigin: [0, 0, 0]\nnegate: 1\n",
    )
    .expect("yaml");
    let cfg: MapConfig = toml::from_str("grid = \"g.yaml\"\ngrid_height_m = 12.0\n").expect("toml");
    let w = World::from_config(&cfg, dir.path(), None).expect("world");
    // The top-left pixel is the north-west cell: north 5..6, east 0..1.
    assert!(w.clearance(Vec2::new(5.5, 0.5), 10.0) < 0.0);
    assert!((w.clearance(Vec2::new(5.5, 3.0), 10.0) - 2.0).abs() < 1e-9);
    // 12 m tall cells are flown over at 20 m.
    assert_eq!(w.clearance(Vec2::new(5.5, 0.5), 20.0), f64::INFINITY);
}

fn yaml_error(yaml: &str, image: Option<(&str, &[u8])>) -> String {
    let dir = tempfile::tempdir().expect("tempdir");
    if let Some((name, bytes)) = image {
        std::fs::write(dir.path().join(name), bytes).expect("image");
    }
    let path = dir.path().join("bad.yaml");
    std::fs::write(&path, yaml).expect("yaml");
    let e = load_ros_map(&path, false).expect_err("must fail");
    let s = err_text(e);
    assert!(s.contains("bad.yaml"), "names the yaml: {s}");
    s
}

#[test]
fn grid_errors_name_what_is_wrong() {
    let pgm = b"P5\n4 3\n255\n\xff\xff\xff\xff\xff\xff\xff\xff\xff\xff\xff\xff";
    let s = yaml_error("image: nowhere.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n", None);
    assert!(s.contains("image") && s.contains("nowhere.pgm") && s.contains("does not exist"), "{s}");
    let s = yaml_error(
        "image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0]\nwidth: 5\nheight: 3\n",
        Some(("m.pgm", pgm)),
    );
    assert!(s.contains("4x3") && s.contains("width 5"), "{s}");
    let s = yaml_error("image: m.pgm\nresolution: 0\norigin: [0, 0, 0]\n", Some(("m.pgm", pgm)));
    assert!(s.contains("resolution") && s.contains("> 0"), "{s}");
    let s = yaml_error("image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0.5]\n", Some(("m.pgm", pgm)));
    assert!(s.contains("yaw"), "{s}");
    let s = yaml_error(
        "image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n",
        Some(("m.pgm", b"not an image at all")),
    );
    assert!(s.contains("m.pgm") && s.contains("not a readable"), "{s}");
    let s = yaml_error("image: m.pgm\norigin: [0, 0, 0]\n", Some(("m.pgm", pgm)));
    assert!(s.contains("resolution") && s.contains("missing"), "{s}");
    let s = yaml_error("image: m.pgm\nresolution: 0.1\norigin: [0, 0]\n", Some(("m.pgm", pgm)));
    assert!(s.contains("origin") && s.contains("3 numbers"), "{s}");
}

#[test]
fn maze_fixture_loads() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/maps");
    let w = World::from_toml_file(&dir.join("maze.toml"), None).expect("maze map");
    // The fixture: a 40 x 40 m maze of 1 m cells with a solid border.
    let b = w.bounds().expect("has obstacles");
    assert!((b.size().x - 40.0).abs() < 1e-9 && (b.size().y - 40.0).abs() < 1e-9);
    assert!(w.clearance(Vec2::new(0.5, 0.5), 10.0) < 0.0);
    assert!(w.clearance(Vec2::new(20.0, 20.0), 10.0) > 0.0);
}
