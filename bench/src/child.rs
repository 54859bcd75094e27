//! Child processes the benches start from their own binary: IPC peers
//! (`ipc.rs`) and load spinners (`load.rs`). `tandem-bench child ...` is
//! hidden from `--help`; a person never types it.
//!
//! Under `cargo test` the running executable is the test harness, which has
//! no such subcommand, so [`SelfCommand::for_tests`] starts the harness on
//! the single entry function `child::tests::child_process_entry` and passes
//! the child's arguments in [`CHILD_ENV`] instead.

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::Command;

/// Environment variable carrying a test child's arguments, separated by
/// [`ARG_SEPARATOR`].
pub const CHILD_ENV: &str = "TANDEM_BENCH_CHILD_ARGS";
const ARG_SEPARATOR: char = '\u{1f}';

#[derive(Parser, Debug)]
#[command(name = "tandem-bench child")]
pub struct ChildArgs {
    #[command(subcommand)]
    pub what: ChildCmd,
}

#[derive(Subcommand, Debug)]
pub enum ChildCmd {
    /// One receiving (and maybe forwarding) process of the IPC bench.
    IpcPeer(crate::ipc::PeerArgs),
    /// One background-load process.
    LoadSpin(crate::load::SpinArgs),
}

pub fn run(a: ChildArgs) -> anyhow::Result<()> {
    // A child must never outlive the bench that started it (a crashed or
    // interrupted bench would otherwise leave spinners on the cores).
    // SAFETY: prctl with an integer argument; no memory is passed.
    unsafe { libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) };
    match a.what {
        ChildCmd::IpcPeer(p) => crate::ipc::run_peer(&p),
        ChildCmd::LoadSpin(s) => crate::load::spin(&s),
    }
}

/// How to start this binary as a child.
#[derive(Clone, Debug)]
pub struct SelfCommand {
    exe: PathBuf,
    /// `Some(test name)` when the executable is a test harness.
    test_entry: Option<&'static str>,
}

impl SelfCommand {
    /// The running `tandem-bench` binary.
    pub fn current() -> anyhow::Result<Self> {
        Ok(Self {
            exe: std::env::current_exe()?,
            test_entry: None,
        })
    }

    /// The running test harness, entering through `child_process_entry`.
    #[cfg(test)]
    pub fn for_tests() -> Self {
        Self {
            exe: std::env::current_exe().expect("test harness path"),
            test_entry: Some("child::tests::child_process_entry"),
        }
    }

    /// A command running `tandem-bench child <args...>`.
    pub fn command(&self, args: &[String]) -> Command {
        let mut c = Command::new(&self.exe);
        match self.test_entry {
            None => {
                c.arg("child").args(args);
            }
            Some(entry) => {
                let joined: Vec<&str> = args.iter().map(String::as_str).collect();
                c.args([entry, "--exact", "--test-threads=1", "--nocapture"])
                    .env(CHILD_ENV, joined.join(&ARG_SEPARATOR.to_string()));
            }
        }
        c
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Not a check of its own: the entry point of the child processes the
    /// ipc, load and e2e tests start from this harness. Without
    /// `CHILD_ENV` (a normal `cargo test`) it has nothing to do.
    #[test]
    fn child_process_entry() {
        let Ok(joined) = std::env::var(CHILD_ENV) else {
            return;
        };
        let args = std::iter::once("child").chain(joined.split(ARG_SEPARATOR));
        let a = ChildArgs::try_parse_from(args).unwrap_or_else(|e| panic!("child args: {e}"));
        if let Err(e) = run(a) {
            panic!("child failed: {e:#}");
        }
    }

    #[test]
    fn child_arguments_round_trip_through_the_environment() {
        let cmd =
            SelfCommand::for_tests().command(&["load-spin".into(), "--duty".into(), "0.25".into()]);
        let env: Vec<_> = cmd
            .get_envs()
            .filter(|(k, _)| *k == CHILD_ENV)
            .filter_map(|(_, v)| v.map(|v| v.to_string_lossy().to_string()))
            .collect();
        assert_eq!(env.len(), 1);
        let args = std::iter::once("child").chain(env[0].split(ARG_SEPARATOR));
        let a = ChildArgs::try_parse_from(args).unwrap();
        match a.what {
            ChildCmd::LoadSpin(s) => assert_eq!(s.duty, 0.25),
            other => panic!("parsed {other:?}"),
        }
    }
}
