//! The invariant ARCHITECTURE.md states, checked: the pure layers — planning, trajectory,
//! control, the flight pipeline, the commander's state machine, the simulated vehicle's model and
//! the wire crate — import no sockets, no clocks, no tokio and no clap. Time is passed in; the I/O
//! edge (`app/`, `gcs/`, `vehicle/`, the SITL's `link/`, `commander/thread.rs`) owns the rest.
//!
//! The scan reads the code as a compiler would see its names: comments (doc comments included),
//! string and character literals are blanked first, and grouped imports (`use std::{net,
//! time::Instant}`) are expanded into their full paths. The scanner has tests of its own below, so
//! the guard can fail. What it cannot see: an alias of a module that is then used by its alias
//! (`use std::thread as t; t::sleep(..)`) — review catches that, the scan does not.

use std::path::{Path, PathBuf};

/// The pure layers: files, or folders scanned recursively (paths from the workspace root).
const PURE: &[&str] = &[
    "src/planner.rs",
    "src/occupancy.rs",
    "src/world.rs",
    "src/fence.rs",
    "src/trajectory.rs",
    "src/trajectory",
    "src/control",
    "src/flight",
    "src/commander",
    "sitl/src/dynamics.rs",
    "sitl/src/attitude.rs",
    "sitl/src/sim.rs",
    "sitl/src/harness.rs",
    "sitl/src/faults.rs",
    "sitl/src/environment.rs",
    "wire/src",
];

/// Files inside [`PURE`] folders that are the I/O edge by design, with the reason.
const EDGE: &[(&str, &str)] = &[
    (
        "src/commander/thread.rs",
        "the commander's thread: paces the pure state machine on the wall clock and answers \
         the GCS side over tokio channels",
    ),
    (
        "wire/src/spin.rs",
        "the lockstep hot path's bounded spin-receive on a UDP socket, shared by both ends",
    ),
];

/// Wall-clock reads a pure-layer file may make: (file, token, exact number of occurrences,
/// reason). Exact, so a new use fails and so does an exception that is no longer needed.
const EXCEPTIONS: &[(&str, &str, usize, &str)] = &[
    (
        "src/flight/prepare.rs",
        "Instant",
        3,
        "`prepare` (fly's orchestrator) times its two steps for the reported planning_ms and \
         trajectory_ms; the steps it times (`plan_route`, `fit_route`) read no clock",
    ),
    (
        "src/flight/track.rs",
        "Instant",
        2,
        "`track` reports a flight's wall_time_s (the real-time factor); the loop itself runs \
         on vehicle time only",
    ),
    (
        "src/flight/replan.rs",
        "Instant",
        2,
        "a repair in flight reports its wall time (replan_ms_p50/p95); what it decides reads \
         no clock",
    ),
];

/// Names that mean a socket, a clock, tokio or clap wherever they appear.
const FORBIDDEN_NAMES: &[&str] = &[
    "UdpSocket",
    "TcpStream",
    "TcpListener",
    "Instant",
    "SystemTime",
    "tokio",
    "clap",
];

/// Consecutive path segments that mean the same: (first, second, what to call it).
const FORBIDDEN_PAIRS: &[(&str, &str, &str)] = &[
    ("std", "net", "std::net"),
    ("thread", "sleep", "std::thread::sleep"),
];

#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
struct Violation {
    line: usize,
    what: String,
}

