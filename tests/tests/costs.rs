//! What the supervisor judged, in the trace next to the planner's own cost
//! terms (issue 19), and `tandem costs`, the comparison of those terms
//! around the gap and the box, ours against the baseline.

use tandem_tests::{heavy, json, run_lockstep, tandem, temp_dir};

fn f(v: &serde_json::Value) -> Option<f64> {
    v.as_f64()
}

/// Paper 4.2.1 on this MPC: in `narrow-gap` every frame of ours carries
/// the judged signals; before `D_cost` fires its window median is above
/// `tau_severe`, and `J_passage`, not the planner's own cost (total −
/// tracking, which stays under `tau_sustained`), takes it there.
#[test]
fn narrow_gap_trace_carries_the_judged_d_cost_signal_above_its_threshold_before_the_trigger() {
    let c = tandem_supervisor::Config::default().d_cost;
    let (s, frames) = run_lockstep("costs-gap", &["--scenario", "narrow-gap"], 1, &[]);
    let trigger = s["triggers"]
        .as_array()
        .and_then(|t| t.iter().find(|t| t["kind"] == "D_cost"))
        .and_then(|t| f(&t["t_s"]))
        .expect("a D_cost trigger");
    let with_cost: Vec<&serde_json::Value> =
        frames.iter().filter(|fr| fr["cost"].is_number()).collect();
    assert!(with_cost.len() > 100);
    assert!(
        with_cost.iter().all(|fr| fr["judged"].is_object()),
        "a frame with a planner cost but no judged signals"
    );
    let last = with_cost
        .iter()
        .rev()
        .find(|fr| f(&fr["t"]).unwrap() < trigger)
        .expect("a frame before the trigger");
    let j = &last["judged"];
    let median = f(&j["d_cost_median"]).expect("a D_cost window median");
    let passage = f(&j["j_passage"]).unwrap();
    let own = f(&last["cost"]).unwrap() - f(&last["cost_terms"][2]).unwrap();
    assert!(median > c.tau_severe, "median {median} at {trigger} s");
    assert!(passage > c.tau_severe, "J_passage {passage}");
    assert!(own < c.tau_sustained, "total - tracking {own}");
    let judged = f(&j["d_cost"]).unwrap();
    assert!((judged - (own + passage)).abs() < 1e-6 * judged.max(1.0));
}

/// `tandem costs --scenarios narrow-gap`: a table row per window for both
/// controllers, the same in its JSON, the judged signals only for ours,
/// and the scenario's plot.
#[test]
fn tandem_costs_prints_rows_for_both_controllers() {
    let _one_at_a_time = heavy();
    let dir = temp_dir("costs");
    let out = dir.join("out");
    let json_out = dir.join("costs.json");
    let o = tandem(&[
        "costs",
        "--scenarios",
        "narrow-gap",
        "--seed",
        "1",
        "--out",
        out.to_str().unwrap(),
        "--json-out",
        json_out.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    for controller in ["smpc", "baseline"] {
        let rows = stdout
            .lines()
            .filter(|l| {
                l.starts_with(&format!(
                    "| narrow-gap | D_cost (ahead, after 15 s) | {controller} |"
                ))
            })
            .count();
        assert_eq!(rows, 3, "{controller}:\n{stdout}");
    }
    let report = json(&json_out);
    let rows = report["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 6);
    for r in rows {
        let ours = r["controller"] == "smpc";
        assert_eq!(r["d_cost"].is_object(), ours, "{r}");
        assert!(f(&r["total"]["max"]).is_some(), "{r}");
    }
    assert_eq!(report["judged"][0]["scenario"], "narrow-gap");
    assert!(f(&report["judged"][0]["fired_s"]).is_some());
    assert!(out.join("costs_narrow-gap.png").is_file());
    let base = json(&out.join("narrow-gap-baseline-seed1").join("trace.json"));
    let frames = base["frames"].as_array().unwrap();
    assert!(frames.iter().all(|fr| fr.get("judged").is_none()));
    let _ = std::fs::remove_dir_all(&dir);
}
