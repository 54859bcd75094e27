//! Every sample layout that crosses a process boundary, and the service each
//! travels on. This file owns the layouts: change a field and bump
//! [`LAYOUT_VERSION`], which is part of every iceoryx2 type name, so a
//! process built against an older layout is refused when it opens a service
//! (iceoryx2 also compares size and alignment) instead of misreading it.
//!
//! All payloads are `#[repr(C)]`, fixed capacity, plain numbers only (no
//! heap, no serde): they are loaned in shared memory and written in place.

use iceoryx2::prelude::ZeroCopySend;

/// Bumped on every layout change; part of each type name below.
pub const LAYOUT_VERSION: u32 = 3;

/// Most robots a sample can describe.
pub const MAX_ROBOTS: usize = 6;
/// Most sensed (dynamic or appeared) obstacles in one `SensorFrame`.
pub const MAX_OBSTACLES: usize = 32;
/// Most particles in a `Forecast` tube.
pub const MAX_PARTICLES: usize = 4096;
/// Most forecast steps.
pub const MAX_HORIZON: usize = 40;
/// Most waypoints in a path (`Directive`, `GuidePath`).
pub const MAX_PATH: usize = 64;
/// Bytes of text in an `Alert`.
pub const ALERT_TEXT: usize = 64;

/// The processes of DESIGN section 1. The discriminant indexes
/// [`Header::stamps`].
#[repr(u32)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StageId {
    SimDriver = 0,
    Perception = 1,
    Prediction = 2,
    Planner = 3,
    Supervisor = 4,
    Hmi = 5,
    /// Test-only or benchmark processes.
    Aux = 6,
}

pub const STAGE_COUNT: usize = 7;

impl StageId {
    pub const ALL: [StageId; STAGE_COUNT] = [
        StageId::SimDriver,
        StageId::Perception,
        StageId::Prediction,
        StageId::Planner,
        StageId::Supervisor,
        StageId::Hmi,
        StageId::Aux,
    ];

    pub fn name(self) -> &'static str {
        match self {
            StageId::SimDriver => "sim-driver",
            StageId::Perception => "perception",
            StageId::Prediction => "prediction",
            StageId::Planner => "planner",
            StageId::Supervisor => "supervisor",
            StageId::Hmi => "hmi",
            StageId::Aux => "aux",
        }
    }

    pub fn from_name(name: &str) -> Option<StageId> {
        StageId::ALL.into_iter().find(|s| s.name() == name)
    }

    pub fn from_u32(v: u32) -> Option<StageId> {
        StageId::ALL.get(v as usize).copied()
    }
}

/// When one stage received and sent a sample, CLOCK_MONOTONIC nanoseconds.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
pub struct Stamp {
    pub in_ns: u64,
    pub out_ns: u64,
}

/// Carried by every sample.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
pub struct Header {
    /// Frame number k of the `SensorFrame` this sample derives from.
    pub seq: u64,
    /// Sim time of that frame, seconds.
    pub t_sim: f64,
    /// Scheduled tick time of that frame (CLOCK_MONOTONIC ns): latencies are
    /// measured from here, so a late tick counts (no coordinated omission).
    pub t_origin_ns: u64,
    /// Generation of the publishing process: a replacement process started
    /// by `tandem swap` publishes with a higher epoch than the one it
    /// replaces, and consumers ignore samples from an older epoch once they
    /// have seen a newer one.
    pub epoch: u32,
    /// `StageId` of the publisher.
    pub publisher: u32,
    /// In/out stamps of every stage the sample passed, indexed by `StageId`.
    pub stamps: [Stamp; STAGE_COUNT],
}

impl Header {
    /// Header of a sample derived from `input`: same frame, same stamps.
    pub fn derived(input: &Header, publisher: StageId, epoch: u32) -> Header {
        Header {
            publisher: publisher as u32,
            epoch,
            ..*input
        }
    }

    pub fn stamp(&self, stage: StageId) -> Stamp {
        self.stamps[stage as usize]
    }
}

