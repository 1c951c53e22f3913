//! Map loading: TOML, GeoJSON (lon/lat and metres), and the errors a user
//! sees for bad files.

use std::path::{Path, PathBuf};
use swarmcore::frame::{Geodetic, NedFrame, Vec2, Vec3};
use swarmcore::world::{MapConfig, MapError, Shape, World};

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/maps")
}

#[test]
fn toml_map_with_every_kind() {
    let w = World::from_toml_file(&fixtures().join("mixed.toml"), None).expect("loads");
    assert_eq!(w.len(), 3);
    assert_eq!(w.clearance_m(), 3.0);
    // Circle at [40, 25], radius 6: [30, 25] is 10 - 6 = 4 m from its edge.
    assert!((w.clearance(Vec2::new(30.0, 25.0), 100.0) - 4.0).abs() < 1e-12);
    // The 30 m polygon is flown over at 40 m (30 <= 40 - 3), blocks at 30 m.
    let inside_poly = Vec2::new(14.0, 13.0);
    assert!(w.clearance(inside_poly, 30.0) < 0.0);
    assert!(w.clearance(inside_poly, 40.0) > 0.0);
    let kinds: Vec<&str> = w
        .obstacles()
        .map(|v| match v.obstacle.shape {
            Shape::Circle { .. } => "circle",
            Shape::Polygon(_) => "polygon",
            Shape::Box(_) => "box",
            Shape::Grid(_) => "grid",
        })
        .collect();
    assert_eq!(kinds, ["circle", "polygon", "box"]);
}

#[test]
fn bad_toml_key_names_file_and_line() {
    let path = fixtures().join("bad_key.toml");
    let e = World::from_toml_file(&path, None).expect_err("radius is not a key");
    let s = e.to_string();
    assert!(s.contains("bad_key.toml"), "{s}");
    assert!(matches!(e, MapError::Toml { line: 7, .. }), "{s}");
    assert!(s.contains("radius"), "{s}");
    // A misspelt top-level key and a wrong value type, each at its line.
    let dir = tempfile::tempdir().expect("tempdir");
    let p = dir.path().join("typo.toml");
    std::fs::write(&p, "clearance_m = 5.0\ngeojson_unit = \"metres\"\n").expect("write");
    let e = World::from_toml_file(&p, None).expect_err("typo");
    assert!(matches!(e, MapError::Toml { line: 2, .. }) && e.to_string().contains("geojson_unit"), "{e}");
    std::fs::write(&p, "[[obstacles]]\nkind = \"circle\"\ncenter = [0.0, 0.0]\nradius_m = \"six\"\n")
        .expect("write");
    let e = World::from_toml_file(&p, None).expect_err("type");
    assert!(matches!(e, MapError::Toml { line: 4, .. }), "{e}");
    std::fs::write(&p, "[[obstacles]]\nkind = \"triangle\"\n").expect("write");
    let e = World::from_toml_file(&p, None).expect_err("kind");
    assert!(matches!(e, MapError::Toml { line: 2, .. }) && e.to_string().contains("triangle"), "{e}");
}

#[test]
fn embedded_world_table_errors_keep_the_line() {
    // Another config (a scenario) embeds the map under [world].
    #[derive(serde::Deserialize)]
    #[allow(dead_code)]
    struct Scenario {
        name: String,
        world: MapConfig,
    }
    let text = "name = \"x\"\n[world]\nclearance_m = 2.0\n[[world.obstacles]]\nkind = \"circle\"\ncentre = [1.0, 2.0]\nradius_m = 1.0\n";
    let err = toml::from_str::<Scenario>(text).err().expect("centre is misspelt");
    let e = MapError::from_toml(Path::new("scenario.toml"), text, &err);
    assert!(matches!(e, MapError::Toml { line: 6, .. }), "{e}");
    assert!(e.to_string().starts_with("scenario.toml:"), "{e}");
    let good = text.replace("centre", "center");
    let sc: Scenario = toml::from_str(&good).expect("valid");
    let w = World::from_config(&sc.world, Path::new("."), None).expect("world");
    assert_eq!(w.clearance_m(), 2.0);
    assert_eq!(w.len(), 1);
}

#[test]
fn invalid_obstacles_name_their_index() {
    let dir = tempfile::tempdir().expect("tempdir");
    let cases = [
        ("[[obstacles]]\nkind = \"circle\"\ncenter = [0.0, 0.0]\nradius_m = 1.0\n[[obstacles]]\nkind = \"polygon\"\npoints = [[0.0, 0.0], [2.0, 2.0], [2.0, 0.0], [0.0, 1.0]]\n", "obstacles[1] (polygon)", "not simple"),
        ("[[obstacles]]\nkind = \"circle\"\ncenter = [0.0, 0.0]\nradius_m = -1.0\n", "obstacles[0] (circle)", "radius_m"),
        ("[[obstacles]]\nkind = \"box\"\nmin = [5.0, 0.0]\nmax = [0.0, 5.0]\n", "obstacles[0] (box)", "must exceed"),
        ("[[obstacles]]\nkind = \"polygon\"\npoints = [[0.0, 0.0], [1.0, 1.0]]\n", "obstacles[0] (polygon)", "at least 3"),
    ];
    for (text, what, why) in cases {
        let p = dir.path().join("m.toml");
        std::fs::write(&p, text).expect("write");
        let s = World::from_toml_file(&p, None).expect_err("invalid").to_string();
        assert!(s.contains("m.toml") && s.contains(what) && s.contains(why), "{s}");
    }
}

