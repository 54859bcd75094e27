//! The stages as the runtime drives them (`tandem_pipeline::Stage`): each
//! joins one algorithm crate to its samples. The binaries in `src/bin/`
//! only build one of these from the config and hand it to
//! `Runtime::serve`.

pub mod perception;
pub mod planner;
pub mod prediction;
pub mod supervisor;
