//! `sd360 bench` on the fixture model, CPU backend only, no Python: the JSON report's figures.

use sd360_core::serde_json::{self, Value};
use std::path::{Path, PathBuf};
use std::process::Command;

fn repo(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").join(rel)
}

#[test]
fn bench_fixture_model_on_the_cpu() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("out.json");
    let o = Command::new(env!("CARGO_BIN_EXE_sd360"))
        .args(["bench", "--model"])
        .arg(repo("tests/fixtures/tiny.onnx"))
        .args(["--runs", "2", "--warmup", "0", "--no-python", "--backends", "cpu", "--threads", "2", "--json"])
        .arg(&json)
        .output()
        .expect("run sd360");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("sd360 cpu network") && stdout.contains("load average"), "{stdout}");

    let report: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(report["format"], "sd360-bench-v1");
    let rows = report["rows"].as_array().unwrap();
    let engines: Vec<&str> = rows.iter().map(|r| r["engine"].as_str().unwrap()).collect();
    assert_eq!(engines, ["sd360 cpu network", "sd360 cpu estimate"]);
    for r in rows {
        let [median, min, max] = ["median_s", "min_s", "max_s"].map(|k| r[k].as_f64().unwrap());
        assert!(min > 0.0 && min <= median && median <= max, "{r}");
        assert!(r["peak_mib"].as_f64().unwrap() > 0.0, "{r}");
        assert_eq!(r["image_hw"], serde_json::json!([64, 128]));
        assert!(r["time_ratio"].is_null() && r["error"].is_null(), "{r}");
    }
    let w = &report["workers"][0];
    assert_eq!(w["network"]["times_s"].as_array().unwrap().len(), 2);
    assert!(w["describe"].as_str().unwrap().contains("tract"));
    assert_eq!(w["disparity"]["finite"], true);
    assert_eq!(report["python"], serde_json::json!([]), "no Python run");
}

#[test]
fn bench_rejects_bad_arguments() {
    let run = |args: &[&str]| Command::new(env!("CARGO_BIN_EXE_sd360")).args(args).output().unwrap();
    let o = run(&["bench", "--sizes", "100", "--no-python"]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("multiple of 16"));
    let o = run(&["bench", "--runs", "0", "--no-python"]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("--runs"));
    let o = run(&["bench", "--json", "out.txt", "--no-python"]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains(".json"));
}

#[test]
fn bench_profiles_tract_and_times_the_plain_graph_next_to_the_rewritten_one() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("out.json");
    let o = Command::new(env!("CARGO_BIN_EXE_sd360"))
        .args(["bench", "--model"])
        .arg(repo("tests/fixtures/tiny.onnx"))
        .args(["--runs", "1", "--warmup", "0", "--no-python", "--backends", "cpu-plain,cpu", "--threads", "1"])
        .args(["--profile", "--json"])
        .arg(&json)
        .output()
        .expect("run sd360");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("sd360 cpu-plain network") && stdout.contains("where tract's time goes"), "{stdout}");
    let report: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let workers = report["workers"].as_array().unwrap();
    assert!(workers[0]["describe"].as_str().unwrap().contains("plain graph"), "{}", workers[0]["describe"]);
    assert!(workers[1]["describe"].as_str().unwrap().contains("exact graph rewrite"), "{}", workers[1]["describe"]);
    for w in workers {
        let p = &w["tract_profile"];
        let total = p["total_s"].as_f64().unwrap();
        let by_op: f64 = p["by_op"].as_array().unwrap().iter().map(|e| e["seconds"].as_f64().unwrap()).sum();
        assert!(total > 0.0 && (by_op - total).abs() < 1e-9 * total.max(1.0), "{p}");
        assert!(p["by_op"].as_array().unwrap().iter().any(|e| e["op"].as_str().unwrap().contains("Conv")), "{p}");
        // The tensor peak holds at least the largest output.
        let live = p["tensor_peak"]["live_mib"].as_f64().unwrap();
        assert!(live > 0.0 && live >= p["largest_outputs"][0]["output_mib"].as_f64().unwrap(), "{p}");
        // The counted heap: the plan's tables before the run; during it, at least its largest
        // output on top of them, and no more than the process ever had resident.
        let setup = w["heap_setup_mib"].as_f64().unwrap();
        let peak = p["heap_peaks"][0]["heap_mib"].as_f64().unwrap();
        assert!(setup > 0.0 && peak >= setup + p["largest_outputs"][0]["output_mib"].as_f64().unwrap(), "{w}");
        assert!(w["heap_peak_network_mib"].as_f64().unwrap() <= w["peak_network_mib"].as_f64().unwrap(), "{w}");
    }
}
