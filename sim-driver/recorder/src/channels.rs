//! The channels of `recording.mcap`, and the byte image of each sample.
//!
//! Every service gets a raw channel `/tandem/<service>` whose messages are
//! the sample's `#[repr(C)]` bytes exactly as they sat in shared memory
//! (little endian, the layout of `pipeline/src/messages.rs`), message
//! encoding [`RAW_ENCODING`], no schema; the channel metadata names the
//! iceoryx2 type name (which carries the layout version), the layout
//! version and the full size. One exception keeps the file small: a
//! `Forecast` stops after its `m * h` particles (the rest of its 1.3 MB is
//! unused); decoding zero-fills the remainder.
//!
//! Log time is the sample's sim time (`header.t_sim`, ns from the run's
//! start), identical run to run in lockstep; `Health`, which carries no
//! sim time, is logged at the newest frame's sim time.

use std::mem::{offset_of, size_of};
use tandem_pipeline::iceoryx2::prelude::ZeroCopySend;
use tandem_pipeline::*;

/// Message encoding of the raw channels: the `#[repr(C)]` image of the
/// payload type named in the channel's `type_name` metadata.
pub const RAW_ENCODING: &str = "tandem-repr-c";
/// Name of the MCAP metadata record that marks a tandem recording.
pub const METADATA_NAME: &str = "tandem";
/// The Foxglove scene channel.
pub const SCENE_TOPIC: &str = "/scene";

/// The raw channel of a service.
pub fn raw_topic(service: &str) -> String {
    format!("/tandem/{service}")
}

/// A payload the recorder writes: its bytes, and its log time.
pub trait Recorded: Message {
    /// How many leading bytes of the image are recorded.
    fn recorded_len(&self) -> usize {
        size_of::<Self>()
    }

    /// Sim time in ns; `newest_sim_ns` for samples without one.
    fn log_time_ns(&self, _newest_sim_ns: u64) -> u64 {
        sim_ns(self.header().t_sim)
    }
}

/// Sim seconds as MCAP nanoseconds (negative or NaN clamp to 0).
pub fn sim_ns(t_sim: f64) -> u64 {
    if t_sim.is_finite() && t_sim > 0.0 {
        (t_sim * 1e9).round() as u64
    } else {
        0
    }
}

impl Recorded for SensorFrame {}
impl Recorded for HumanFix {}
impl Recorded for Command {}
impl Recorded for PlannerStatus {}
impl Recorded for Directive {}
impl Recorded for Alert {}
impl Recorded for GuidePath {}
impl Recorded for HumanChoice {}

impl Recorded for Forecast {
    fn recorded_len(&self) -> usize {
        let n = (self.m as usize)
            .saturating_mul(self.h as usize)
            .min(MAX_PARTICLES * MAX_HORIZON);
        offset_of!(Forecast, particles) + n * size_of::<[f32; 2]>()
    }
}

impl Recorded for Health {
    fn log_time_ns(&self, newest_sim_ns: u64) -> u64 {
        newest_sim_ns
    }
}

/// The recorded bytes of `msg`.
pub fn encode<T: Recorded>(msg: &T) -> &[u8] {
    // SAFETY: `T: Message` is `#[repr(C)]` plain numbers with explicit
    // padding fields, so every byte of it is initialised.
    let all =
        unsafe { core::slice::from_raw_parts((msg as *const T).cast::<u8>(), size_of::<T>()) };
    &all[..msg.recorded_len().min(size_of::<T>())]
}

/// Why recorded bytes are not a `T`.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("{service}: {len} bytes, expected {expected}")]
pub struct BadSample {
    pub service: &'static str,
    pub len: usize,
    pub expected: String,
}

/// A `T` from its recorded bytes (a `Forecast`'s unrecorded particles are
/// zero). Boxed: a `Forecast` is 1.3 MB.
pub fn decode<T: Recorded>(bytes: &[u8]) -> Result<Box<T>, BadSample> {
    let full = size_of::<T>();
    let bad = |expected: String| BadSample {
        service: T::SERVICE,
        len: bytes.len(),
        expected,
    };
    if T::SERVICE == Forecast::SERVICE {
        if bytes.len() < offset_of!(Forecast, particles) || bytes.len() > full {
            return Err(bad(format!("{}..={full}", offset_of!(Forecast, particles))));
        }
    } else if bytes.len() != full {
        return Err(bad(full.to_string()));
    }
    let mut b: Box<T> = zeroed_box();
    // SAFETY: `bytes` fits in `T` (checked above) and any bytes are a
    // valid `T` (see `Message`).
    unsafe {
        core::ptr::copy_nonoverlapping(
            bytes.as_ptr(),
            (&mut *b as *mut T).cast::<u8>(),
            bytes.len(),
        )
    };
    if b.recorded_len() != bytes.len() {
        return Err(bad(format!("{} for its m * h", b.recorded_len())));
    }
    Ok(b)
}