/// `src` with comments, string literals and character literals replaced by spaces (newlines
/// kept, so line numbers still hold). Lifetimes are left alone.
fn blank_comments_and_literals(src: &str) -> String {
    let c: Vec<char> = src.chars().collect();
    let mut out = c.clone();
    let ident = |ch: char| ch.is_alphanumeric() || ch == '_';
    let blank = |out: &mut Vec<char>, from: usize, to: usize| {
        for ch in &mut out[from..to.min(c.len())] {
            if *ch != '\n' {
                *ch = ' ';
            }
        }
    };
    let mut i = 0;
    while i < c.len() {
        let next = c.get(i + 1).copied();
        if c[i] == '/' && next == Some('/') {
            let end = (i..c.len()).find(|&k| c[k] == '\n').unwrap_or(c.len());
            blank(&mut out, i, end);
            i = end;
        } else if c[i] == '/' && next == Some('*') {
            // Block comments nest in Rust.
            let (mut depth, mut k) = (1, i + 2);
            while k < c.len() && depth > 0 {
                if c[k] == '/' && c.get(k + 1) == Some(&'*') {
                    depth += 1;
                    k += 2;
                } else if c[k] == '*' && c.get(k + 1) == Some(&'/') {
                    depth -= 1;
                    k += 2;
                } else {
                    k += 1;
                }
            }
            blank(&mut out, i, k);
            i = k;
        } else if (c[i] == 'r' || (c[i] == 'b' && next == Some('r')))
            && (i == 0 || !ident(c[i - 1]))
            && {
                let h = if c[i] == 'b' { i + 2 } else { i + 1 };
                let hashes = (h..c.len()).take_while(|&k| c[k] == '#').count();
                c.get(h + hashes) == Some(&'"')
            }
        {
            // Raw string: r"…", r#"…"#, br##"…"## — no escapes, ends at `"` + the same hashes.
            let h = if c[i] == 'b' { i + 2 } else { i + 1 };
            let hashes = (h..c.len()).take_while(|&k| c[k] == '#').count();
            let mut k = h + hashes + 1;
            let end = loop {
                if k >= c.len() {
                    break c.len();
                }
                if c[k] == '"' && (1..=hashes).all(|j| c.get(k + j) == Some(&'#')) {
                    break k + 1 + hashes;
                }
                k += 1;
            };
            blank(&mut out, i, end);
            i = end;
        } else if c[i] == '"' {
            let mut k = i + 1;
            while k < c.len() && c[k] != '"' {
                k += if c[k] == '\\' { 2 } else { 1 };
            }
            blank(&mut out, i, k + 1);
            i = k + 1;
        } else if c[i] == '\'' {
            // A character literal ('x', '\n', '\u{1F600}', '\'') or a lifetime ('a, 'static).
            if next == Some('\\') {
                let mut k = i + 2;
                while k < c.len() && c[k] != '\'' {
                    k += 1;
                }
                blank(&mut out, i, k + 1);
                i = k + 1;
            } else if c.get(i + 2) == Some(&'\'') {
                blank(&mut out, i, i + 3);
                i += 3;
            } else {
                i += 1;
            }
        } else {
            i += 1;
        }
    }
    out.into_iter().collect()
}

#[derive(Debug, Clone, PartialEq)]
enum Tok {
    Ident(String),
    Path, // `::`
    Punct(char),
}

fn tokens(code: &str) -> Vec<(Tok, usize)> {
    let c: Vec<char> = code.chars().collect();
    let mut out = Vec::new();
    let (mut i, mut line) = (0, 1);
    while i < c.len() {
        let ch = c[i];
        if ch == '\n' {
            line += 1;
            i += 1;
        } else if ch.is_whitespace() {
            i += 1;
        } else if ch == 'r'
            && c.get(i + 1) == Some(&'#')
            && c.get(i + 2).is_some_and(|x| x.is_alphabetic() || *x == '_')
            && (i == 0 || !(c[i - 1].is_alphanumeric() || c[i - 1] == '_'))
        {
            // A raw identifier `r#name` names `name`.
            i += 2;
        } else if ch.is_alphanumeric() || ch == '_' {
            let start = i;
            while i < c.len() && (c[i].is_alphanumeric() || c[i] == '_') {
                i += 1;
            }
            out.push((Tok::Ident(c[start..i].iter().collect()), line));
        } else if ch == ':' && c.get(i + 1) == Some(&':') {
            out.push((Tok::Path, line));
            i += 2;
        } else {
            out.push((Tok::Punct(ch), line));
            i += 1;
        }
    }
    out
}

