//! Micro timings of the dense QP building blocks (not a test).
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt;
use faer::{MatMut, MatRef, Par};
use std::time::Instant;

fn main() {
    let n = 80;
    let mut a = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..n {
            a[j * n + i] =
                1.0 / (1.0 + (i as f64 - j as f64).abs()) + if i == j { n as f64 } else { 0.0 };
        }
    }
    let req = llt::factor::cholesky_in_place_scratch::<f64>(n, Par::Seq, Default::default());
    let mut mem = MemBuffer::new(req);
    let mut k = a.clone();
    let mut rhs = vec![1.0; n];
    let reps = 20000;
    let t = Instant::now();
    for _ in 0..reps {
        k.copy_from_slice(&a);
        let stack = MemStack::new(&mut mem);
        llt::factor::cholesky_in_place(
            MatMut::from_column_major_slice_mut(&mut k, n, n),
            Default::default(),
            Par::Seq,
            stack,
            Default::default(),
        )
        .unwrap();
    }
    println!(
        "copy+llt n=80: {:.2} µs",
        t.elapsed().as_secs_f64() * 1e6 / reps as f64
    );
    let t = Instant::now();
    for _ in 0..reps {
        let stack = MemStack::new(&mut mem);
        llt::solve::solve_in_place(
            MatRef::from_column_major_slice(&k, n, n),
            MatMut::from_column_major_slice_mut(&mut rhs, n, 1),
            Par::Seq,
            stack,
        );
    }
    println!(
        "solve n=80: {:.2} µs",
        t.elapsed().as_secs_f64() * 1e6 / reps as f64
    );
    let h = 20;
    let q = 4;
    let blocks = vec![0.1; h * q * q];
    let mut suffix = vec![0.0; h * q * q];
    let t = Instant::now();
    for _ in 0..reps {
        tandem_planner::qp::scatter_suffix(&mut k, &blocks, &mut suffix, 2, h, 0.1);
    }
    println!(
        "scatter_suffix: {:.2} µs",
        t.elapsed().as_secs_f64() * 1e6 / reps as f64
    );
    let mut out = vec![0.0; n];
    let t = Instant::now();
    for _ in 0..reps {
        tandem_planner::qp::sym_mul(&a, &rhs, &mut out, n);
    }
    println!(
        "sym_mul: {:.2} µs {}",
        t.elapsed().as_secs_f64() * 1e6 / reps as f64,
        out[3]
    );
}
