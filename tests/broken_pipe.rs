//! `quadpilot fly … | head`: a reader that closes stdout early must not make the binary panic
//! (`println!` panics on a broken pipe; the command line writes through `app::write_stdout`).

mod common;

use std::io::Read;
use std::process::Stdio;

/// Run `quadpilot ARGS` with its stdout a pipe whose read end is closed before the command
/// writes anything; returns its exit code and stderr.
fn with_stdout_closed(args: &[&str]) -> (Option<i32>, String) {
    let mut child = common::bin()
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn quadpilot");
    // Close the read end now: the command plans (and flies) before its first line.
    drop(child.stdout.take());
    let mut stderr = String::new();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut stderr)
        .unwrap();
    let status = child.wait().unwrap();
    (status.code(), stderr)
}

#[test]
fn fly_into_a_closed_pipe_exits_quietly() {
    let (code, stderr) =
        with_stdout_closed(&["fly", "missions/double_pillar.json", "--in-process"]);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(!stderr.contains("Broken pipe"), "{stderr}");
    assert_eq!(code, Some(0), "{stderr}");
}

#[test]
fn plan_into_a_closed_pipe_exits_quietly() {
    let (code, stderr) = with_stdout_closed(&["plan", "missions/maze.json"]);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert_eq!(code, Some(0), "{stderr}");
}