/// Implemented by every payload: all fields plain numbers, any bit pattern
/// valid, so a loaned shared-memory chunk can be written field by field.
///
/// # Safety
/// Only for `#[repr(C)]` types made of integers, floats and arrays of them,
/// for which every bit pattern (in particular all zeros) is a valid value.
pub unsafe trait Message: ZeroCopySend + Copy + core::fmt::Debug + 'static {
    /// The iceoryx2 service this sample travels on.
    const SERVICE: &'static str;
    fn header(&self) -> &Header;
    fn header_mut(&mut self) -> &mut Header;

    /// How many bytes from the start of the sample carry its data: all of
    /// them, but for a `Forecast`, whose tube is used up to `m · h`
    /// particles. What crosses a link between hosts (`tandem-bridge`).
    fn used_len(&self) -> usize {
        core::mem::size_of::<Self>()
    }
}

/// An all-zero `T` on the heap (a `Forecast` is 1.3 MB, too big for the
/// stack).
pub fn zeroed_box<T: Message>() -> Box<T> {
    let layout = std::alloc::Layout::new::<T>();
    // SAFETY: every `Message` has a non-zero size (it holds a `Header`);
    // all zeros is a valid `T` (the trait's contract); the pointer comes
    // from the global allocator with `T`'s layout, as `Box` requires.
    unsafe {
        let p = std::alloc::alloc_zeroed(layout).cast::<T>();
        if p.is_null() {
            std::alloc::handle_alloc_error(layout);
        }
        Box::from_raw(p)
    }
}

macro_rules! message {
    ($ty:ident, $service:literal) => {
        unsafe impl Message for $ty {
            const SERVICE: &'static str = $service;
            fn header(&self) -> &Header {
                &self.header
            }
            fn header_mut(&mut self) -> &mut Header {
                &mut self.header
            }
        }
    };
}

/// A robot as its driver reports it.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
pub struct RobotState {
    pub position: [f64; 2],
    pub velocity: [f64; 2],
}

/// One UWB range from the anchor on robot `robot_id` to the person's tag.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
pub struct UwbRange {
    pub robot_id: u32,
    /// 0 = dropout (no range this frame), 1 = range present.
    pub valid: u32,
    /// 3D range, metres (tag height minus anchor height is `dz`).
    pub range_m: f64,
}

pub const OBSTACLE_DISC: u32 = 0;
pub const OBSTACLE_BOX: u32 = 1;

/// An obstacle the robots sense now (moving ones, and ones that appeared
/// after the map was made). Static map obstacles are not repeated here.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
pub struct ObstacleMsg {
    /// `OBSTACLE_DISC` or `OBSTACLE_BOX`.
    pub kind: u32,
    pub _pad: u32,
    pub center: [f64; 2],
    /// Disc: `[radius, 0]`; box: half extents.
    pub size: [f64; 2],
    /// Box rotation, radians.
    pub angle: f64,
    pub velocity: [f64; 2],
}

/// sim-driver (or robot driver) → perception, supervisor, planner.
#[repr(C)]
#[derive(Clone, Copy, Debug, ZeroCopySend)]
#[type_name("tandem::SensorFrame::v3")]
pub struct SensorFrame {
    pub header: Header,
    pub n_robots: u32,
    pub n_ranges: u32,
    pub n_obstacles: u32,
    pub _pad: u32,
    pub robots: [RobotState; MAX_ROBOTS],
    pub ranges: [UwbRange; MAX_ROBOTS],
    pub obstacles: [ObstacleMsg; MAX_OBSTACLES],
    /// Unit vector the formation faces (eq. 1's `v_front`).
    pub front: [f64; 2],
}
message!(SensorFrame, "sensor_frame");

pub const FIX_OK: u32 = 0;
pub const FIX_COASTING: u32 = 1;
pub const FIX_LOST: u32 = 2;

/// perception → prediction, supervisor.
#[repr(C)]
#[derive(Clone, Copy, Debug, ZeroCopySend)]
#[type_name("tandem::HumanFix::v3")]
pub struct HumanFix {
    pub header: Header,
    /// `FIX_OK`, `FIX_COASTING` or `FIX_LOST`.
    pub status: u32,
    /// Number of valid candidate centroids this frame (0, 1 or 2).
    pub n_candidates: u32,
    pub position: [f64; 2],
    pub velocity: [f64; 2],
    /// Position covariance `[xx, xy, yy]`, m².
    pub cov: [f64; 3],
    /// Candidate centroids of this frame; `chosen` indexes the one used.
    pub candidates: [[f64; 2]; 2],
    pub chosen: u32,
    pub ranges_used: u32,
    pub ranges_rejected: u32,
    /// Bit set of rejection reasons (see perception's `Reject`).
    pub reject_reasons: u32,
    /// Snapshot Cramér–Rao bound of this geometry, metres.
    pub crb_m: f64,
}
message!(HumanFix, "human_fix");

