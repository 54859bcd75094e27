//! Perception (DESIGN section 3, paper section 2.1): UWB ranges from the
//! robots to the person's tag in, one planar position with velocity,
//! covariance and status out.
//!
//! Per update: validate every range ([`RangeReject`]) and the sample itself
//! ([`UpdateReject`]); project each range to the plane
//! ([`projection`]); form candidates, from the region of plausibility of a
//! pair of robots ([`region`]) or, with three or more robots, from
//! Gauss–Newton multilateration with rejection of an implausible range
//! ([`multilateration`]); pick one with the two-phase filter
//! ([`ambiguity`]: eq. 1 at start, eq. 2 afterwards); smooth it with a
//! constant-velocity Kalman filter ([`kalman`]). The brittle baselines of
//! the paper are the other [`Method`]s.
//!
//! [`Perception`] and the order of a step are in `filter.rs`; the step's
//! parts each in a file of their own: `input.rs` (checks, annuli, σ),
//! `candidates.rs`, `pick.rs`, `pair.rs` (the two-range update), `side.rs`
//! (the side rules of two robots), `estimate.rs` (the output) and
//! `reject.rs` (the rejection reasons and counts).
//!
//! Pure library code: no clock reads (the sim time comes in), no I/O, and
//! after [`Perception::new`] an update allocates nothing.

// `!(x > 0.0)` is used on purpose: a NaN must fail the check.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod ambiguity;
pub mod circle;
pub mod config;
pub mod crb;
pub mod kalman;
pub mod multilateration;
pub mod noise;
pub mod projection;
pub mod region;
pub mod walks;

mod candidates;
mod collinear;
mod estimate;
mod filter;
mod input;
mod pair;
mod pick;
mod reject;
mod side;

pub use config::{Config, ConfigError, Method, MAX_ROBOTS};
pub use crb::{snapshot_crb, CRB_CAP_M};
pub use estimate::{Estimate, Pick, Status};
pub use filter::{Perception, PerceptionError};
pub use input::{RangeMeasurement, MAX_COORD_M};
pub use region::{region_of_plausibility, Annulus, PairRegion, RegionPiece};
pub use reject::{RangeReject, RangeRejectCounts, UpdateReject, UpdateRejectCounts};
pub use tandem_map::Vec2;

/// 2×2 matrix (covariances, m²).
pub type Mat2 = nalgebra::Matrix2<f64>;

#[cfg(test)]
mod walk_tests;
