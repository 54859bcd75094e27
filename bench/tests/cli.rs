//! `tandem-bench --version` (the other binaries' are checked in
//! `tests/tests/exit_codes.rs`; this one is only built with its own
//! package's tests on a clean tree).

use std::process::Command;

#[test]
fn tandem_bench_has_version() {
    let out = Command::new(env!("CARGO_BIN_EXE_tandem-bench"))
        .arg("--version")
        .output()
        .expect("running tandem-bench");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "--version: {out:?}");
    assert!(text.contains(env!("CARGO_PKG_VERSION")), "printed {text}");
}