/// prediction → planner. 1.3 MB; only the first `m * h` particles are set.
#[repr(C)]
#[derive(Clone, Copy, Debug, ZeroCopySend)]
#[type_name("tandem::Forecast::v3")]
pub struct Forecast {
    pub header: Header,
    pub m: u32,
    pub h: u32,
    pub dt: f64,
    /// Perception status of the fix this forecast started from.
    pub fix_status: u32,
    pub _pad: u32,
    /// The person's filtered state at forecast time: perception's, while
    /// it has the person (`fix_status` not lost), else the particle mean.
    pub human_position: [f64; 2],
    pub human_velocity: [f64; 2],
    /// Per-step mean, steps 1..=h at index 0..h.
    pub mean: [[f32; 2]; MAX_HORIZON],
    /// Per-step covariance `[xx, xy, yy]`.
    pub cov: [[f32; 3]; MAX_HORIZON],
    /// The tube: particle i at step k+1 is `particles[k * m + i]`.
    pub particles: [[f32; 2]; MAX_PARTICLES * MAX_HORIZON],
}
unsafe impl Message for Forecast {
    const SERVICE: &'static str = "forecast";
    fn header(&self) -> &Header {
        &self.header
    }
    fn header_mut(&mut self) -> &mut Header {
        &mut self.header
    }
    fn used_len(&self) -> usize {
        let used = (self.m as usize).saturating_mul(self.h as usize);
        core::mem::offset_of!(Forecast, particles)
            + used.min(MAX_PARTICLES * MAX_HORIZON) * core::mem::size_of::<[f32; 2]>()
    }
}

pub const COMMAND_DRIVE: u32 = 0;
/// The planner could not solve: ramp to a stop.
pub const COMMAND_BRAKE: u32 = 1;

/// planner → sim-driver (robot driver).
#[repr(C)]
#[derive(Clone, Copy, Debug, ZeroCopySend)]
#[type_name("tandem::Command::v3")]
pub struct Command {
    pub header: Header,
    pub n_robots: u32,
    /// `COMMAND_DRIVE` or `COMMAND_BRAKE`.
    pub kind: u32,
    /// Velocity set-point per robot, m/s.
    pub velocity: [[f64; 2]; MAX_ROBOTS],
}
message!(Command, "command");

pub const MODE_FOLLOW: u32 = 0;
pub const MODE_WAIT: u32 = 1;
pub const MODE_TRACK: u32 = 2;
pub const MODE_LEAD: u32 = 3;

/// The supervisor's protocol state (`Directive::state`, and the
/// supervisor's `Health::detail`): following → alerted → awaiting the
/// person's choice → executing it → following (paper 3).
pub const STATE_FOLLOWING: u32 = 0;
pub const STATE_ALERTED: u32 = 1;
pub const STATE_AWAITING_CHOICE: u32 = 2;
pub const STATE_EXECUTING_WAIT: u32 = 3;
pub const STATE_EXECUTING_REDIRECT: u32 = 4;
pub const STATE_EXECUTING_ROLE_REVERSAL: u32 = 5;

/// A `STATE_*` code as a type, for the launcher, its status reply and the
/// tests (`Unknown` for a code no supervisor sends).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SupervisorState {
    Following,
    Alerted,
    AwaitingChoice,
    ExecutingWait,
    ExecutingRedirect,
    ExecutingRoleReversal,
    Unknown,
}

impl SupervisorState {
    pub fn from_code(code: u64) -> Self {
        match u32::try_from(code).unwrap_or(u32::MAX) {
            STATE_FOLLOWING => Self::Following,
            STATE_ALERTED => Self::Alerted,
            STATE_AWAITING_CHOICE => Self::AwaitingChoice,
            STATE_EXECUTING_WAIT => Self::ExecutingWait,
            STATE_EXECUTING_REDIRECT => Self::ExecutingRedirect,
            STATE_EXECUTING_ROLE_REVERSAL => Self::ExecutingRoleReversal,
            _ => Self::Unknown,
        }
    }

