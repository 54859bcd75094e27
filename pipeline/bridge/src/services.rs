//! The services that cross between hosts, who produces each, and the
//! type-erased ports the bridge moves their bytes with.
//!
//! A service crosses from the host of its producer to every other host
//! (there the recorder records it, and the stages that read it do).
//! `health` and `control` stay on their host: each host's launcher
//! watches its own processes. `recorder_mark` stays with the recorder and
//! the sim-driver.

use crate::wire::{self, WireError, WireHeader};
use tandem_pipeline::iceoryx2::port::listener::Listener;
use tandem_pipeline::ipc::{StageNode, Svc};
use tandem_pipeline::messages::*;
use tandem_pipeline::{In, IpcError, Out};

/// A service that crosses hosts and the stage that publishes it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Forwarded {
    pub service: &'static str,
    pub producer: StageId,
}

/// Each producer's services in the order it publishes them, which is the
/// order a bridge drains them in on a wake-up: a sample never overtakes
/// one its producer sent before it (the scripted person's answer comes
/// before the next frame, the supervisor's alert before its directive, as
/// on one host). The person's answers (`human_choice`) come from the
/// sim-driver's scripted person or the wearable, both on the sim-driver's
/// host.
pub const FORWARDED: [Forwarded; 9] = [
    Forwarded {
        service: HumanChoice::SERVICE,
        producer: StageId::SimDriver,
    },
    Forwarded {
        service: SensorFrame::SERVICE,
        producer: StageId::SimDriver,
    },
    Forwarded {
        service: HumanFix::SERVICE,
        producer: StageId::Perception,
    },
    Forwarded {
        service: Forecast::SERVICE,
        producer: StageId::Prediction,
    },
    Forwarded {
        service: Command::SERVICE,
        producer: StageId::Planner,
    },
    Forwarded {
        service: PlannerStatus::SERVICE,
        producer: StageId::Planner,
    },
    Forwarded {
        service: Alert::SERVICE,
        producer: StageId::Supervisor,
    },
    Forwarded {
        service: GuidePath::SERVICE,
        producer: StageId::Supervisor,
    },
    Forwarded {
        service: Directive::SERVICE,
        producer: StageId::Supervisor,
    },
];

pub fn forwarded(service: &str) -> Option<Forwarded> {
    FORWARDED.iter().copied().find(|f| f.service == service)
}

/// The bytes of `t` that carry data.
fn used_bytes<T: Message>(t: &T) -> &[u8] {
    // SAFETY: `T: Message` is a `#[repr(C)]` of plain numbers; reading
    // its bytes is reading initialised memory (see `Message`).
    let all = unsafe {
        core::slice::from_raw_parts((t as *const T).cast::<u8>(), core::mem::size_of::<T>())
    };
    &all[..t.used_len().min(all.len())]
}

/// A local service the bridge sends on: its subscriber and listener.
pub trait Tap {
    fn service(&self) -> &'static str;
    fn listener(&self) -> &Listener<Svc>;
    /// Encodes every waiting sample into a buffer of its own (the link
    /// takes it over) and hands it to `send`; returns how many.
    fn drain(&self, send: &mut dyn FnMut(Vec<u8>, &Header)) -> Result<usize, IpcError>;
}

impl<T: Message> Tap for In<T> {
    fn service(&self) -> &'static str {
        T::SERVICE
    }

    fn listener(&self) -> &Listener<Svc> {
        In::listener(self)
    }

    fn drain(&self, send: &mut dyn FnMut(Vec<u8>, &Header)) -> Result<usize, IpcError> {
        self.drain_events();
        let mut n = 0;
        while let Some(s) = self.receive()? {
            let t = s.payload();
            let bytes = used_bytes(t);
            let h = WireHeader {
                layout_version: LAYOUT_VERSION,
                type_size: core::mem::size_of::<T>() as u32,
                payload_len: bytes.len() as u32,
                sent_ns: tandem_pipeline::monotonic_ns(),
            };
            let mut buf = Vec::with_capacity(wire::HEADER_LEN + bytes.len());
            wire::encode(&h, bytes, &mut buf);
            send(buf, t.header());
            n += 1;
        }
        Ok(n)
    }
}

