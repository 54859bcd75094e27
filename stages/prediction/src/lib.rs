//! prediction (in progress)