    /// The wire code (`u32::MAX` for `Unknown`).
    pub fn code(self) -> u32 {
        match self {
            Self::Following => STATE_FOLLOWING,
            Self::Alerted => STATE_ALERTED,
            Self::AwaitingChoice => STATE_AWAITING_CHOICE,
            Self::ExecutingWait => STATE_EXECUTING_WAIT,
            Self::ExecutingRedirect => STATE_EXECUTING_REDIRECT,
            Self::ExecutingRoleReversal => STATE_EXECUTING_ROLE_REVERSAL,
            Self::Unknown => u32::MAX,
        }
    }

    /// As written in JSON and logs: `following`, `executing_wait`, ...
    pub fn name(self) -> &'static str {
        match self {
            Self::Following => "following",
            Self::Alerted => "alerted",
            Self::AwaitingChoice => "awaiting_choice",
            Self::ExecutingWait => "executing_wait",
            Self::ExecutingRedirect => "executing_redirect",
            Self::ExecutingRoleReversal => "executing_role_reversal",
            Self::Unknown => "unknown",
        }
    }
}

/// planner → supervisor.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, ZeroCopySend)]
#[type_name("tandem::PlannerStatus::v3")]
pub struct PlannerStatus {
    pub header: Header,
    pub cost_total: f64,
    pub cost_effort: f64,
    pub cost_rate: f64,
    pub cost_tracking: f64,
    pub cost_formation: f64,
    pub cost_risk: f64,
    pub sqp_iterations: u32,
    pub qp_iterations: u32,
    /// 1 when Clarabel solved the subproblem.
    pub fallback: u32,
    /// 0: a feasible plan. 1: the solvers failed and a brake command went
    /// out. 2: they failed and the recovery plan (the least-violating one,
    /// far better than braking) went out instead.
    pub failure: u32,
    pub converged: u32,
    /// The mode and directive id the planner executed.
    pub mode: u32,
    pub directive_id: u64,
    pub solve_us: f64,
    /// |p_com(1) − p_ref(1)|, metres.
    pub tracking_error: f64,
}
message!(PlannerStatus, "planner_status");

/// supervisor → planner.
#[repr(C)]
#[derive(Clone, Copy, Debug, ZeroCopySend)]
#[type_name("tandem::Directive::v3")]
pub struct Directive {
    pub header: Header,
    /// Changes whenever the directive changes.
    pub id: u64,
    /// `MODE_FOLLOW`, `MODE_WAIT`, `MODE_TRACK` or `MODE_LEAD`.
    pub mode: u32,
    pub n_path: u32,
    /// Wait: rendezvous point (the person's last position).
    pub target: [f64; 2],
    /// Track / Lead: reference path.
    pub path: [[f64; 2]; MAX_PATH],
    /// Supervisor protocol state, see supervisor's `State`.
    pub state: u32,
    /// The supervisor's episode: the id of the current (or last) `Alert`,
    /// 0 before the first.
    pub episode: u32,
    /// Sim time `state` began: the alert (alerted, awaiting choice), the
    /// execution's start (executing), the end of the last episode
    /// (following; `-inf` before the first). With `episode`, `hold_since`
    /// and `alert_triggers` this is the supervisor's protocol state, which a
    /// swap replacement adopts so an episode continues across the swap.
    pub since: f64,
    /// Executing wait: sim time the rejoin hold began, `-inf` when not holding.
    pub hold_since: f64,
    /// Bit set of the triggers of the episode's alert (`1 << TRIGGER_*`).
    pub alert_triggers: u32,
    /// 1 once the person answered the episode's alert (the first answer
    /// wins; later ones are ignored), 0 before and after a timeout default.
    pub answered: u32,
    /// The signals the triggers judged this cycle (DESIGN section 6), for
    /// the run's trace; the planner does not read them. `d_cost`: this
    /// cycle's judged cost, the planner's total less tracking
    /// (`d_cost.exclude_tracking`) plus `j_passage`; `f64::MAX` for a
    /// failed solve (a cycle giving way to the person enters the window
    /// as 0).
    pub d_cost: f64,
    /// Median of the `D_cost` window (compared with `tau_severe`); NaN
    /// while the window is empty.
    pub d_cost_median: f64,
    /// `J_passage = passage_weight · deficit²`: the free width across the
    /// person's path ahead narrower than the formation; 0 when none is.
    pub j_passage: f64,
    /// `D_prog`'s progress along the person's path over its window
    /// (compared with `tau_p`), metres; NaN while the window is empty.
    pub d_prog_m: f64,
}
message!(Directive, "directive");

