//! The `tandem` command line (also makes `cargo test` build the binary,
//! which the multi-process tests in `tests/` start).

use std::process::Command;

#[test]
fn tandem_lists_the_built_in_scenarios() {
    let out = Command::new(env!("CARGO_BIN_EXE_tandem"))
        .arg("scenarios")
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    for name in [
        "nominal",
        "narrow-gap",
        "dropped-obstacle",
        "fast-human",
        "integrated",
        "perception",
    ] {
        assert!(text.contains(name), "{name} missing from:\n{text}");
    }
}

#[test]
fn tandem_prints_a_default_config_that_checks_out() {
    let out = Command::new(env!("CARGO_BIN_EXE_tandem"))
        .args(["config", "print-default"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let path = std::env::temp_dir().join(format!("tandem-cli-config-{}.toml", std::process::id()));
    std::fs::write(&path, &out.stdout).unwrap();
    let check = Command::new(env!("CARGO_BIN_EXE_tandem"))
        .args(["config", "check"])
        .arg(&path)
        .output()
        .unwrap();
    assert!(
        check.status.success(),
        "{}",
        String::from_utf8_lossy(&check.stderr)
    );
    std::fs::remove_file(&path).unwrap();
}