#[test]
fn geojson_point_feature_is_named() {
    let cfg = MapConfig {
        geojson: Some("point.geojson".into()),
        geojson_units: Some(swarmcore::world::GeoJsonUnits::Metres),
        ..MapConfig::default()
    };
    let s = World::from_config(&cfg, &fixtures(), None).expect_err("a Point is no footprint").to_string();
    assert!(s.contains("point.geojson"), "{s}");
    assert!(s.contains("feature 1") && s.contains("Point"), "{s}");
}

#[test]
fn geojson_missing_height_is_an_error_unless_defaulted() {
    let dir = tempfile::tempdir().expect("tempdir");
    let gj = r#"{"type":"FeatureCollection","features":[
        {"type":"Feature","properties":{"height":10},"geometry":{"type":"Polygon","coordinates":[[[0,0],[10,0],[10,10],[0,10],[0,0]]]}},
        {"type":"Feature","properties":{},"geometry":{"type":"MultiPolygon","coordinates":[[[[20,0],[30,0],[30,10],[20,0]]],[[[40,0],[50,0],[50,10],[40,0]]]]}}]}"#;
    std::fs::write(dir.path().join("b.geojson"), gj).expect("write");
    let mut cfg: MapConfig =
        toml::from_str("geojson = \"b.geojson\"\ngeojson_units = \"metres\"\n").expect("toml");
    let s = World::from_config(&cfg, dir.path(), None).expect_err("no height").to_string();
    assert!(s.contains("feature 1") && s.contains("height"), "{s}");
    cfg.geojson_default_height_m = Some(50.0);
    let w = World::from_config(&cfg, dir.path(), None).expect("defaulted");
    assert_eq!(w.len(), 3);
    // Metres: GeoJSON [x, y] = [east, north]. The first square spans east 0..10,
    // north 0..10; the first triangle has east 20..30, north 0..10.
    let tri = w.get(1).expect("triangle");
    let b = tri.bbox().expect("bbox");
    assert_eq!((b.min, b.max), (Vec2::new(0.0, 20.0), Vec2::new(10.0, 30.0)));
    assert_eq!(tri.height_m, Some(50.0));
    assert_eq!(w.get(0).and_then(|o| o.height_m), Some(10.0));
}

#[test]
fn geojson_lonlat_square_is_ten_metres() {
    let origin = Geodetic::new(47.397742, 8.545594, 488.0);
    let frame = NedFrame::new(origin);
    // A 10 m square whose south-west corner is 100 m north, 50 m east.
    let corners = [(100.0, 50.0), (100.0, 60.0), (110.0, 60.0), (110.0, 50.0), (100.0, 50.0)];
    let coords: Vec<String> = corners
        .iter()
        .map(|&(n, e)| {
            let g = frame.to_geodetic(Vec3::new(n, e, 0.0));
            format!("[{:.10}, {:.10}]", g.lon_deg, g.lat_deg)
        })
        .collect();
    let gj = format!(
        r#"{{"type":"FeatureCollection","features":[{{"type":"Feature","properties":{{"height":"12 m"}},"geometry":{{"type":"Polygon","coordinates":[[{}]]}}}}]}}"#,
        coords.join(",")
    );
    let dir = tempfile::tempdir().expect("tempdir");
    std::fs::write(dir.path().join("sq.geojson"), gj).expect("write");
    let cfg: MapConfig = toml::from_str("geojson = \"sq.geojson\"\n").expect("lonlat is the default");
    let err = World::from_config(&cfg, dir.path(), None).expect_err("lonlat needs an origin").to_string();
    assert!(err.contains("origin"), "{err}");
    let w = World::from_config(&cfg, dir.path(), Some(origin)).expect("loads");
    let Some(Shape::Polygon(poly)) = w.get(0).map(|o| &o.shape) else { panic!("one polygon") };
    let b = poly.bbox();
    assert!((b.min - Vec2::new(100.0, 50.0)).norm() < 1e-3, "{:?}", b);
    assert!((b.size() - Vec2::new(10.0, 10.0)).norm() < 1e-3, "{:?}", b);
    assert!((poly.area_m2() - 100.0).abs() < 0.01);
    assert_eq!(w.get(0).and_then(|o| o.height_m), Some(12.0));
}

#[test]
fn urban_map_loads() {
    // The sim engineer's 24-building map, if present in this checkout.
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/maps/urban.toml");
    if !path.exists() {
        return;
    }
    let w = World::from_toml_file(&path, None).expect("urban map");
    assert_eq!(w.len(), 24);
    let b = w.bounds().expect("bounds");
    assert!(b.min.x >= 0.0 && b.max.x <= 1000.0 && b.min.y >= 0.0 && b.max.y <= 1000.0, "{b:?}");
    // Buildings block at cruise altitude and the origin is in the open.
    assert!(w.clearance(Vec2::new(0.0, 0.0), 20.0) > 0.0);
}