pub const TRIGGER_D_COST: u32 = 0;
pub const TRIGGER_D_PROG: u32 = 1;
pub const TRIGGER_D_GAP: u32 = 2;
/// Not supervisor triggers: in a split run, the bridge on the person's
/// host tells them that the link to a host of the pipeline was lost (the
/// team brakes), and that it is back (`choices` = 0: nothing to answer).
pub const TRIGGER_LINK_LOST: u32 = 3;
pub const TRIGGER_LINK_BACK: u32 = 4;

pub const CHOICE_WAIT: u32 = 0;
pub const CHOICE_REDIRECT: u32 = 1;
pub const CHOICE_ROLE_REVERSAL: u32 = 2;

/// supervisor → hmi / scripted human.
#[repr(C)]
#[derive(Clone, Copy, Debug, ZeroCopySend)]
#[type_name("tandem::Alert::v3")]
pub struct Alert {
    pub header: Header,
    pub id: u64,
    /// `TRIGGER_*`.
    pub trigger: u32,
    /// Bit set of offered choices (`1 << CHOICE_*`).
    pub choices: u32,
    pub text_len: u32,
    pub _pad: u32,
    pub text: [u8; ALERT_TEXT],
}
message!(Alert, "alert");

impl Alert {
    pub fn text(&self) -> &str {
        let n = (self.text_len as usize).min(ALERT_TEXT);
        core::str::from_utf8(&self.text[..n]).unwrap_or("<invalid text>")
    }

    pub fn set_text(&mut self, s: &str) {
        let bytes = s.as_bytes();
        let mut n = bytes.len().min(ALERT_TEXT);
        while !s.is_char_boundary(n) {
            n -= 1;
        }
        self.text[..n].copy_from_slice(&bytes[..n]);
        self.text_len = n as u32;
    }
}

/// supervisor → hmi / scripted human: where the team leads, republished
/// every second of a role reversal: the first `n_driven` points are the
/// path the team has driven since it took the lead, the rest of the
/// `n_path` the route still ahead.
#[repr(C)]
#[derive(Clone, Copy, Debug, ZeroCopySend)]
#[type_name("tandem::GuidePath::v3")]
pub struct GuidePath {
    pub header: Header,
    /// The directive id of the lead.
    pub id: u64,
    pub n_path: u32,
    pub n_driven: u32,
    pub path: [[f64; 2]; MAX_PATH],
}
message!(GuidePath, "guide_path");

/// hmi / scripted human → supervisor.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, ZeroCopySend)]
#[type_name("tandem::HumanChoice::v3")]
pub struct HumanChoice {
    pub header: Header,
    /// The alert answered.
    pub alert_id: u64,
    /// `CHOICE_*`.
    pub choice: u32,
    pub _pad: u32,
    /// Redirect goal, metres.
    pub goal: [f64; 2],
}
message!(HumanChoice, "human_choice");

/// recorder → sim-driver, lockstep only: every sample of frames up to
/// `header.seq` is in the recorder's hands (it has that frame's
/// `Command`). A lockstep sim-driver started with `--await-recorder`
/// publishes frame k+1 only after the mark of frame k, so a lockstep
/// recording loses nothing; realtime never waits for it.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, ZeroCopySend)]
#[type_name("tandem::RecorderMark::v3")]
pub struct RecorderMark {
    pub header: Header,
}
message!(RecorderMark, "recorder_mark");

/// Percentiles of one latency histogram, nanoseconds.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
pub struct Percentiles {
    pub count: u64,
    pub p50: u64,
    pub p99: u64,
    pub p999: u64,
    pub max: u64,
}

/// every process → `tandem status`, launcher.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, ZeroCopySend)]
#[type_name("tandem::Health::v3")]
pub struct Health {
    pub header: Header,
    pub stage: u32,
    pub pid: u32,
    pub epoch: u32,
    /// 1 while the process is a shadow (swap warm-up): it publishes nothing
    /// that consumers act on.
    pub shadow: u32,
    pub cycles: u64,
    pub deadline_misses: u64,
    pub budget_overruns: u64,
    pub rejected: u64,
    /// Cycles per second over the last report interval.
    pub rate_hz: f64,
    pub compute: Percentiles,
    /// Stage-specific state: the supervisor puts its protocol state here,
    /// the sim-driver its command misses.
    pub detail: u64,
    pub detail2: u64,
}
message!(Health, "health");

