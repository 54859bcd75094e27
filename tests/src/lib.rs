//! Helpers for tandem's multi-process tests: unique run ids, binaries,
//! child processes that are killed when a test fails.

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};

/// A run id unique to this test process and call.
pub fn run_id(tag: &str) -> String {
    use std::sync::atomic::{AtomicU32, Ordering};
    static N: AtomicU32 = AtomicU32::new(0);
    let n = N.fetch_add(1, Ordering::Relaxed);
    format!("t{}-{tag}-{n}", std::process::id() % 100_000)
}

/// Path of a workspace binary (built by `cargo test --workspace`).
pub fn bin(name: &str) -> PathBuf {
    tandem_pipeline::process::find_binary(name)
        .unwrap_or_else(|e| panic!("{e}; build with `cargo build --release --workspace`"))
}

/// A `tandem run` (or `eval`) that ran to its end, whatever the task's
/// outcome: exit code 0 (completed), not completed (a `--duration` shorter
/// than the task, say) or collision; not bad input, an internal error or
/// an interruption.
pub fn ran_to_end(st: &std::process::ExitStatus) -> bool {
    use tandem_launcher::exit::ExitCode;
    [
        ExitCode::Success,
        ExitCode::NotCompleted,
        ExitCode::Collision,
    ]
    .iter()
    .any(|c| st.code() == Some(c.code()))
}

/// The exit code of a command stopped by SIGINT or SIGTERM.
pub fn interrupted(st: &std::process::ExitStatus) -> bool {
    st.code() == Some(tandem_launcher::exit::ExitCode::Interrupted.code())
}

/// Runs the `tandem` command to its end.
pub fn tandem(args: &[&str]) -> std::process::Output {
    Command::new(bin("tandem"))
        .args(args)
        .output()
        .expect("running tandem")
}

/// A JSON file a run wrote (`summary.json`, `trace.json`, ...).
pub fn json(path: &std::path::Path) -> serde_json::Value {
    serde_json::from_slice(
        &std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())),
    )
    .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// A child process killed on drop.
pub struct Proc(pub Child);

impl Proc {
    pub fn spawn(name: &str, args: &[&str]) -> Proc {
        let child = Command::new(bin(name))
            .args(args)
            .stdin(Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("starting {name}: {e}"));
        Proc(child)
    }

    pub fn pid(&self) -> i32 {
        self.0.id() as i32
    }

    pub fn signal(&self, sig: i32) {
        unsafe { libc::kill(self.pid(), sig) };
    }

