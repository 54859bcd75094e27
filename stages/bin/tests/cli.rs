//! Every stage binary starts, and refuses a bad configuration with the
//! file named (also makes `cargo test` build the stage binaries that the
//! multi-process tests in `tests/` start).

use std::process::Command;

const STAGES: [&str; 4] = [
    env!("CARGO_BIN_EXE_tandem-perception"),
    env!("CARGO_BIN_EXE_tandem-prediction"),
    env!("CARGO_BIN_EXE_tandem-planner"),
    env!("CARGO_BIN_EXE_tandem-supervisor"),
];

#[test]
fn every_stage_binary_prints_its_help() {
    for bin in STAGES {
        let out = Command::new(bin).arg("--help").output().unwrap();
        assert!(out.status.success(), "{bin}");
        assert!(
            String::from_utf8_lossy(&out.stdout).contains("--run-id"),
            "{bin}"
        );
    }
}

#[test]
fn a_missing_config_file_is_named() {
    for bin in STAGES {
        let out = Command::new(bin)
            .args([
                "--run-id",
                "cli-test",
                "--config",
                "/nonexistent/tandem.toml",
            ])
            .output()
            .unwrap();
        assert!(!out.status.success(), "{bin}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("/nonexistent/tandem.toml"), "{bin}: {err}");
    }
}
