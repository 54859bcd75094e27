//! The runtime proven with test-only relay stages as separate processes:
//! sim-driver → relay(perception) → relay(planner) → sim-driver.

use std::time::{Duration, Instant};
use tandem_pipeline::ipc::RunContext;
use tandem_pipeline::process::alive_nodes;
use tandem_pipeline::*;
use tandem_tests::{heavy, run_id, Proc};

fn relay(run: &str, role: &str, rate: &str) -> Proc {
    Proc::spawn(
        "tandem-test-relay",
        &[
            "--run-id", run, "--rate", rate, "--clock", "realtime", "--role", role, "--vx", "0.5",
        ],
    )
}

fn wait_for_nodes(ctx: &RunContext, names: &[&str]) {
    let t0 = Instant::now();
    loop {
        let alive = alive_nodes(ctx);
        if names.iter().all(|n| alive.iter().any(|(a, _)| a == n)) {
            return;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "nodes {names:?} did not come up"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn every_sample_arrives_in_order_with_monotonic_stamps_at_the_fixed_rate() {
    let _serial = heavy();
    let run = run_id("relay");
    let ctx = RunContext::new(&run).unwrap();
    let _p = relay(&run, "perception", "50");
    let _q = relay(&run, "planner", "50");
    wait_for_nodes(&ctx, &["tandem/perception", "tandem/planner"]);
    let node = ctx.node(StageId::Aux, "test").unwrap();
    let fixes = In::<HumanFix>::new(&node).unwrap();
    let cmds = In::<Command>::new(&node).unwrap();
    let mut sim = sim_driver(&run, "3");
    let mut got_fix: Vec<Header> = Vec::new();
    let mut got_cmd: Vec<Header> = Vec::new();
    let t0 = Instant::now();
    while sim.0.try_wait().unwrap().is_none() {
        while let Some(s) = fixes.receive().unwrap() {
            got_fix.push(s.payload().header);
        }
        while let Some(s) = cmds.receive().unwrap() {
            got_cmd.push(s.payload().header);
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "sim-driver did not finish"
        );
        std::thread::sleep(Duration::from_micros(500));
    }
    assert!(sim.0.wait().unwrap().success());
    // 3 s at 50 Hz: frames 0..=149.
    for (name, got) in [("HumanFix", &got_fix), ("Command", &got_cmd)] {
        assert!(got.len() >= 149, "{name}: only {} samples", got.len());
        for w in got.windows(2) {
            assert_eq!(
                w[1].seq,
                w[0].seq + 1,
                "{name}: gap or reorder after seq {}",
                w[0].seq
            );
            // Scheduled ticks are exactly one period apart.
            assert_eq!(
                w[1].t_origin_ns - w[0].t_origin_ns,
                20_000_000,
                "{name}: tick spacing"
            );
            assert!((w[1].t_sim - w[0].t_sim - 0.02).abs() < 1e-9);
        }
        for h in got.iter() {
            let sim = h.stamp(StageId::SimDriver);
            let per = h.stamp(StageId::Perception);
            assert!(h.t_origin_ns <= sim.out_ns, "{name}: sent before its tick");
            assert!(
                sim.out_ns <= per.in_ns && per.in_ns <= per.out_ns,
                "{name}: perception stamps"
            );
            if name == "Command" {
                let pl = h.stamp(StageId::Planner);
                assert!(
                    per.out_ns <= pl.in_ns && pl.in_ns <= pl.out_ns,
                    "planner stamps"
                );
            }
        }
    }
}

#[test]
fn a_stopped_stage_makes_downstream_miss_deadlines_and_the_robots_brake_then_resume() {
    let _serial = heavy();
    let run = run_id("stall");
    let ctx = RunContext::new(&run).unwrap();
    let p = relay(&run, "perception", "50");
    let _q = relay(&run, "planner", "50");
    wait_for_nodes(&ctx, &["tandem/perception", "tandem/planner"]);
    let node = ctx.node(StageId::Aux, "test").unwrap();
    let frames = In::<SensorFrame>::new(&node).unwrap();
    let health = In::<Health>::new(&node).unwrap();
    let mut sim = sim_driver(&run, "7");
    let seen = stop_and_continue_perception(&p, &mut sim, &frames, &health);
    let (t_stop, t_cont) = (seen.t_stop.unwrap(), seen.t_cont.unwrap());
    let planner_misses = seen.planner_misses;
    assert!(
        planner_misses >= 10,
        "planner relay reported {planner_misses} deadline misses"
    );
    assert_brakes_while_stopped_and_resumes(&seen.speeds, t_stop, t_cont);
}

/// A realtime sim-driver at 50 Hz on the nominal scenario for `duration`
/// seconds.
fn sim_driver(run: &str, duration: &str) -> Proc {
    Proc::spawn(
        "sim-driver",
        &[
            "--run-id",
            run,
            "--rate",
            "50",
            "--clock",
            "realtime",
            "--scenario",
            "nominal",
            "--duration",
            duration,
        ],
    )
}

/// What the test saw while the perception relay was stopped and continued.
struct StopAndContinue {
    /// (t_sim, speed of robot 0)
    speeds: Vec<(f64, f64)>,
    /// The planner relay's largest reported deadline-miss count.
    planner_misses: u64,
    /// Sim times of the frames at which SIGSTOP and SIGCONT were sent.
    t_stop: Option<f64>,
    t_cont: Option<f64>,
}

/// Until the sim ends: records robot 0's speed per frame, stops `p` at
/// the first frame from 2 s and continues it at the first from 4 s, and
/// keeps the planner's deadline misses.
fn stop_and_continue_perception(
    p: &Proc,
    sim: &mut Proc,
    frames: &In<SensorFrame>,
    health: &In<Health>,
) -> StopAndContinue {
    let mut speeds: Vec<(f64, f64)> = Vec::new();
    let mut planner_misses = 0u64;
    let mut t_stop = None;
    let mut t_cont = None;
    let t0 = Instant::now();
    while sim.0.try_wait().unwrap().is_none() {
        while let Some(s) = frames.receive().unwrap() {
            let f = s.payload();
            let v = f.robots[0].velocity;
            speeds.push((f.header.t_sim, (v[0] * v[0] + v[1] * v[1]).sqrt()));
            if f.header.t_sim >= 2.0 && t_stop.is_none() {
                p.signal(libc::SIGSTOP);
                t_stop = Some(f.header.t_sim);
            }
            if f.header.t_sim >= 4.0 && t_cont.is_none() {
                p.signal(libc::SIGCONT);
                t_cont = Some(f.header.t_sim);
            }
        }
        while let Some(h) = health.receive().unwrap() {
            let h = h.payload();
            if h.stage == StageId::Planner as u32 {
                planner_misses = planner_misses.max(h.deadline_misses);
            }
        }
        assert!(t0.elapsed() < Duration::from_secs(40));
        std::thread::sleep(Duration::from_micros(500));
    }
    StopAndContinue {
        speeds,
        planner_misses,
        t_stop,
        t_cont,
    }
}

/// Driving at 0.5 m/s before the stop, standing still from the command
/// timeout and ramp after it until the continue, and at 0.5 m/s again
/// 1.5 s after.
fn assert_brakes_while_stopped_and_resumes(speeds: &[(f64, f64)], t_stop: f64, t_cont: f64) {
    let speed_at = |t: f64| speeds.iter().find(|(ts, _)| *ts >= t).map(|s| s.1).unwrap();
    assert!(
        (speed_at(t_stop - 0.1) - 0.5).abs() < 1e-6,
        "driving before the stop"
    );
    // command_timeout (2 periods) + ramp from 0.5 m/s at 1 m/s² (0.5 s),
    // plus the frames in flight when the signal landed.
    let stopped_by = t_stop + 0.04 + 0.5 + 0.1;
    for &(t, v) in speeds
        .iter()
        .filter(|(t, _)| *t >= stopped_by && *t < t_cont)
    {
        assert!(
            v < 1e-9,
            "robot still moving at {v} m/s at t = {t:.2} (stopped at {t_stop:.2})"
        );
    }
    assert!(
        (speed_at(t_cont + 1.5) - 0.5).abs() < 1e-6,
        "did not resume after SIGCONT"
    );
}
