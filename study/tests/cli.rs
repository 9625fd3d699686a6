//! `planner bench` refuses bad input before the first mission flies: every count that can be
//! zero, a window larger than the grid, an unwritable output path. Each case asks for a
//! million missions, so a check made after the run would not return within the deadline.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Runs `planner bench` with `args` after `--missions 1000000`; returns its stderr, failing
/// the test if it succeeds or takes more than 20 s.
fn refused(args: &[&str]) -> String {
    let mut child = Command::new(env!("CARGO_BIN_EXE_planner"))
        .arg("bench")
        .args(["--missions", "1000000", "--scenario", "paper-gmm"])
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the planner binary runs");
    let started = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().expect("waiting for the planner") {
            break status;
        }
        if started.elapsed() > Duration::from_secs(20) {
            child.kill().expect("stopping the planner");
            panic!("`planner bench {args:?}` was not refused up front");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let output = child.wait_with_output().expect("reading stderr");
    let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
    assert!(!status.success(), "{args:?} was accepted: {stderr}");
    stderr
}

#[test]
fn zero_counts_are_refused() {
    let e = refused(&["--sweep", "--sweep-missions", "0"]);
    assert!(e.contains("--sweep-missions must be at least 1"), "{e}");
    let e = refused(&["--window", "0"]);
    assert!(e.contains("--window"), "{e}");
    let out = Command::new(env!("CARGO_BIN_EXE_planner"))
        .args(["bench", "--missions", "0"])
        .output()
        .expect("the planner binary runs");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--missions must be at least 1"));
}

#[test]
fn window_larger_than_the_grid_is_refused() {
    let e = refused(&["--window", "1000000"]);
    assert!(e.contains("W = 1000000") && e.contains("5292"), "{e}");
}

#[test]
fn invalid_sensor_rate_is_refused() {
    let e = refused(&["--true-e-d", "1.5"]);
    assert!(e.contains("e_d"), "{e}");
}

#[test]
fn unwritable_output_paths_are_refused_before_the_run() {
    let e = refused(&["--json", "/nonexistent-folder/bench.json"]);
    assert!(e.contains("/nonexistent-folder/bench.json"), "{e}");
    let file = std::env::temp_dir().join(format!("planner-cli-test-{}", std::process::id()));
    std::fs::write(&file, b"a file, not a folder").expect("writing a temp file");
    let e = refused(&["--plot", file.to_str().expect("a UTF-8 temp path")]);
    std::fs::remove_file(&file).expect("removing the temp file");
    assert!(e.contains("plot folder"), "{e}");
}

#[test]
fn detector_rates_are_checked_and_a_card_needs_no_hand_typed_rates() {
    let e = refused(&["--e-f", "1.5"]);
    assert!(e.contains("e_f"), "{e}");
    let e = refused(&["--card", "/nonexistent/model.json"]);
    assert!(e.contains("/nonexistent/model.json"), "{e}");
    let e = refused(&["--card", "x.json", "--e-d", "0.2"]);
    assert!(e.contains("cannot be used with"), "{e}");
}

/// A card in the temp folder with a three-point ROC; returns its path.
fn card_with_roc(tag: &str) -> std::path::PathBuf {
    let repo = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let text = std::fs::read_to_string(repo.join("models/sar.json")).expect("the shipped card");
    let mut card: serde_json::Value = serde_json::from_str(&text).expect("card JSON");
    card["roc"] = serde_json::json!([
        {"threshold": 0.1, "e_d": 0.02, "e_f": 0.7},
        {"threshold": 0.5, "e_d": 0.1, "e_f": 0.02},
        {"threshold": 0.9, "e_d": 0.85, "e_f": 0.0},
    ]);
    let path = std::env::temp_dir().join(format!("planner-op-{tag}-{}.json", std::process::id()));
    std::fs::write(&path, serde_json::to_string(&card).expect("JSON")).expect("writing the card");
    path
}

#[test]
fn operating_point_is_chosen_by_the_study_and_written_into_the_card() {
    let card = card_with_roc("write");
    let plot = card.with_extension("png");
    let out = Command::new(env!("CARGO_BIN_EXE_planner"))
        .args(["operating-point", "--missions", "8", "--write", "--card"])
        .arg(&card)
        .arg("--plot")
        .arg(&plot)
        .output()
        .expect("the planner binary runs");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("chosen: threshold 0.5"), "{stdout}");
    let written: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&card).expect("card")).expect("JSON");
    assert_eq!(written["planner"]["threshold"], serde_json::json!(0.5));
    assert_eq!(written["planner"]["e_f"], serde_json::json!(0.02));
    let curve = written["planner"]["operating_point"]["curve"]
        .as_array()
        .expect("curve");
    assert_eq!(curve.len(), 3);
    let png = std::fs::read(&plot).expect("the curve figure");
    assert!(png.starts_with(b"\x89PNG"), "not a PNG");
    // The written card is one the bench (and the detector) accept.
    let bench = Command::new(env!("CARGO_BIN_EXE_planner"))
        .args(["bench", "--missions", "3", "--scenario", "paper-gmm"])
        .args(["--planner", "gain-rate", "--card"])
        .arg(&card)
        .output()
        .expect("the planner binary runs");
    let table = String::from_utf8_lossy(&bench.stdout).into_owned();
    assert!(bench.status.success(), "{table}");
    assert!(table.contains("e_d 0.1 e_f 0.02"), "{table}");
    let _ = std::fs::remove_file(&card);
    let _ = std::fs::remove_file(&plot);
}

#[test]
fn operating_point_needs_a_roc() {
    let card = card_with_roc("noroc");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&card).expect("card")).expect("JSON");
    v.as_object_mut().map(|o| o.remove("roc"));
    std::fs::write(&card, v.to_string()).expect("writing");
    let out = Command::new(env!("CARGO_BIN_EXE_planner"))
        .args(["operating-point", "--card"])
        .arg(&card)
        .output()
        .expect("the planner binary runs");
    let _ = std::fs::remove_file(&card);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(stderr.contains("has no `roc`"), "{stderr}");
}
