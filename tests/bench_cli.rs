//! End-to-end tests of `nenv bench`: the figures and the rule they follow, in both outputs.

mod common;

use common::{asset, fails_with, nenv, ok, s};

#[test]
fn bench_states_its_rule_and_prints_finite_figures() {
    let map = asset("noon_grass_1k.hdr");
    let out = nenv(&[
        "bench",
        s(&map),
        "--n",
        "1250",
        "--round-s",
        "0.002",
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_str(&ok(&out)).unwrap();
    let rule = v["rule"].as_str().unwrap();
    assert_eq!(
        rule,
        "thread CPU time, best of 5 rounds of at least 0.002 s each, after a warm-up call"
    );
    assert_eq!(v["batch"], 625);
    for (section, ops) in [("figures", 3), ("wall_clock", 3)] {
        let figures = v[section].as_object().unwrap();
        assert_eq!(figures.len(), ops, "{v}");
        for (op, methods) in figures {
            let methods = methods.as_object().unwrap();
            let want = if op == "radiance" { 2 } else { 3 };
            assert_eq!(methods.len(), want, "{op}: {v}");
            for (m, x) in methods {
                let x = x.as_f64().unwrap();
                assert!(x.is_finite() && x > 0.0, "{section} {op} {m}: {x}");
            }
        }
    }

    // The table says the same rule under it.
    let out = nenv(&[
        "bench",
        s(&map),
        "--n",
        "625",
        "--threads",
        "2",
        "--round-s",
        "0",
    ]);
    let text = ok(&out);
    assert!(
        text.starts_with("| op | method | M/s per thread (CPU time) |"),
        "{text}"
    );
    assert!(text.contains("| sample | pc |") && text.contains("| radiance | bilinear |"));
    let last = text.lines().last().unwrap();
    assert!(
        last.starts_with("M elements per second per thread: thread CPU time, best of 5 rounds"),
        "{last}"
    );
}

#[test]
fn bench_refuses_a_missing_map_and_bad_round_times() {
    let out = nenv(&["bench", "no/such/map.hdr"]);
    fails_with(&out, "no/such/map.hdr");
    let map = asset("noon_grass_1k.hdr");
    for bad in ["-1", "NaN", "inf", "61"] {
        let out = nenv(&["bench", s(&map), &format!("--round-s={bad}")]);
        fails_with(&out, "--round-s must be between 0 and 60 seconds");
        assert!(out.stdout.is_empty());
    }
}
