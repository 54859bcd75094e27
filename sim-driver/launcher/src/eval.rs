//! `tandem eval` (every scenario, ours against the baseline, over seeds)
//! and `tandem soak` (randomised scenarios back to back): runs the whole
//! pipeline through the launcher and scores the supervisor's triggers
//! against what each scenario's scripted difficulty should raise.

use crate::launch::{self, RunOptions, Summary};
use anyhow::Result;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::PathBuf;
use tandem_pipeline::ClockMode;
use tandem_sim::scenario::{Event, Expectation, Scenario};
use tandem_stages::TandemConfig;

/// Triggers of one run matched against the scenario's expectations.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct Score {
    /// Per expectation: the trigger kind and its delay after the event
    /// (`None` = missed).
    pub detections: Vec<(String, Option<f64>)>,
    /// Further triggers of a detected expectation's kind inside its window
    /// (a new episode for the same scripted difficulty, after the first
    /// resolution did not clear it): counted apart, not as false alarms.
    #[serde(default)]
    pub repeats: Vec<(String, f64)>,
    /// Triggers that match no expectation (in `nominal`: every trigger).
    pub false_alarms: Vec<(String, f64)>,
}

impl Score {
    pub fn of(expect: &[Expectation], summary: &Summary) -> Score {
        let mut used = vec![false; summary.world.triggers.len()];
        let mut detections = Vec::new();
        for e in expect {
            let hit = summary.world.triggers.iter().enumerate().find(|(i, t)| {
                !used[*i]
                    && t.kind == e.trigger
                    && t.t_s >= e.after_s
                    && t.t_s <= e.after_s + e.within_s
            });
            match hit {
                Some((i, t)) => {
                    used[i] = true;
                    detections.push((e.trigger.clone(), Some(t.t_s - e.after_s)));
                }
                None => detections.push((e.trigger.clone(), None)),
            }
        }
        let repeat_of_detected = |kind: &str, t: f64| {
            expect.iter().zip(&detections).any(|(e, (_, d))| {
                d.is_some_and(|d| {
                    e.trigger == kind && t > e.after_s + d && t <= e.after_s + e.within_s
                })
            })
        };
        let (mut repeats, mut false_alarms) = (Vec::new(), Vec::new());
        for (t, _) in summary
            .world
            .triggers
            .iter()
            .zip(&used)
            .filter(|(_, u)| !**u)
        {
            if repeat_of_detected(&t.kind, t.t_s) {
                repeats.push((t.kind.clone(), t.t_s));
            } else {
                false_alarms.push((t.kind.clone(), t.t_s));
            }
        }
        Score {
            detections,
            repeats,
            false_alarms,
        }
    }
}

/// One run of an evaluation.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct EvalRun {
    pub scenario: String,
    pub controller: String,
    pub seed: u64,
    pub task_completed: bool,
    pub completion_time_s: Option<f64>,
    pub score: Score,
    pub time_stuck_s: f64,
    pub final_separation_m: f64,
    pub collisions: u64,
    pub min_human_distance_m: f64,
    pub sim_time_s: f64,
    pub wall_time_s: f64,
    pub out: PathBuf,
}

pub struct EvalOptions {
    pub scenarios: Vec<Scenario>,
    pub seeds: Vec<u64>,
    pub controllers: Vec<bool>,
    pub config: TandemConfig,
    pub out: PathBuf,
}

