//! A clone stands on its own: nothing in the repository reads outside it, and the course maps it
//! keeps are the course's files byte for byte (`missions/course/README.md` lists their SHA-256).
//!
//! `scripts/test.sh` also proves the first by running the map-reading tests from a copy of the
//! checkout with no siblings; this test names the offending file and line instead.

use sha2::{Digest, Sha256};
use std::path::{Component, Path, PathBuf};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Source, test, bench, script and manifest files below `dir` (not build output or venvs).
fn code_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        if p.is_dir() {
            if !matches!(
                name.as_str(),
                "target" | ".git" | ".venv" | "node_modules" | "__pycache__"
            ) {
                code_files(&p, out);
            }
        } else if name == "run"
            || [".rs", ".sh", ".py", ".toml", ".txt", ".cfg"]
                .iter()
                .any(|x| name.ends_with(x))
        {
            out.push(p);
        }
    }
}

/// `base` joined with the relative `rel`, normalised; `None` if it climbs above the root.
fn resolve_inside(base: &Path, rel: &str) -> Option<PathBuf> {
    let mut parts: Vec<String> = base
        .components()
        .filter_map(|c| match c {
            Component::Normal(s) => Some(s.to_string_lossy().into_owned()),
            _ => None,
        })
        .collect();
    for c in Path::new(rel).components() {
        match c {
            Component::ParentDir => {
                parts.pop()?;
            }
            Component::Normal(s) => parts.push(s.to_string_lossy().into_owned()),
            _ => {}
        }
    }
    Some(parts.iter().collect())
}

#[test]
fn nothing_in_the_repository_reads_outside_it() {
    let root = root();
    let mut files = Vec::new();
    code_files(&root, &mut files);
    assert!(files.len() > 50, "found only {} files", files.len());
    let mut outside = Vec::new();
    for f in &files {
        let Ok(text) = std::fs::read_to_string(f) else {
            continue;
        };
        let rel_dir = f.parent().unwrap().strip_prefix(&root).unwrap();
        for (i, line) in text.lines().enumerate() {
            let mut rest = line;
            while let Some(at) = rest.find("../") {
                // The path-like token around this `../`.
                let start = rest[..at]
                    .rfind(|c: char| !(c.is_alphanumeric() || "._-/".contains(c)))
                    .map_or(0, |k| k + 1);
                let end = rest[at..]
                    .find(|c: char| !(c.is_alphanumeric() || "._-/".contains(c)))
                    .map_or(rest.len(), |k| at + k);
                let token = &rest[start..end];
                // Relative to the file (`#[path]`, scripts) or to the repository root
                // (`CARGO_MANIFEST_DIR`, commands run from the root): inside if either is.
                let inside = !token.starts_with('/')
                    && (resolve_inside(rel_dir, token).is_some()
                        || resolve_inside(Path::new(""), token).is_some());
                if !inside {
                    outside.push(format!(
                        "{}:{}: {token}",
                        f.strip_prefix(&root).unwrap().display(),
                        i + 1
                    ));
                }
                rest = &rest[end.max(at + 3)..];
            }
        }
    }
    assert!(
        outside.is_empty(),
        "these refer to paths outside the repository (a clone has nothing beside it):\n{}",
        outside.join("\n")
    );
}

#[test]
fn the_check_finds_a_path_outside() {
    // The scanner's own rule, on the pattern that broke fresh clones before (spelt at run time
    // so that this file does not trip the scan itself).
    let up = |n: usize| "../".repeat(n);
    let shared = format!("{}shared/maps", up(1));
    assert!(resolve_inside(Path::new(""), &shared).is_none());
    assert_eq!(
        resolve_inside(Path::new("tests"), &shared),
        Some(PathBuf::from("shared/maps"))
    );
    assert!(resolve_inside(Path::new("tests/a"), &format!("{}x", up(3))).is_none());
    assert_eq!(
        resolve_inside(Path::new("tests/pymavlink_harness"), "../interop/mod.rs"),
        Some(PathBuf::from("tests/interop/mod.rs"))
    );
}

#[test]
fn course_maps_are_the_course_files_byte_for_byte() {
    let dir = root().join("missions/course");
    let readme = std::fs::read_to_string(dir.join("README.md")).unwrap();
    let mut listed = Vec::new();
    for line in readme
        .lines()
        .filter(|l| l.starts_with("| ") && l.contains(".json"))
    {
        let cells: Vec<&str> = line.split('|').map(str::trim).collect();
        let (file, sha) = (cells[1], cells[cells.len() - 2]);
        let bytes = std::fs::read(dir.join(file)).unwrap_or_else(|e| panic!("{file}: {e}"));
        let got = Sha256::digest(&bytes)
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect::<String>();
        assert_eq!(got, sha, "{file} is not the file its provenance line names");
        listed.push(file.to_string());
    }
    let mut on_disk: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".json"))
        .collect();
    on_disk.sort();
    listed.sort();
    assert_eq!(on_disk, listed, "every course map has a provenance line");
    assert_eq!(listed.len(), 8);
}
