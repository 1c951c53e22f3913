//! The files of `src/` and the module each one is, for the tests that read
//! the source itself (`type_names.rs`, `import_circles.rs`).

use std::path::{Path, PathBuf};

/// `src/` of this crate.
pub fn src_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("src")
}

/// Every `.rs` file under `dir`, sorted (depth-bounded: the tree is a few levels).
pub fn rust_files(dir: &Path, depth: u32, out: &mut Vec<PathBuf>) {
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

/// `src/emulator/vehicle/mod.rs` -> `[sitl, vehicle]`; `src/lib.rs` and
/// `src/main.rs` -> `[]` (the crate).
pub fn module_path(src: &Path, file: &Path) -> Vec<String> {
    let rel = file.strip_prefix(src).unwrap().with_extension("");
    let mut parts: Vec<String> = rel.iter().map(|s| s.to_string_lossy().into_owned()).collect();
    if parts.last().is_some_and(|l| l == "mod") {
        parts.pop();
    }
    if parts == ["lib"] || parts == ["main"] {
        parts.clear();
    }
    parts
}