/// One lockstep run of `scenario`: its scored row and its whole summary.
pub(crate) fn run_one(
    scenario: &Scenario,
    baseline: bool,
    seed: u64,
    config: &TandemConfig,
    out: PathBuf,
) -> Result<(EvalRun, Summary)> {
    let opts = RunOptions {
        scenario: scenario.clone(),
        baseline,
        clock: ClockMode::Lockstep,
        seed,
        duration: None,
        config: config.clone(),
        out: out.clone(),
        run_id: tandem_pipeline::registry::new_run_id(),
        progress: false,
        plots: false,
        // Many runs back to back: no MCAP per run.
        record: false,
        live: None,
        binaries: BTreeMap::new(),
        split: None,
    };
    let s = launch::run(opts)?;
    // Ctrl-C stops the whole evaluation, not just this run.
    if s.interrupted {
        return Err(crate::exit::Interrupted.into());
    }
    // The baseline has no supervisor: nothing to score.
    let score = if baseline {
        Score::default()
    } else {
        Score::of(&scenario.expect, &s)
    };
    let run = EvalRun {
        scenario: scenario.name.clone(),
        controller: s.controller.clone(),
        seed,
        task_completed: s.world.task_completed,
        completion_time_s: s.world.completion_time_s,
        score,
        time_stuck_s: s.world.time_stuck_s,
        final_separation_m: s.world.final_separation_m,
        collisions: s.world.collisions,
        min_human_distance_m: s.world.min_human_distance_m,
        sim_time_s: s.world.sim_time_s,
        wall_time_s: s.wall_time_s,
        out,
    };
    Ok((run, s))
}

/// The folder of one evaluation run: `OUT/<scenario>-<smpc|baseline>-seed<k>`.
pub(crate) fn run_dir(out: &std::path::Path, scenario: &str, baseline: bool, seed: u64) -> PathBuf {
    out.join(format!(
        "{scenario}-{}-seed{seed}",
        if baseline { "baseline" } else { "smpc" }
    ))
}

/// Runs every scenario × controller × seed in lockstep.
pub fn eval(o: &EvalOptions, mut progress: impl FnMut(&EvalRun)) -> Result<Vec<EvalRun>> {
    let mut runs = Vec::new();
    for sc in &o.scenarios {
        for &baseline in &o.controllers {
            for &seed in &o.seeds {
                let dir = run_dir(&o.out, &sc.name, baseline, seed);
                let (r, _) = run_one(sc, baseline, seed, &o.config, dir)?;
                progress(&r);
                runs.push(r);
            }
        }
    }
    Ok(runs)
}

