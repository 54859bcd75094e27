//! tandem between hosts. `tandem-bridge` forwards a split run's services
//! between the local iceoryx2 namespace and Zenoh key expressions
//! `tandem/<run>/<service>`, in both directions, with the `#[repr(C)]`
//! payloads as they are (their layout version checked on arrival), so
//! the stages do not know on which host their input was produced.
//!
//! - [`hosts`]: the hosts file (which stages run where, the endpoints).
//! - [`services`]: which services cross, and the ports that move them.
//! - [`wire`]: one sample on the link.
//! - [`link`]: the running bridge, its peers and its report.

pub mod hosts;
pub mod link;
pub mod services;
pub mod wire;

pub use hosts::{Host, Hosts, HostsError};
pub use link::{BridgeOptions, BridgeReport};
