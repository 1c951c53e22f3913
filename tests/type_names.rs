//! Every public type name means one thing: no two modules under `src/`
//! define a `pub struct`, `pub enum`, `pub trait` or `pub type` of the same
//! name (issue 12: `Autopilot`, `Fleet`, `Transport`, `VehicleState`...
//! each meant two things). A new collision fails here with the modules.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Every `.rs` file under `dir` (depth-bounded: the tree is a few levels).
fn rust_files(dir: &Path, depth: u32, out: &mut Vec<PathBuf>) {
    assert!(depth < 8, "src/ nests deeper than expected at {}", dir.display());
    let mut entries: Vec<_> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()).collect();
    entries.sort();
    for p in entries {
        if p.is_dir() {
            rust_files(&p, depth + 1, out);
        } else if p.extension().is_some_and(|e| e == "rs") {
            out.push(p);
        }
    }
}

/// `src/sitl/vehicle/mod.rs` -> `sitl::vehicle`; `src/lib.rs` -> `crate`.
fn module_of(src: &Path, file: &Path) -> String {
    let rel = file.strip_prefix(src).unwrap().with_extension("");
    let mut parts: Vec<String> = rel.iter().map(|s| s.to_string_lossy().into_owned()).collect();
    if parts.last().is_some_and(|l| l == "mod") {
        parts.pop();
    }
    if parts.is_empty() || parts == ["lib"] || parts == ["main"] {
        return "crate".into();
    }
    parts.join("::")
}

/// name -> the modules that define a public type of that name.
fn public_type_names() -> BTreeMap<String, BTreeSet<String>> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, 0, &mut files);
    let mut names: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for f in files {
        let text = std::fs::read_to_string(&f).unwrap();
        for line in text.lines() {
            let t = line.trim_start();
            for kw in ["pub struct ", "pub enum ", "pub trait ", "pub type "] {
                if let Some(rest) = t.strip_prefix(kw) {
                    let name: String =
                        rest.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
                    if !name.is_empty() {
                        names.entry(name).or_default().insert(module_of(&src, &f));
                    }
                }
            }
        }
    }
    names
}

#[test]
fn no_two_modules_define_a_public_type_of_one_name() {
    let names = public_type_names();
    // The scan sees what it must (else an empty scan would pass).
    assert!(names.len() > 100, "only {} public type names found", names.len());
    assert_eq!(
        names.get("Autopilot").map(|m| m.iter().cloned().collect::<Vec<_>>()),
        Some(vec!["autopilot".into()])
    );
    assert!(
        names.get("SimVehicle").is_some_and(|m| m.contains("sitl::vehicle")),
        "{:?}",
        names.get("SimVehicle")
    );
    let collisions: Vec<String> = names
        .iter()
        .filter(|(_, mods)| mods.len() > 1)
        .map(|(n, mods)| format!("{n}: {}", mods.iter().cloned().collect::<Vec<_>>().join(", ")))
        .collect();
    assert!(
        collisions.is_empty(),
        "public type names defined in more than one module:\n{}",
        collisions.join("\n")
    );
}