/// The full paths a `use` tree names, from its tokens after `use` up to (not including) `;`.
/// `std::{net, time::{Duration, Instant}}` → `std::net`, `std::time::Duration`, `std::time::Instant`.
fn expand_use(toks: &[Tok]) -> Vec<Vec<String>> {
    fn tree(toks: &[Tok], mut at: usize, prefix: &[String], out: &mut Vec<Vec<String>>) -> usize {
        let mut path = prefix.to_vec();
        loop {
            match toks.get(at) {
                Some(Tok::Ident(w)) if w == "as" => {
                    // `… as alias`: the path is what it names; skip the alias.
                    out.push(path.clone());
                    return at + 2;
                }
                Some(Tok::Ident(w)) => {
                    path.push(w.clone());
                    at += 1;
                }
                Some(Tok::Path) => at += 1,
                Some(Tok::Punct('{')) => {
                    at += 1;
                    while !matches!(toks.get(at), None | Some(Tok::Punct('}'))) {
                        at = tree(toks, at, &path, out);
                        if toks.get(at) == Some(&Tok::Punct(',')) {
                            at += 1;
                        }
                    }
                    return at + 1;
                }
                Some(Tok::Punct('*')) => {
                    path.push("*".into());
                    out.push(path);
                    return at + 1;
                }
                _ => {
                    out.push(path);
                    return at;
                }
            }
        }
    }
    let mut out = Vec::new();
    tree(toks, 0, &[], &mut out);
    out
}

fn pair_violations(segments: &[String], line: usize, out: &mut Vec<Violation>) {
    for w in segments.windows(2) {
        for &(a, b, what) in FORBIDDEN_PAIRS {
            if w[0] == a && w[1] == b {
                out.push(Violation {
                    line,
                    what: what.into(),
                });
            }
        }
    }
}

