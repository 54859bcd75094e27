//! Perception of two to four robots on a bar and three or four at a table
//! under NLOS and a σ larger than the stage is told: the bench's three walks
//! (`walks::routes`) with seeds 1-4, the stage told σ = 0.05 m. Prints one
//! Markdown row per range model and team (RMSE over every step, ghost
//! picks) and, below the table, every walk with a ghost pick or an RMSE
//! over 0.15 m: `cargo run --release -p tandem-perception --example
//! teams_under_nlos`. The figures are in the README, "NLOS on every anchor
//! of a larger team".

use tandem_perception::walks::{self, RangeModel, Score};
use tandem_perception::Config;

fn main() {
    let layouts = [
        ("bar", walks::Layout::Bar, &[2usize, 3, 4][..]),
        ("table", walks::Layout::Table, &[3usize, 4][..]),
    ];
    // (true σ, NLOS probability, NLOS on robot 0 only), biases 0.2-0.5 m.
    let models = [
        (0.05, 0.0, false),
        (0.05, 0.1, false),
        (0.1, 0.0, false),
        (0.1, 0.05, false),
        (0.05, 0.3, true),
    ];
    let mut notes = Vec::new();
    println!("| ranges | team | RMSE m | ghost picks |\n|---|---|---|---|");
    for (sigma, nlos_p, one) in models {
        let what = match (nlos_p > 0.0, one) {
            (false, _) => format!("σ {sigma} clean"),
            (true, true) => format!("σ {sigma}, robot 0 +0.2-0.5 m on {:.0} %", nlos_p * 100.0),
            (true, false) => format!("σ {sigma}, {:.0} % NLOS on every anchor", nlos_p * 100.0),
        };
        for (name, layout, sizes) in layouts {
            for &n in sizes {
                let mut total = Score {
                    min_line_dist: f64::INFINITY,
                    ..Score::default()
                };
                for seed in 1..=4u64 {
                    for (k, (route, start, wps)) in walks::routes().iter().enumerate() {
                        let legs: Vec<walks::Leg> =
                            wps.iter().map(|&w| walks::Leg::To(w)).collect();
                        let frames =
                            walks::walk_layout(*start, &legs, walks::SPEED, n, layout, 0.6);
                        let model = RangeModel {
                            nlos_p,
                            nlos_bias_m: 0.2,
                            nlos_bias_max_m: 0.5,
                            nlos_robot: one.then_some(0),
                            ..RangeModel::clean(sigma)
                        };
                        let cfg = Config {
                            sigma_m: 0.05,
                            ..Config::default()
                        };
                        let s = walks::evaluate(&frames, cfg, &model, seed * 100 + k as u64, None);
                        if s.ghost_picks > 0 || s.rmse() > 0.15 {
                            notes.push(format!(
                                "{what}, {name} {n}, {route} seed {seed}: RMSE {:.3} m, max {:.2} m, {} ghost picks",
                                s.rmse(),
                                s.max_err,
                                s.ghost_picks
                            ));
                        }
                        total.absorb(&s);
                    }
                }
                println!(
                    "| {what} | {name} {n} | {:.3} | {} |",
                    total.rmse(),
                    total.ghost_picks
                );
            }
        }
    }
    println!();
    for n in notes {
        println!("- {n}");
    }
}
