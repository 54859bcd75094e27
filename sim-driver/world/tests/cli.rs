//! The `sim-driver` command line (also makes `cargo test` build the
//! binary, which the multi-process tests in `tests/` start).

use std::process::Command;

#[test]
fn sim_driver_refuses_an_unknown_scenario_with_the_known_ones() {
    let out = Command::new(env!("CARGO_BIN_EXE_sim-driver"))
        .args(["--scenario", "nope", "--run-id", "cli-test"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("narrow-gap"));
}
