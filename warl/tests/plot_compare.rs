//! `warl plot --compare`: the cross-task figure (paper Fig. 5 [a-f]-1) from committed runs, and
//! a clear error for a directory without metrics.

mod common;

use std::path::Path;
use std::time::Duration;

use common::*;

#[test]
fn compare_draws_one_panel_per_run_and_names_a_bad_directory() {
    let tmp = TempDir::new("plot-compare");
    let results = Path::new(env!("CARGO_MANIFEST_DIR")).join("../results");
    let out = tmp.join("fig5.png");
    let dirs =
        ["hurdle-jump-go2-s4", "ledge-jump-go2-s4"].map(|d| results.join(d).display().to_string());
    let mut a = vec!["plot", "--compare", &dirs[0], &dirs[1], "--out"];
    let o = out.display().to_string();
    a.push(&o);
    let r = warl(&args(&a), tmp.path(), Duration::from_secs(60));
    assert!(r.status.success(), "{}", r.stderr);
    let png = std::fs::read(&out).unwrap();
    assert_eq!(&png[..4], b"\x89PNG");
    // Two panels side by side: 2 x 480 px wide.
    let width = u32::from_be_bytes(png[16..20].try_into().unwrap());
    assert_eq!(width, 960);
    let empty = tmp.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let e = empty.display().to_string();
    let r = warl(
        &args(&["plot", "--compare", &dirs[0], &e, "--out", &o]),
        tmp.path(),
        Duration::from_secs(60),
    );
    assert!(!r.status.success());
    assert!(r.stderr.contains("metrics.jsonl"), "{}", r.stderr);
}