fn mean(v: impl Iterator<Item = f64>) -> Option<f64> {
    let v: Vec<f64> = v.collect();
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// The evaluation table: one row per scenario and controller.
pub fn markdown(runs: &[EvalRun]) -> String {
    let mut out = String::from(
        "| scenario | controller | completed | time to completion s | triggers fired (delay after the event) | repeats | false alarms | time stuck s | final separation m | collisions | min person distance m |\n|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    let mut keys: Vec<(String, String)> = runs
        .iter()
        .map(|r| (r.scenario.clone(), r.controller.clone()))
        .collect();
    keys.dedup();
    for (sc, ctl) in keys {
        let rs: Vec<&EvalRun> = runs
            .iter()
            .filter(|r| r.scenario == sc && r.controller == ctl)
            .collect();
        let k = rs.len();
        let done = rs.iter().filter(|r| r.task_completed).count();
        let t_done = mean(rs.iter().filter_map(|r| r.completion_time_s));
        let mut det: BTreeMap<String, (usize, Vec<f64>)> = BTreeMap::new();
        for r in &rs {
            for (kind, d) in &r.score.detections {
                let e = det.entry(kind.clone()).or_default();
                if let Some(d) = d {
                    e.0 += 1;
                    e.1.push(*d);
                }
            }
        }
        let triggers = if ctl == "baseline" {
            "n/a (no supervisor)".to_string()
        } else if det.is_empty() {
            "none expected".to_string()
        } else {
            det.iter()
                .map(|(kind, (n, ds))| match mean(ds.iter().copied()) {
                    Some(m) => format!("{kind} {n}/{k} (+{m:.1} s)"),
                    None => format!("{kind} 0/{k}"),
                })
                .collect::<Vec<_>>()
                .join(", ")
        };
        let fa: usize = rs.iter().map(|r| r.score.false_alarms.len()).sum();
        let rep: usize = rs.iter().map(|r| r.score.repeats.len()).sum();
        let (rep, fa) = if ctl == "baseline" {
            ("-".to_string(), "-".to_string())
        } else {
            (rep.to_string(), fa.to_string())
        };
        out.push_str(&format!(
            "| {sc} | {ctl} | {done}/{k} | {} | {triggers} | {rep} | {fa} | {:.1} | {:.2} | {} | {:.2} |\n",
            t_done
                .map(|t| format!("{t:.1}"))
                .unwrap_or_else(|| "-".into()),
            mean(rs.iter().map(|r| r.time_stuck_s)).unwrap_or(0.0),
            mean(rs.iter().map(|r| r.final_separation_m)).unwrap_or(0.0),
            rs.iter().map(|r| r.collisions).sum::<u64>(),
            rs.iter()
                .map(|r| r.min_human_distance_m)
                .fold(f64::INFINITY, f64::min),
        ));
    }
    out
}

/// A randomised, seeded variant of a scenario for soak tests: sensor
/// noise, walking speed and the times of scripted events change; the
/// expectations move with their events. Every scripted time (appearing
/// boxes, speed changes, moving obstacles setting off) moves by the same
/// shift, so the story keeps its order: a person who speeds up to pass a
/// moving obstacle still meets it.
pub fn randomise(base: &Scenario, seed: u64) -> Scenario {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut s = base.clone();
    s.uwb.sigma_m = rng.random_range(0.03..0.10);
    let scale = rng.random_range(0.85..1.05);
    s.person.speed_mps = (s.person.speed_mps * scale).min(0.75);
    let shift = rng.random_range(-3.0..3.0);
    for e in &mut s.events {
        match e {
            Event::Appear { at_s, .. } | Event::AppearBetween { at_s, .. } => {
                *at_s = (*at_s + shift).max(5.0)
            }
        }
    }
    for c in &mut s.person.speed_profile {
        c.from_s = (c.from_s + shift).max(5.0);
    }
    for m in s.moving.iter_mut().filter(|m| m.from_s > 0.0) {
        m.from_s = (m.from_s + shift).max(0.0);
    }
    for x in &mut s.expect {
        x.after_s = (x.after_s + shift).max(5.0);
    }
    s.name = base.name.clone();
    s
}

/// Totals of a soak test per trigger kind.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct SoakTotals {
    pub runs: u64,
    pub completed: u64,
    pub collisions: u64,
    pub sim_time_s: f64,
    pub wall_time_s: f64,
    /// kind -> (true positives, false positives, misses, repeats)
    pub triggers: BTreeMap<String, (u64, u64, u64, u64)>,
}

impl SoakTotals {
    pub fn add(&mut self, r: &EvalRun) {
        self.runs += 1;
        self.completed += r.task_completed as u64;
        self.collisions += r.collisions;
        self.sim_time_s += r.sim_time_s;
        self.wall_time_s += r.wall_time_s;
        for k in ["D_cost", "D_prog", "D_gap"] {
            self.triggers.entry(k.to_string()).or_default();
        }
        for (kind, d) in &r.score.detections {
            let e = self.triggers.entry(kind.clone()).or_default();
            if d.is_some() {
                e.0 += 1;
            } else {
                e.2 += 1;
            }
        }
        for (kind, _) in &r.score.false_alarms {
            self.triggers.entry(kind.clone()).or_default().1 += 1;
        }
        for (kind, _) in &r.score.repeats {
            self.triggers.entry(kind.clone()).or_default().3 += 1;
        }
    }

    pub fn markdown(&self) -> String {
        let mut s = format!(
            "| runs | completed | collisions | sim time s | wall time s | sim s per wall s |\n|---|---|---|---|---|---|\n| {} | {} | {} | {:.0} | {:.0} | {:.1} |\n\n| trigger | true positives | false positives | misses | repeats |\n|---|---|---|---|---|\n",
            self.runs,
            self.completed,
            self.collisions,
            self.sim_time_s,
            self.wall_time_s,
            self.sim_time_s / self.wall_time_s.max(1e-9)
        );
        for (k, (tp, fp, miss, rep)) in &self.triggers {
            s.push_str(&format!("| {k} | {tp} | {fp} | {miss} | {rep} |\n"));
        }
        s
    }
}

/// One soak run of `base` randomised with `seed`.
pub fn soak_run(
    base: &Scenario,
    seed: u64,
    config: &TandemConfig,
    out: PathBuf,
) -> Result<EvalRun> {
    let s = randomise(base, seed);
    Ok(run_one(&s, false, seed, config, out)?.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tandem_sim::metrics::{TriggerRecord, WorldSummary};

    fn summary(triggers: &[(&str, f64)]) -> Summary {
        Summary {
            controller: "smpc".into(),
            clock: "lockstep".into(),
            rate_hz: 50.0,
            run_id: "x".into(),
            world: WorldSummary {
                triggers: triggers
                    .iter()
                    .map(|(k, t)| TriggerRecord {
                        kind: k.to_string(),
                        t_s: *t,
                    })
                    .collect(),
                ..WorldSummary::default()
            },
            deadline_misses: BTreeMap::new(),
            latency_us: BTreeMap::new(),
            restarts: BTreeMap::new(),
            events: Vec::new(),
            wall_time_s: 1.0,
            realtime_factor: 1.0,
            interrupted: false,
            recording: None,
            lockstep_cpu: None,
            bridge: None,
        }
    }

    #[test]
    fn triggers_are_matched_to_expectations_once() {
        let expect = vec![Expectation {
            trigger: "D_prog".into(),
            after_s: 14.0,
            within_s: 30.0,
        }];
        let s = Score::of(
            &expect,
            &summary(&[("D_cost", 3.0), ("D_prog", 17.5), ("D_prog", 30.0)]),
        );
        assert_eq!(s.detections, vec![("D_prog".to_string(), Some(3.5))]);
        // A second D_prog inside the window is a repeat; D_cost outside any
        // expectation, and a D_prog after the window, are false alarms.
        assert_eq!(s.repeats, vec![("D_prog".to_string(), 30.0)]);
        assert_eq!(s.false_alarms, vec![("D_cost".to_string(), 3.0)]);
        let s = Score::of(&expect, &summary(&[("D_prog", 17.5), ("D_prog", 44.5)]));
        assert!(s.repeats.is_empty());
        assert_eq!(s.false_alarms, vec![("D_prog".to_string(), 44.5)]);
        let s = Score::of(&expect, &summary(&[("D_prog", 10.0)]));
        assert_eq!(s.detections, vec![("D_prog".to_string(), None)]);
        assert_eq!(s.false_alarms.len(), 1);
    }

    #[test]
    fn randomised_scenarios_are_seeded_and_valid() {
        for name in Scenario::built_in_names() {
            let base = Scenario::built_in(name).unwrap();
            let a = randomise(&base, 5);
            assert_eq!(a, randomise(&base, 5));
            a.validate().unwrap();
        }
    }

    #[test]
    fn a_variant_shifts_every_scripted_time_together() {
        let base = Scenario::built_in("fast-human").unwrap();
        for seed in 1..20 {
            let a = randomise(&base, seed);
            let speed_up = |s: &Scenario| s.person.speed_profile[0].from_s;
            let sets_off = |s: &Scenario| s.moving[0].from_s;
            let shift = speed_up(&a) - speed_up(&base);
            assert!((sets_off(&a) - sets_off(&base) - shift).abs() < 1e-9);
            assert!((a.expect[0].after_s - base.expect[0].after_s - shift).abs() < 1e-9);
        }
    }
}
