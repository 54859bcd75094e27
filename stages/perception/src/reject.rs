//! Rejection bookkeeping: why one range was not used ([`RangeReject`]),
//! why a whole update was refused ([`UpdateReject`]), and their counts by
//! reason (this step's in [`crate::Estimate`], the cumulative ones in
//! [`crate::Perception`]). The checks that reject are in `input.rs`.

use serde::{Deserialize, Serialize};

/// Why one range was not used.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum RangeReject {
    /// NaN or infinite range.
    NonFinite,
    /// Negative range.
    Negative,
    /// Range exactly zero.
    Zero,
    /// Longer than `max_range_m`.
    TooLong,
    /// `robot_id >= n_robots_max`.
    UnknownRobot,
    /// A second range from the same robot in one update (the first counts).
    DuplicateRobot,
    /// Anchor position not finite or beyond [`MAX_COORD_M`](crate::MAX_COORD_M).
    BadAnchor,
    /// Rejected by the multilateration residual test (NLOS or faulty).
    Residual,
}

/// Why a whole update was refused (the state is left as it was).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum UpdateReject {
    /// `t_sim` is NaN or infinite.
    NonFiniteTime,
    /// Same `seq` as the last accepted update.
    DuplicateSeq,
    /// `seq` lower than the last accepted one.
    OutOfOrderSeq,
    /// `t_sim` earlier than the last accepted update.
    TimeBackwards,
    /// `v_front` or `p_mid` not finite or absurd.
    BadFormation,
}

/// Range rejections by reason.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RangeRejectCounts {
    pub non_finite: u64,
    pub negative: u64,
    pub zero: u64,
    pub too_long: u64,
    pub unknown_robot: u64,
    pub duplicate_robot: u64,
    pub bad_anchor: u64,
    pub residual: u64,
}

impl RangeRejectCounts {
    pub fn add(&mut self, r: RangeReject) {
        *self.slot(r) += 1;
    }

    pub fn get(&self, r: RangeReject) -> u64 {
        let mut c = *self;
        *c.slot(r)
    }

    pub fn total(&self) -> u64 {
        self.non_finite
            + self.negative
            + self.zero
            + self.too_long
            + self.unknown_robot
            + self.duplicate_robot
            + self.bad_anchor
            + self.residual
    }

    pub(crate) fn merge(&mut self, o: &RangeRejectCounts) {
        self.non_finite += o.non_finite;
        self.negative += o.negative;
        self.zero += o.zero;
        self.too_long += o.too_long;
        self.unknown_robot += o.unknown_robot;
        self.duplicate_robot += o.duplicate_robot;
        self.bad_anchor += o.bad_anchor;
        self.residual += o.residual;
    }

    fn slot(&mut self, r: RangeReject) -> &mut u64 {
        match r {
            RangeReject::NonFinite => &mut self.non_finite,
            RangeReject::Negative => &mut self.negative,
            RangeReject::Zero => &mut self.zero,
            RangeReject::TooLong => &mut self.too_long,
            RangeReject::UnknownRobot => &mut self.unknown_robot,
            RangeReject::DuplicateRobot => &mut self.duplicate_robot,
            RangeReject::BadAnchor => &mut self.bad_anchor,
            RangeReject::Residual => &mut self.residual,
        }
    }
}

/// Refused updates by reason.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct UpdateRejectCounts {
    pub non_finite_time: u64,
    pub duplicate_seq: u64,
    pub out_of_order_seq: u64,
    pub time_backwards: u64,
    pub bad_formation: u64,
}

impl UpdateRejectCounts {
    pub fn add(&mut self, r: UpdateReject) {
        match r {
            UpdateReject::NonFiniteTime => self.non_finite_time += 1,
            UpdateReject::DuplicateSeq => self.duplicate_seq += 1,
            UpdateReject::OutOfOrderSeq => self.out_of_order_seq += 1,
            UpdateReject::TimeBackwards => self.time_backwards += 1,
            UpdateReject::BadFormation => self.bad_formation += 1,
        }
    }
}