/// launcher → one process: control requests (swap handover, stop).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, ZeroCopySend)]
#[type_name("tandem::Control::v3")]
pub struct Control {
    pub header: Header,
    pub stage: u32,
    /// `CONTROL_*`.
    pub action: u32,
    /// For `CONTROL_TAKEOVER`: the process with this pid becomes active…
    pub pid: u32,
    /// …with this epoch, from frame `from_seq` on.
    pub epoch: u32,
    pub from_seq: u64,
}
message!(Control, "control");

pub const CONTROL_TAKEOVER: u32 = 1;
pub const CONTROL_STOP: u32 = 2;

/// Byte size of each payload, for benches and the layout test.
pub fn payload_sizes() -> [(&'static str, usize); 12] {
    use core::mem::size_of;
    [
        (SensorFrame::SERVICE, size_of::<SensorFrame>()),
        (HumanFix::SERVICE, size_of::<HumanFix>()),
        (Forecast::SERVICE, size_of::<Forecast>()),
        (Command::SERVICE, size_of::<Command>()),
        (PlannerStatus::SERVICE, size_of::<PlannerStatus>()),
        (Directive::SERVICE, size_of::<Directive>()),
        (Alert::SERVICE, size_of::<Alert>()),
        (GuidePath::SERVICE, size_of::<GuidePath>()),
        (HumanChoice::SERVICE, size_of::<HumanChoice>()),
        (Health::SERVICE, size_of::<Health>()),
        (Control::SERVICE, size_of::<Control>()),
        ("header", size_of::<Header>()),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn supervisor_state_codes_round_trip() {
        for c in 0..=5u64 {
            let s = SupervisorState::from_code(c);
            assert_ne!(s, SupervisorState::Unknown);
            assert_eq!(s.code() as u64, c);
        }
        assert_eq!(SupervisorState::from_code(6), SupervisorState::Unknown);
        assert_eq!(
            SupervisorState::from_code(u64::MAX),
            SupervisorState::Unknown
        );
        assert_eq!(
            serde_json::to_string(&SupervisorState::ExecutingWait).unwrap(),
            "\"executing_wait\""
        );
    }

    #[test]
    fn a_forecast_uses_the_bytes_up_to_its_last_particle() {
        let mut f = zeroed_box::<Forecast>();
        let tube = core::mem::offset_of!(Forecast, particles);
        assert_eq!(f.used_len(), tube);
        (f.m, f.h) = (256, 20);
        assert_eq!(f.used_len(), tube + 256 * 20 * 8);
        (f.m, f.h) = (u32::MAX, u32::MAX);
        assert_eq!(f.used_len(), core::mem::size_of::<Forecast>());
        let c = Command {
            header: Header::default(),
            n_robots: 2,
            kind: 0,
            velocity: [[0.0; 2]; MAX_ROBOTS],
        };
        assert_eq!(c.used_len(), core::mem::size_of::<Command>());
    }

    #[test]
    fn forecast_holds_the_full_tube() {
        assert!(core::mem::size_of::<Forecast>() >= MAX_PARTICLES * MAX_HORIZON * 8);
        assert_eq!(core::mem::align_of::<Forecast>(), 8);
    }

    #[test]
    fn type_names_carry_the_layout_version() {
        let names = unsafe {
            [
                <SensorFrame as ZeroCopySend>::type_name(),
                <Forecast as ZeroCopySend>::type_name(),
                <Health as ZeroCopySend>::type_name(),
            ]
        };
        for n in names {
            assert!(n.ends_with(&format!("::v{LAYOUT_VERSION}")), "{n}");
        }
    }

    #[test]
    fn alert_text_round_trips_and_truncates_on_a_char_boundary() {
        let mut a: Alert = unsafe { core::mem::zeroed() };
        a.set_text("Warning: High-Effort Maneuver Ahead");
        assert_eq!(a.text(), "Warning: High-Effort Maneuver Ahead");
        let long = "é".repeat(40);
        a.set_text(&long);
        assert!(a.text().len() <= ALERT_TEXT);
        assert!(a.text().chars().all(|c| c == 'é'));
    }

    #[test]
    fn stage_names_round_trip() {
        for s in StageId::ALL {
            assert_eq!(StageId::from_name(s.name()), Some(s));
            assert_eq!(StageId::from_u32(s as u32), Some(s));
        }
    }
}