/// Every forbidden name or path in `src`, once per line.
fn scan(src: &str) -> Vec<Violation> {
    let toks = tokens(&blank_comments_and_literals(src));
    let mut found = Vec::new();
    for (t, line) in &toks {
        if let Tok::Ident(w) = t {
            if FORBIDDEN_NAMES.contains(&w.as_str()) {
                found.push(Violation {
                    line: *line,
                    what: w.clone(),
                });
            }
        }
    }
    // Written-out paths: `std::net::UdpSocket`, `std::thread::sleep(..)`, `thread::sleep(..)`.
    let mut i = 0;
    while i < toks.len() {
        let line = toks[i].1;
        let mut segs = Vec::new();
        while let Some((Tok::Ident(w), _)) = toks.get(i) {
            segs.push(w.clone());
            i += 1;
            if toks.get(i).map(|t| &t.0) != Some(&Tok::Path) {
                break;
            }
            i += 1;
        }
        pair_violations(&segs, line, &mut found);
        if segs.is_empty() {
            i += 1;
        }
    }
    // Grouped imports: `use std::{net, thread::sleep};`.
    for (k, (t, line)) in toks.iter().enumerate() {
        if *t != Tok::Ident("use".into()) {
            continue;
        }
        let body: Vec<Tok> = toks[k + 1..]
            .iter()
            .map(|(t, _)| t.clone())
            .take_while(|t| *t != Tok::Punct(';'))
            .collect();
        for path in expand_use(&body) {
            pair_violations(&path, *line, &mut found);
        }
    }
    found.sort();
    found.dedup();
    found
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn rust_files(p: &Path, out: &mut Vec<PathBuf>) {
    if p.is_dir() {
        let mut entries: Vec<PathBuf> = std::fs::read_dir(p)
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        entries.sort();
        for e in entries {
            rust_files(&e, out);
        }
    } else if p.extension().is_some_and(|x| x == "rs") {
        out.push(p.to_path_buf());
    }
}

#[test]
fn pure_layers_import_no_sockets_clocks_tokio_or_clap() {
    let root = root();
    let mut files = Vec::new();
    for layer in PURE {
        let p = root.join(layer);
        assert!(p.exists(), "pure layer {layer} is gone: update PURE");
        rust_files(&p, &mut files);
    }
    for (edge, _) in EDGE {
        assert!(
            files.contains(&root.join(edge)),
            "edge file {edge} is not in a pure folder any more: update EDGE"
        );
    }
    files.retain(|f| !EDGE.iter().any(|(e, _)| root.join(e) == *f));
    // Today 50 files; a scan that finds far fewer has lost its way.
    assert!(files.len() >= 40, "scanned only {} files", files.len());

    let mut problems = Vec::new();
    for f in &files {
        let rel = f
            .strip_prefix(&root)
            .unwrap()
            .to_string_lossy()
            .into_owned();
        let src = std::fs::read_to_string(f).unwrap();
        let found = scan(&src);
        for &(file, token, count, why) in EXCEPTIONS.iter().filter(|e| e.0 == rel) {
            let n = found.iter().filter(|v| v.what == token).count();
            if n != count {
                problems.push(format!(
                    "{file}: the exception allows {count} lines with `{token}` ({why}); found {n}: \
                     update EXCEPTIONS only if the new use is as narrow"
                ));
            }
        }
        for v in found {
            if !EXCEPTIONS.iter().any(|e| e.0 == rel && e.1 == v.what) {
                problems.push(format!("{rel}:{}: `{}`", v.line, v.what));
            }
        }
    }
    for (file, ..) in EXCEPTIONS {
        assert!(
            files.contains(&root.join(file)),
            "exception for {file}, which is not scanned"
        );
    }
    assert!(
        problems.is_empty(),
        "pure layers must not use sockets, clocks, tokio or clap (pass time in; the I/O edge \
         is app/, gcs/, vehicle/, sitl's link/, commander/thread.rs, wire/src/spin.rs):\n  {}",
        problems.join("\n  ")
    );
}

fn whats(src: &str) -> Vec<String> {
    scan(src).into_iter().map(|v| v.what).collect()
}

#[test]
fn the_scanner_catches_grouped_imports_and_written_out_paths() {
    // Grouped import: `net` alone says nothing until the group is expanded.
    assert_eq!(
        scan("use std::{net, time::Instant};\n"),
        vec![
            Violation {
                line: 1,
                what: "Instant".into()
            },
            Violation {
                line: 1,
                what: "std::net".into()
            },
        ]
    );
    assert_eq!(
        whats("use std::{\n    io,\n    net::{self},\n};"),
        vec!["std::net"]
    );
    assert_eq!(
        whats("use std::{thread::sleep, io};"),
        vec!["std::thread::sleep"]
    );
    assert_eq!(
        whats("use std::thread::{sleep as nap};"),
        vec!["std::thread::sleep"]
    );
    assert_eq!(whats("use std::net::*;"), vec!["std::net"]);
    // Fully-qualified paths, no import at all, on the line they are on.
    assert_eq!(
        scan("fn f() {\n    let t = std::time::Instant::now();\n}"),
        vec![Violation {
            line: 2,
            what: "Instant".into()
        }]
    );
    assert_eq!(
        whats("fn f() { std::thread::sleep(d); }"),
        vec!["std::thread::sleep"]
    );
    assert_eq!(
        whats("use std::thread;\nfn f() { thread::sleep(d); }"),
        vec!["std::thread::sleep"]
    );
    assert_eq!(
        whats("fn f() -> ::std::net::SocketAddr { todo!() }"),
        vec!["std::net"]
    );
    assert_eq!(whats("#[tokio::main]\nasync fn main() {}"), vec!["tokio"]);
    assert_eq!(whats("#[derive(clap::Parser)]\nstruct A;"), vec!["clap"]);
    assert_eq!(
        whats("fn f(s: &std::time::SystemTime) {}"),
        vec!["SystemTime"]
    );
    assert_eq!(whats("fn f(s: &r#tokio::Foo) {}"), vec!["tokio"]);
}

#[test]
fn the_scanner_ignores_comments_strings_and_lookalikes() {
    let clean = r####"
//! The commander never uses tokio; the thread does (std::net, Instant).
/// Sleeps like `std::thread::sleep`, but in simulated time.
/* a block comment naming UdpSocket, /* nested: clap */ still a comment: SystemTime */
fn f<'a>(x: &'a str) -> char {
    let _ = "std::net::UdpSocket and tokio in a string";
    let _ = "an escaped quote \" then Instant, still in the string";
    let _ = r#"raw: "use std::{net, time::Instant};""#;
    let _ = br##"raw bytes: TcpStream "# clap"##;
    let _instantaneous = 1.0; // Instant in a trailing comment
    let _ = '"'; // a quote character must not open a string: Instant
    let sleep = std::time::Duration::from_millis(1);
    let _ = (x, sleep);
    'x'
}
"####;
    assert_eq!(scan(clean), vec![]);
    // …and code after those tricks is still read.
    let after = format!("{clean}use std::net::UdpSocket;\n");
    let line = clean.lines().count() + 1;
    assert_eq!(
        scan(&after),
        vec![
            Violation {
                line,
                what: "UdpSocket".into()
            },
            Violation {
                line,
                what: "std::net".into()
            },
        ]
    );
}
