//! The exit codes of `tandem` (and `tandem-bench`), so a script or CI can
//! gate on a run without reading its output. The table is in the README
//! ("Exit codes"); this enum is the one place the numbers live.

use crate::launch::Summary;

/// What a command's exit code says, worst first when several apply:
/// a collision outranks an interruption, which outranks a task not
/// completed (an interrupted run usually did not complete, and that is
/// not news).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExitCode {
    /// The task completed without a collision (`eval`: every run of ours
    /// did; other commands: they did what was asked).
    Success,
    /// Anything that is neither the input's fault nor the run's outcome:
    /// a process that would not start, an I/O error, a bug.
    Internal,
    /// A bad command line, configuration, scenario or input file (clap's
    /// own usage errors exit with the same code).
    BadInput,
    /// The run ended (its duration ran out, or the team got stuck) without
    /// completing the task, and without a collision.
    NotCompleted,
    /// The team touched an obstacle, the person or itself at least once.
    Collision,
    /// SIGINT (Ctrl-C) or SIGTERM stopped the run; its partial results are
    /// written.
    Interrupted,
    /// `tandem replay`: the replayed outputs differ from the recording
    /// (`replay.json` says where).
    Differs,
}

impl ExitCode {
    /// The process exit status.
    pub fn code(self) -> i32 {
        match self {
            ExitCode::Success => 0,
            ExitCode::Internal => 1,
            ExitCode::BadInput => 2,
            ExitCode::NotCompleted => 3,
            ExitCode::Collision => 4,
            ExitCode::Differs => 5,
            // 128 + SIGINT, what a shell reports for a job stopped by Ctrl-C.
            ExitCode::Interrupted => 130,
        }
    }

    /// How bad it is, for picking the worst of several runs.
    fn severity(self) -> u8 {
        match self {
            ExitCode::Success => 0,
            ExitCode::NotCompleted => 1,
            ExitCode::Interrupted => 2,
            ExitCode::Collision => 3,
            ExitCode::Differs => 4,
            ExitCode::BadInput => 5,
            ExitCode::Internal => 6,
        }
    }

    /// The worse of two codes.
    pub fn worst(self, other: ExitCode) -> ExitCode {
        if other.severity() > self.severity() {
            other
        } else {
            self
        }
    }

    /// The outcome of one run: collision, else interrupted, else not
    /// completed, else success.
    pub fn of_run(collisions: u64, interrupted: bool, task_completed: bool) -> ExitCode {
        if collisions > 0 {
            ExitCode::Collision
        } else if interrupted {
            ExitCode::Interrupted
        } else if !task_completed {
            ExitCode::NotCompleted
        } else {
            ExitCode::Success
        }
    }

    /// The outcome of a `tandem run`.
    pub fn of_summary(s: &Summary) -> ExitCode {
        Self::of_run(s.world.collisions, s.interrupted, s.world.task_completed)
    }

    /// The code of a command that failed with `e`: [`ExitCode::BadInput`]
    /// when a [`BadInput`] is anywhere in its chain,
    /// [`ExitCode::Interrupted`] for an [`Interrupted`], else
    /// [`ExitCode::Internal`].
    pub fn of_error(e: &anyhow::Error) -> ExitCode {
        if e.chain().any(|c| c.is::<Interrupted>()) {
            ExitCode::Interrupted
        } else if e.chain().any(|c| c.is::<BadInput>()) {
            ExitCode::BadInput
        } else {
            ExitCode::Internal
        }
    }
}

/// Marks an error as the user's input's fault (exit code 2): wrap a
/// config, scenario or argument error with `.map_err(bad_input)` or
/// `.context(BadInput::new(..))`.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct BadInput(pub String);

/// An error is bad input: its message is kept, its kind marked.
pub fn bad_input<E: std::fmt::Display>(e: E) -> anyhow::Error {
    anyhow::Error::new(BadInput(format!("{e:#}")))
}

/// A command that stopped because SIGINT or SIGTERM arrived (between the
/// runs of an `eval` or `soak`, say).
#[derive(Debug, thiserror::Error)]
#[error("interrupted")]
pub struct Interrupted;

#[cfg(test)]
mod tests {
    use super::*;
    use anyhow::Context;

    #[test]
    fn a_run_is_judged_collision_first_then_interrupted_then_completion() {
        assert_eq!(ExitCode::of_run(0, false, true), ExitCode::Success);
        assert_eq!(ExitCode::of_run(0, false, false), ExitCode::NotCompleted);
        assert_eq!(ExitCode::of_run(0, true, false), ExitCode::Interrupted);
        assert_eq!(ExitCode::of_run(2, true, false), ExitCode::Collision);
        assert_eq!(ExitCode::of_run(1, false, true), ExitCode::Collision);
    }

    #[test]
    fn codes_are_distinct_and_worst_picks_the_worse() {
        let all = [
            ExitCode::Success,
            ExitCode::Internal,
            ExitCode::BadInput,
            ExitCode::NotCompleted,
            ExitCode::Collision,
            ExitCode::Interrupted,
            ExitCode::Differs,
        ];
        let mut codes: Vec<i32> = all.iter().map(|c| c.code()).collect();
        codes.sort();
        codes.dedup();
        assert_eq!(codes.len(), all.len());
        assert_eq!(
            ExitCode::NotCompleted.worst(ExitCode::Collision),
            ExitCode::Collision
        );
        assert_eq!(
            ExitCode::Collision.worst(ExitCode::Success),
            ExitCode::Collision
        );
    }

    #[test]
    fn errors_are_classified_through_their_context() {
        let e = Err::<(), _>(bad_input("bad.toml: line 5: unknown key"))
            .context("loading the run")
            .unwrap_err();
        assert_eq!(ExitCode::of_error(&e), ExitCode::BadInput);
        assert!(format!("{e:#}").contains("line 5"));
        let e = anyhow::anyhow!("spawn failed");
        assert_eq!(ExitCode::of_error(&e), ExitCode::Internal);
        let e = anyhow::Error::new(Interrupted).context("eval");
        assert_eq!(ExitCode::of_error(&e), ExitCode::Interrupted);
    }
}
