//! The `tandem-recorder` binary as the launcher starts it: it names its
//! version, and a run folder it cannot write is a clear error (exit 1),
//! not a panic. (An integration test also makes `cargo test` build the
//! binary, which the launcher and the bench start beside `tandem`.)

use std::process::Command;

fn recorder() -> Command {
    Command::new(env!("CARGO_BIN_EXE_tandem-recorder"))
}

#[test]
fn it_names_its_version() {
    let out = recorder().arg("--version").output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains(env!("CARGO_PKG_VERSION")), "{text}");
}

#[test]
fn an_unwritable_run_folder_is_a_clear_error() {
    let out = recorder()
        .args([
            "--run-id",
            &format!("rec-cli-{}", std::process::id()),
            "--out",
            "/nonexistent/tandem-run",
            "--clock",
            "lockstep",
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "{err}");
    assert!(
        err.contains("creating /nonexistent/tandem-run/recording.mcap"),
        "{err}"
    );
}