/// What a replay compares: the recorded bytes with the wall-clock fields
/// zeroed. Excluded are `header.t_origin_ns` and `header.stamps` (CLOCK_MONOTONIC
/// stamps, different in every run) and `PlannerStatus::solve_us` (measured
/// solve time); every other byte, `seq`, `t_sim`, `epoch` and `publisher`
/// included, must match.
pub fn comparable(service: &str, bytes: &[u8]) -> Vec<u8> {
    let mut v = bytes.to_vec();
    let mut zero = |at: usize, len: usize| {
        if let Some(s) = v.get_mut(at..at + len) {
            s.fill(0);
        }
    };
    zero(offset_of!(Header, t_origin_ns), size_of::<u64>());
    zero(
        offset_of!(Header, stamps),
        size_of::<[Stamp; STAGE_COUNT]>(),
    );
    if service == PlannerStatus::SERVICE {
        zero(offset_of!(PlannerStatus, solve_us), size_of::<f64>());
    }
    v
}

/// One service as the recording describes it.
#[derive(Clone, Copy, Debug)]
pub struct ServiceInfo {
    pub service: &'static str,
    /// The iceoryx2 type name (`tandem::SensorFrame::v3`).
    pub type_name: &'static str,
    pub size: usize,
}

fn info<T: Message>() -> ServiceInfo {
    ServiceInfo {
        service: T::SERVICE,
        // SAFETY: reads a static string the derive generated.
        type_name: unsafe { <T as ZeroCopySend>::type_name() },
        size: size_of::<T>(),
    }
}

/// Every recorded service, in the order of DESIGN section 1.
pub fn services() -> [ServiceInfo; 10] {
    [
        info::<SensorFrame>(),
        info::<HumanFix>(),
        info::<Forecast>(),
        info::<Command>(),
        info::<PlannerStatus>(),
        info::<Directive>(),
        info::<Alert>(),
        info::<GuidePath>(),
        info::<HumanChoice>(),
        info::<Health>(),
    ]
}

/// The metadata of a service's raw channel.
pub fn channel_metadata(s: &ServiceInfo) -> std::collections::BTreeMap<String, String> {
    [
        ("type_name", s.type_name.to_string()),
        ("layout_version", LAYOUT_VERSION.to_string()),
        ("size_bytes", s.size.to_string()),
        ("service", s.service.to_string()),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_forecast_round_trips_through_its_particle_prefix() {
        let mut f: Box<Forecast> = zeroed_box();
        f.header.seq = 9;
        f.m = 3;
        f.h = 2;
        f.particles[5] = [1.5, -2.0];
        let bytes = encode(&*f);
        assert_eq!(bytes.len(), offset_of!(Forecast, particles) + 6 * 8);
        let back = decode::<Forecast>(bytes).unwrap();
        assert_eq!(back.header.seq, 9);
        assert_eq!(back.particles[5], [1.5, -2.0]);
        assert!(decode::<Forecast>(&bytes[..bytes.len() - 8]).is_err());
    }

    #[test]
    fn only_wall_clock_fields_are_masked() {
        let mut s = PlannerStatus::default();
        s.header.seq = 4;
        s.header.t_origin_ns = 123;
        s.header.stamps[2].out_ns = 7;
        s.solve_us = 55.0;
        s.cost_total = 1.0;
        let mut t = s;
        t.header.t_origin_ns = 999;
        t.header.stamps[2].out_ns = 8;
        t.solve_us = 66.0;
        let svc = PlannerStatus::SERVICE;
        assert_eq!(comparable(svc, encode(&s)), comparable(svc, encode(&t)));
        t.cost_total = 1.0 + f64::EPSILON;
        assert_ne!(comparable(svc, encode(&s)), comparable(svc, encode(&t)));
        let c = decode::<PlannerStatus>(&[0u8; 3]).unwrap_err();
        assert_eq!(c.service, "planner_status");
    }

    #[test]
    fn every_service_names_the_layout_version() {
        for s in services() {
            assert!(
                s.type_name.ends_with(&format!("::v{LAYOUT_VERSION}")),
                "{s:?}"
            );
        }
    }
}