/// Why a sample from the link was not republished.
#[derive(Debug, thiserror::Error)]
pub enum SinkError {
    #[error(transparent)]
    Wire(#[from] WireError),
    #[error(transparent)]
    Ipc(#[from] IpcError),
}

/// A local service the bridge republishes samples from the link on.
pub trait Sink {
    fn service(&self) -> &'static str;
    /// Checks `bytes` (header and sample) and publishes the sample;
    /// returns its wire header.
    fn publish(&self, bytes: &[u8]) -> Result<WireHeader, SinkError>;
}

impl<T: Message> Sink for Out<T> {
    fn service(&self) -> &'static str {
        T::SERVICE
    }

    fn publish(&self, bytes: &[u8]) -> Result<WireHeader, SinkError> {
        let (h, payload) = wire::decode(bytes, core::mem::size_of::<T>())?;
        Out::publish(self, |t| {
            // SAFETY: as in `used_bytes`; any bytes make a valid `T`, and
            // `decode` checked the payload fits (the rest of the chunk
            // keeps what it held, which for a forecast is beyond `m · h`).
            let dst = unsafe {
                core::slice::from_raw_parts_mut(
                    (t as *mut T).cast::<u8>(),
                    core::mem::size_of::<T>(),
                )
            };
            dst[..payload.len()].copy_from_slice(payload);
        })?;
        Ok(h)
    }
}

/// A tap on `service` (the recorder's deep buffer, so a burst is not lost).
pub fn open_tap(node: &StageNode, service: &str) -> Result<Box<dyn Tap>, IpcError> {
    Ok(match service {
        "sensor_frame" => Box::new(In::<SensorFrame>::tap(node)?),
        "human_choice" => Box::new(In::<HumanChoice>::tap(node)?),
        "human_fix" => Box::new(In::<HumanFix>::tap(node)?),
        "forecast" => Box::new(In::<Forecast>::tap(node)?),
        "command" => Box::new(In::<Command>::tap(node)?),
        "planner_status" => Box::new(In::<PlannerStatus>::tap(node)?),
        "directive" => Box::new(In::<Directive>::tap(node)?),
        "alert" => Box::new(In::<Alert>::tap(node)?),
        "guide_path" => Box::new(In::<GuidePath>::tap(node)?),
        other => {
            return Err(IpcError::Port(format!(
                "'{other}' is not a forwarded service"
            )))
        }
    })
}

/// A publisher on `service` for the samples of another host.
pub fn open_sink(node: &StageNode, service: &str) -> Result<Box<dyn Sink>, IpcError> {
    Ok(match service {
        "sensor_frame" => Box::new(Out::<SensorFrame>::new(node)?),
        "human_choice" => Box::new(Out::<HumanChoice>::new(node)?),
        "human_fix" => Box::new(Out::<HumanFix>::new(node)?),
        "forecast" => Box::new(Out::<Forecast>::new(node)?),
        "command" => Box::new(Out::<Command>::new(node)?),
        "planner_status" => Box::new(Out::<PlannerStatus>::new(node)?),
        "directive" => Box::new(Out::<Directive>::new(node)?),
        "alert" => Box::new(Out::<Alert>::new(node)?),
        "guide_path" => Box::new(Out::<GuidePath>::new(node)?),
        other => {
            return Err(IpcError::Port(format!(
                "'{other}' is not a forwarded service"
            )))
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use tandem_pipeline::RunContext;

    #[test]
    fn every_forwarded_service_has_ports() {
        let ctx = RunContext::new(&format!("fwd-{}", std::process::id())).unwrap();
        let node = ctx.node(StageId::Aux, "fwd").unwrap();
        for f in FORWARDED {
            assert_eq!(open_tap(&node, f.service).unwrap().service(), f.service);
            assert_eq!(open_sink(&node, f.service).unwrap().service(), f.service);
        }
        assert!(open_tap(&node, "health").is_err());
        assert!(forwarded("control").is_none());
    }

    #[test]
    fn a_forecast_crosses_with_its_used_particles_only() {
        let a = RunContext::new(&format!("fca-{}", std::process::id())).unwrap();
        let b = RunContext::new(&format!("fcb-{}", std::process::id())).unwrap();
        let (na, nb) = (
            a.node(StageId::Aux, "a").unwrap(),
            b.node(StageId::Aux, "b").unwrap(),
        );
        let producer = Out::<Forecast>::new(&na).unwrap();
        let tap = open_tap(&na, "forecast").unwrap();
        let sink = open_sink(&nb, "forecast").unwrap();
        let consumer = In::<Forecast>::new(&nb).unwrap();
        producer
            .publish(|f| {
                f.header.seq = 42;
                (f.m, f.h) = (3, 2);
                f.particles[5] = [1.5, -2.5];
                f.particles[6] = [9.0, 9.0];
            })
            .unwrap();
        let mut sent = Vec::new();
        tap.drain(&mut |bytes, h| {
            assert_eq!(h.seq, 42);
            sent.push(bytes);
        })
        .unwrap();
        assert_eq!(sent.len(), 1);
        let tube = core::mem::offset_of!(Forecast, particles);
        assert_eq!(sent[0].len(), wire::HEADER_LEN + tube + 6 * 8);
        sink.publish(&sent[0]).unwrap();
        let got = consumer.receive().unwrap().expect("republished");
        let f = got.payload();
        assert_eq!((f.header.seq, f.m, f.h), (42, 3, 2));
        assert_eq!(f.particles[5], [1.5, -2.5]);
        // Past m · h nothing crossed.
        assert_eq!(f.particles[6], [0.0, 0.0]);
    }
}
