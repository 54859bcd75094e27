//! The `Stage` trait: what a stage process is to the runtime. The runtime
//! owns the loop (waiting, input deadlines, sequence and epoch checks,
//! stamps, health, control, shadow mode and takeover); a stage only turns
//! one input sample into its outputs. A stage binary is then a short main:
//! build the stage from the config, hand it to [`Runtime::serve`].
//!
//! A cycle runs in two halves so that shadow mode stays warm: `process`
//! runs on every input, active or shadow (a replacement has the same
//! filter state, warm start or protocol state as the process it replaces
//! when it takes over); `publish` runs only in the active process.
//!
//! Handover hooks, all with defaults: `took_over` tells a shadow it has
//! become the active process; `export_state`/`import_state` carry a
//! stage's state across a crash (the runtime stores what the active
//! process exports and hands it to the restarted process before its first
//! cycle, see [`crate::state`]).

use crate::ipc::{In, IpcError};
use crate::messages::Message;
use crate::runtime::{Cycle, Event, Runtime};
use crate::state::StateStore;

/// One stage of the pipeline, driven by the runtime.
pub trait Stage {
    /// The sample whose arrival starts a cycle (other inputs a stage reads
    /// are read newest-first inside `process`).
    type Input: Message;
    /// What one cycle produced, for `publish`. Small and owned (a large
    /// output, the forecast tube, stays in the stage and is written into
    /// the loaned sample by `publish`).
    type Output;

    /// The stage's name in logs.
    const NAME: &'static str;

    /// One cycle on `input`, in the active and in a shadow process alike.
    /// `None`: nothing to publish this cycle (no output header is stamped).
    fn process(&mut self, cycle: &mut Cycle<'_>, input: &Self::Input) -> Option<Self::Output>;

    /// Writes `output` to the stage's services. Runs in the active process
    /// only. The output header is `cycle.stamp_out(input.header())`, taken
    /// once everything is computed (compute latency ends there): a stage
    /// that computes while writing into the loaned sample (the forecast
    /// tube) stamps after that.
    fn publish(
        &mut self,
        cycle: &mut Cycle<'_>,
        input: &Self::Input,
        output: Self::Output,
    ) -> Result<(), IpcError>;

    /// Nothing arrived within the input deadline (the runtime has counted
    /// it and reports it on `Health`). Default: nothing.
    fn deadline_missed(&mut self, _cycle: &mut Cycle<'_>) {}

    /// This process has just become the active one (a swap's shadow at
    /// takeover), before its first `publish`. Default: nothing.
    fn took_over(&mut self, _cycle: &mut Cycle<'_>) {}

    /// After each `publish`: writes into `out` (cleared by the caller) the
    /// state a process restarted after a crash needs to continue, and
    /// returns whether it changed since the last call (only then is it
    /// stored). Default: no state; the stage rebuilds what it needs from
    /// live input.
    fn export_state(&mut self, _out: &mut Vec<u8>) -> bool {
        false
    }

    /// Before the first cycle of a restarted process (an active process
    /// with a raised epoch): the state its predecessor last exported, from
    /// a process of the same layout version. An error is logged and the
    /// stage starts afresh. Default: ignores it.
    fn import_state(&mut self, _state: &[u8]) -> Result<(), String> {
        Ok(())
    }
}

impl Runtime {
    /// Runs `stage` on `input` until the process is told to stop: the
    /// runtime's loop, with `process` on every input sample and `publish`
    /// while this process is the active one. A failed publish is logged
    /// and the loop goes on (the next cycle publishes afresh).
    pub fn serve<S: Stage>(&mut self, input: &In<S::Input>, stage: &mut S) -> Result<(), IpcError> {
        let mut store = self
            .args
            .out
            .as_deref()
            .map(|d| StateStore::new(d, S::NAME));
        if let (Some(st), true) = (store.as_ref(), self.active() && self.epoch() > 0) {
            import_stored(st, stage);
        }
        let mut exported = Vec::new();
        let mut was_active = self.active();
        self.run(input, |cycle, event| {
            let sample = match event {
                Event::Input(sample) => sample,
                Event::DeadlineMissed => {
                    stage.deadline_missed(cycle);
                    return;
                }
            };
            let Some(output) = stage.process(cycle, sample) else {
                return;
            };
            if !cycle.active() {
                // Shadow: the stamp keeps the latency figures of the
                // replacement comparable; nothing is published.
                cycle.stamp_out(sample.header());
                return;
            }
            if !was_active {
                was_active = true;
                stage.took_over(cycle);
            }
            if let Err(e) = stage.publish(cycle, sample, output) {
                tracing::warn!(stage = S::NAME, "publishing: {e}");
            }
            exported.clear();
            if let (Some(st), true) = (store.as_mut(), stage.export_state(&mut exported)) {
                if let Err(e) = st.write(&exported) {
                    tracing::error!(stage = S::NAME, "storing the handover state: {e}");
                }
            }
        })
    }
}

/// A restarted process continues from its predecessor's stored state.
fn import_stored<S: Stage>(store: &StateStore, stage: &mut S) {
    match store.read() {
        Ok(Some(bytes)) => {
            if let Err(e) = stage.import_state(&bytes) {
                tracing::warn!(
                    stage = S::NAME,
                    "restarted: not continuing the stored state ({}): {e}",
                    store.path().display()
                );
            }
        }
        Ok(None) => {}
        Err(e) => tracing::warn!(stage = S::NAME, "restarted: stored state ignored: {e}"),
    }
}
