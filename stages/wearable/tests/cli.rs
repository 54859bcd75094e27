//! `tandem-hmi` starts, and refuses a web wearable without a map (also
//! makes `cargo test` build it for the multi-process tests in `tests/`).

use std::process::Command;

const HMI: &str = env!("CARGO_BIN_EXE_tandem-hmi");

#[test]
fn the_wearable_prints_its_help() {
    let out = Command::new(HMI).arg("--help").output().unwrap();
    assert!(out.status.success());
    let help = String::from_utf8_lossy(&out.stdout);
    assert!(
        help.contains("--run-id") && help.contains("--web"),
        "{help}"
    );
}

#[test]
fn a_web_wearable_without_a_map_says_how_to_give_one() {
    let out = Command::new(HMI)
        .args(["--run-id", "hmi-cli-test-no-such-run", "--web", "0"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--map"), "{err}");
}
