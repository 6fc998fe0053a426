//! The `afdi` binary: `reproduce --json` gives the documented shape, `design` works, bad input
//! fails with a message and a non-zero status.

use std::process::Command;

fn afdi(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_afdi"))
        .args(args)
        .output()
        .expect("runs the binary")
}

fn check_reproduction(json: &serde_json::Value, mode: &str, runs: u64) {
    assert_eq!(
        json["case"].as_str().map(|s| s.starts_with("three-tank")),
        Some(true)
    );
    assert_eq!(json["mode"], mode);
    assert_eq!(json["runs_per_scenario"], runs);
    let results = json["results"].as_array().expect("results");
    let criteria: Vec<&str> = results
        .iter()
        .filter_map(|r| r["criterion"].as_str())
        .collect();
    assert_eq!(criteria, ["nominal", "d", "ds", "e", "pac"]);
    for r in results {
        assert!(r["design"]["u1"].is_f64() && r["design"]["u2"].is_f64());
        assert!(
            r["k"]
                .as_u64()
                .is_some_and(|k| k % 2 == 1 && (3..=21).contains(&k))
        );
        let a = r["accuracy"].as_f64().expect("accuracy");
        assert!((0.0..=1.0).contains(&a));
        assert_eq!(r["ccr"].as_array().map(Vec::len), Some(3));
        let confusion = r["confusion"].as_array().expect("confusion");
        assert_eq!(confusion.len(), 3);
        assert_eq!(r["auc"].as_array().map(Vec::len), Some(2));
    }
}

#[test]
fn reproduce_json_steady_and_dynamic() {
    let out = afdi(&["reproduce", "three-tank", "--runs", "100", "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    check_reproduction(&json, "steady", 100);
    assert!(
        String::from_utf8_lossy(&out.stderr).contains('%'),
        "progress on stderr"
    );

    let out = afdi(&[
        "reproduce",
        "three-tank",
        "--dynamic",
        "--runs",
        "50",
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    check_reproduction(&json, "dynamic", 50);
    assert_eq!(json["case"], "three-tank-dynamic");
}

#[test]
fn design_json() {
    let out = afdi(&[
        "design",
        "--case",
        "three-tank",
        "--criterion",
        "ds",
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(json["criterion"], "ds");
    assert_eq!(json["constraint"], "robust");
    assert!(json["information"]["rank"].as_u64().is_some());
    assert!(json["margins"].as_array().is_some_and(|m| !m.is_empty()));
}

#[test]
fn bad_input_fails_cleanly() {
    for args in [
        &["design", "--case", "nowhere", "--criterion", "d"][..],
        &["design", "--case", "three-tank", "--criterion", "x"],
        &["reproduce", "three-tank", "--runs", "0"],
        &["reproduce", "three-tank", "--nominal", "1,2"],
    ] {
        let out = afdi(args);
        assert!(!out.status.success(), "{args:?} succeeded");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("error"), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}
