//! Every public type name means one thing: no two modules under `src/`
//! define a `pub struct`, `pub enum`, `pub trait` or `pub type` of the same
//! name (issue 12: `Autopilot`, `Fleet`, `Transport`, `VehicleState`...
//! each meant two things). A new collision fails here with the modules.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use crate::common::src_tree;
use src_tree::{rust_files, src_dir};

/// `src/emulator/vehicle/mod.rs` -> `emulator::vehicle`; `src/lib.rs` -> `crate`.
fn module_of(src: &Path, file: &Path) -> String {
    let parts = src_tree::module_path(src, file);
    if parts.is_empty() {
        "crate".into()
    } else {
        parts.join("::")
    }
}

/// name -> the modules that define a public type of that name.
fn public_type_names() -> BTreeMap<String, BTreeSet<String>> {
    let src = src_dir();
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
        names.get("EmulatedVehicle").is_some_and(|m| m.contains("emulator::vehicle")),
        "{:?}",
        names.get("EmulatedVehicle")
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