    /// Waits for the exit, at most `secs`.
    pub fn wait_secs(&mut self, secs: f64) -> Option<std::process::ExitStatus> {
        let t0 = std::time::Instant::now();
        while t0.elapsed().as_secs_f64() < secs {
            if let Ok(Some(s)) = self.0.try_wait() {
                return Some(s);
            }
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        None
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// A fresh temporary directory for one test.
pub fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tandem-test-{}", run_id(tag)));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

/// Whole-pipeline tests take this lock, so the tests of one binary do not
/// run several pipelines at once on the machine's two cores (their
/// deadlines would then measure each other, not the code).
pub fn heavy() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

/// Runs `tandem run` on `scenario` (e.g. `["--scenario", "nominal"]` or
/// `["--scenario-file", path]`) in lockstep with `seed` and the `extra`
/// arguments, one pipeline at a time (`heavy`), into a fresh folder that
/// is removed afterwards; returns its summary and its trace frames.
pub fn run_lockstep(
    tag: &str,
    scenario: &[&str],
    seed: u64,
    extra: &[&str],
) -> (serde_json::Value, Vec<serde_json::Value>) {
    let _one_at_a_time = heavy();
    let dir = temp_dir(tag);
    let out_dir = dir.join("run");
    let (seed, id) = (seed.to_string(), run_id("lk"));
    let mut args = vec!["run"];
    args.extend_from_slice(scenario);
    args.extend_from_slice(&[
        "--clock",
        "lockstep",
        "--seed",
        &seed,
        "--quiet",
        "--no-plots",
    ]);
    args.extend_from_slice(&["--out", out_dir.to_str().expect("utf-8 temp dir")]);
    args.extend_from_slice(extra);
    args.extend_from_slice(&["--run-id", &id]);
    let out = tandem(&args);
    assert!(
        ran_to_end(&out.status),
        "tandem {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary = json(&out_dir.join("summary.json"));
    let trace = json(&out_dir.join("trace.json"));
    let frames = trace["frames"].as_array().expect("trace frames").clone();
    let _ = std::fs::remove_dir_all(&dir);
    (summary, frames)
}

/// The trace fields a "no behaviour change" comparison looks at: what the
/// team was told to do, what perception estimated, where everyone was,
/// the supervisor's state and the planner's outcome.
pub const TRACE_FIELDS: [&str; 6] = [
    "command",
    "estimate",
    "human",
    "robots",
    "state",
    "planner_flags",
];

/// The summary fields compared alongside: the triggers and the choices.
pub const SUMMARY_FIELDS: [&str; 2] = ["triggers", "choices"];

/// Compares two runs (their `trace.json` and `summary.json`): `None` when
/// they agree exactly on `TRACE_FIELDS` in every frame and on
/// `SUMMARY_FIELDS`, else where they first differ. Numbers compare as
/// written (shortest round-trip form), so equal means bit-identical.
pub fn compare_runs(
    trace_a: &serde_json::Value,
    summary_a: &serde_json::Value,
    trace_b: &serde_json::Value,
    summary_b: &serde_json::Value,
) -> Option<String> {
    for f in SUMMARY_FIELDS {
        if summary_a[f] != summary_b[f] {
            return Some(format!("{f}: {} vs {}", summary_a[f], summary_b[f]));
        }
    }
    let empty = Vec::new();
    let fa = trace_a["frames"].as_array().unwrap_or(&empty);
    let fb = trace_b["frames"].as_array().unwrap_or(&empty);
    for (k, (a, b)) in fa.iter().zip(fb).enumerate() {
        for f in TRACE_FIELDS {
            if a[f] != b[f] {
                return Some(format!(
                    "frame {k} (t = {}): {f}: {} vs {}",
                    a["t"], a[f], b[f]
                ));
            }
        }
    }
    (fa.len() != fb.len()).then(|| format!("{} frames vs {}", fa.len(), fb.len()))
}

/// The kinds of a summary's triggers, in order (`["D_cost", "D_prog", ...]`).
pub fn trigger_kinds(summary: &serde_json::Value) -> Vec<String> {
    summary["triggers"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["kind"].as_str().unwrap().to_string())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn trace(cmd: f64, frames: usize) -> serde_json::Value {
        let f: Vec<_> = (0..frames)
            .map(|k| {
                json!({"t": k as f64 * 0.02, "command": [[cmd, 0.0]], "estimate": [1.0, 2.0],
                       "human": [1.0, 2.0], "robots": [[0.0, 0.0]], "state": 0, "planner_flags": 0,
                       "solve_us": k})
            })
            .collect();
        json!({ "frames": f })
    }

    #[test]
    fn identical_runs_compare_equal_and_any_difference_is_named() {
        let s = json!({"triggers": [{"kind": "D_cost", "t_s": 3.0}], "choices": []});
        assert_eq!(compare_runs(&trace(0.5, 3), &s, &trace(0.5, 3), &s), None);
        // One bit in one command.
        let mut b = trace(0.5, 3);
        b["frames"][2]["command"][0][0] = json!(f64::from_bits(0.5f64.to_bits() + 1));
        let d = compare_runs(&trace(0.5, 3), &s, &b, &s).unwrap();
        assert!(d.starts_with("frame 2 (t = 0.04): command"), "{d}");
        // Timing fields are not behaviour.
        let mut c = trace(0.5, 3);
        c["frames"][1]["solve_us"] = json!(999);
        assert_eq!(compare_runs(&trace(0.5, 3), &s, &c, &s), None);
        // A trigger at another time; a shorter run.
        let s2 = json!({"triggers": [{"kind": "D_cost", "t_s": 3.02}], "choices": []});
        assert!(compare_runs(&trace(0.5, 3), &s, &trace(0.5, 3), &s2)
            .unwrap()
            .starts_with("triggers"));
        assert_eq!(
            compare_runs(&trace(0.5, 3), &s, &trace(0.5, 2), &s).as_deref(),
            Some("3 frames vs 2")
        );
    }
}
