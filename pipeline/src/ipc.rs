//! iceoryx2 plumbing: one run's isolated namespace, nodes, and every
//! service opened through one function with one set of settings (see
//! notes/iceoryx2-0.10.md: the creator fixes the settings, later openers
//! must ask for no more).
//!
//! Each topic is a publish-subscribe service plus a companion event service
//! `<topic>.wake`: publishing sends the sample, then notifies, so a waiting
//! stage sleeps in a WaitSet until its input arrives (one wake-up per hop).

use crate::messages::{Message, StageId};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use std::marker::PhantomData;

pub type Svc = ipc::Service;

/// The iceoryx2 node a stage process opens its services on.
pub type StageNode = Node<Svc>;

/// Errors of the IPC layer; each names the service or run concerned.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    #[error(
        "service '{service}' exists with another payload layout (type, size or alignment): \
         this process was built against a different tandem message layout; rebuild every \
         process from one tree"
    )]
    IncompatibleLayout { service: String },
    #[error("service '{service}': {what}")]
    Service { service: String, what: String },
    #[error("node '{node}' could not be created: {what} (is /dev/shm present and writable?)")]
    Node { node: String, what: String },
    #[error("run id '{0}' is invalid: use 1-24 characters of [a-z0-9-]")]
    BadRunId(String),
    #[error("{0}")]
    Port(String),
}

/// One run's namespace. Every resource of a run carries its id in the
/// iceoryx2 file prefix, so two runs (or parallel tests) never see each
/// other's services.
#[derive(Clone, Debug)]
pub struct RunContext {
    pub run_id: String,
    pub config: iceoryx2::config::Config,
}

impl RunContext {
    pub fn new(run_id: &str) -> Result<Self, IpcError> {
        let ok = !run_id.is_empty()
            && run_id.len() <= 24
            && run_id
                .bytes()
                .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-');
        if !ok {
            return Err(IpcError::BadRunId(run_id.to_string()));
        }
        // iceoryx2 warns on stderr about resources another process already
        // cleaned (normal after a crash and restart); tandem reports what
        // matters itself. A process whose log is routed into tracing sets
        // the level from its filter instead (`logging::init`).
        if !crate::logging::iceoryx2_routed() {
            iceoryx2::prelude::set_log_level(LogLevel::Error);
        }
        let mut config = iceoryx2::config::Config::default();
        config.global.prefix = FileName::new(Self::prefix_of(run_id).as_bytes())
            .map_err(|_| IpcError::BadRunId(run_id.to_string()))?;
        Ok(Self {
            run_id: run_id.to_string(),
            config,
        })
    }

    /// The iceoryx2 file prefix of a run (`/dev/shm/<prefix>*`).
    pub fn prefix_of(run_id: &str) -> String {
        format!("tandem_{run_id}_")
    }

    /// Creates this process's node, named `tandem/<stage>` (plus a suffix
    /// for shadows), so `iox2 node list` shows who is who.
    pub fn node(&self, stage: StageId, suffix: &str) -> Result<Node<Svc>, IpcError> {
        let name = if suffix.is_empty() {
            format!("tandem/{}", stage.name())
        } else {
            format!("tandem/{}/{suffix}", stage.name())
        };
        let node_name = NodeName::new(&name).map_err(|e| IpcError::Node {
            node: name.clone(),
            what: format!("{e:?}"),
        })?;
        NodeBuilder::new()
            .name(&node_name)
            .config(&self.config)
            // The stage loop polls its own stop flag (see `signals`), so a
            // blocked wait, a busy poll and the launcher behave alike.
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Svc>()
            .map_err(|e| IpcError::Node {
                node: name,
                what: format!("{e:?}"),
            })
    }
}

/// The settings of every service. Forecast samples are 1.3 MB, so their
/// service gets fewer subscribers and a shorter buffer.
struct Settings {
    max_publishers: usize,
    max_subscribers: usize,
    /// A stage's subscriber buffer (stages take the newest sample).
    buffer: usize,
    /// The deepest buffer a subscriber may ask for: a tap that records
    /// every sample ([`In::tap`]) gets this many.
    tap_buffer: usize,
    history: usize,
    borrowed: usize,
}

fn settings_of<T: Message>() -> Settings {
    if T::SERVICE == crate::messages::Forecast::SERVICE {
        // A process that joins maps every chunk of the publisher's data
        // segment: keep it small.
        Settings {
            max_publishers: 3,
            // The planner, a swap's replacement, the old planner still
            // retiring while the next swap starts, and the recorder.
            max_subscribers: 4,
            buffer: 1,
            // The recorder's tap: in lockstep it is at most one frame
            // behind (the sim-driver waits for its mark); in realtime two
            // slots are 20 ms of slack at 50 Hz. Each slot costs 1.3 MB
            // per subscriber and publisher.
            tap_buffer: 2,
            history: 0,
            borrowed: 1,
        }
    } else if T::SERVICE == crate::messages::Health::SERVICE {
        // Every process of a run publishes its health here.
        Settings {
            max_publishers: 24,
            max_subscribers: 8,
            buffer: 32,
            tap_buffer: 32,
            history: 0,
            borrowed: 2,
        }
    } else {
        Settings {
            // old + replacement during a swap, plus a test injector
            max_publishers: 4,
            max_subscribers: 16,
            buffer: 4,
            tap_buffer: 4,
            history: 1,
            borrowed: 2,
        }
    }
}

const MAX_NODES: usize = 32;

fn service_name(topic: &str) -> Result<ServiceName, IpcError> {
    ServiceName::new(&format!("tandem/{topic}")).map_err(|e| IpcError::Service {
        service: topic.to_string(),
        what: format!("bad name: {e:?}"),
    })
}

fn open_pubsub<T: Message>(
    node: &Node<Svc>,
) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, T, ()>, IpcError> {
    let s = settings_of::<T>();
    node.service_builder(&service_name(T::SERVICE)?)
        .publish_subscribe::<T>()
        .max_publishers(s.max_publishers)
        .max_subscribers(s.max_subscribers)
        .subscriber_max_buffer_size(s.tap_buffer)
        .history_size(s.history)
        .subscriber_max_borrowed_samples(s.borrowed)
        .enable_safe_overflow(true)
        .max_nodes(MAX_NODES)
        .open_or_create()
        .map_err(|e| match e {
            PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
                PublishSubscribeOpenError::IncompatibleTypes,
            ) => IpcError::IncompatibleLayout {
                service: T::SERVICE.to_string(),
            },
            other => IpcError::Service {
                service: T::SERVICE.to_string(),
                what: format!("{other:?}"),
            },
        })
}

fn open_event(
    node: &Node<Svc>,
    topic: &str,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<Svc>, IpcError> {
    node.service_builder(&service_name(&format!("{topic}.wake"))?)
        .event()
        .max_notifiers(8)
        .max_listeners(16)
        .max_nodes(MAX_NODES)
        .open_or_create()
        .map_err(|e| IpcError::Service {
            service: format!("{topic}.wake"),
            what: format!("{e:?}"),
        })
}

/// Publishes `T` samples written in place, then wakes the subscribers.
pub struct Out<T: Message> {
    publisher: Publisher<Svc, T, ()>,
    notifier: Notifier<Svc>,
}

impl<T: Message> Out<T> {
    pub fn new(node: &Node<Svc>) -> Result<Self, IpcError> {
        let pubsub = open_pubsub::<T>(node)?;
        let publisher = pubsub
            .publisher_builder()
            .max_loaned_samples(2)
            .create()
            .map_err(|e| IpcError::Port(format!("publisher on '{}': {e:?}", T::SERVICE)))?;
        let notifier = open_event(node, T::SERVICE)?
            .notifier_builder()
            .create()
            .map_err(|e| IpcError::Port(format!("notifier on '{}': {e:?}", T::SERVICE)))?;
        Ok(Self {
            publisher,
            notifier,
        })
    }

    /// Loans a sample, lets `write` fill it in place, sends and notifies.
    /// `write` sees the chunk's previous contents (never uninitialised
    /// memory: see [`Message`]) and must set every field it means to send.
    pub fn publish(&self, write: impl FnOnce(&mut T)) -> Result<(), IpcError> {
        let mut sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| IpcError::Port(format!("loan on '{}': {e:?}", T::SERVICE)))?;
        // SAFETY: `T: Message` is plain numbers for which every bit pattern
        // is valid, and the chunk lives in a shared-memory segment that the
        // OS zero-filled when it was created and that only ever held `T`s
        // since; so the memory always holds a valid `T`.
        let payload = unsafe { &mut *sample.payload_mut().as_mut_ptr() };
        write(payload);
        let sample = unsafe { sample.assume_init() };
        sample
            .send()
            .map_err(|e| IpcError::Port(format!("send on '{}': {e:?}", T::SERVICE)))?;
        self.notify()
    }

    /// Wakes subscribers without a new sample.
    pub fn notify(&self) -> Result<(), IpcError> {
        self.notifier
            .notify()
            .map(|_| ())
            .map_err(|e| IpcError::Port(format!("notify on '{}': {e:?}", T::SERVICE)))
    }
}

/// Receives `T` samples; its listener is what a stage waits on.
pub struct In<T: Message> {
    subscriber: Subscriber<Svc, T, ()>,
    listener: Listener<Svc>,
    _t: PhantomData<T>,
}

pub type Received<T> = Sample<Svc, T, ()>;

impl<T: Message> In<T> {
    /// A stage's subscriber: the service's stage buffer.
    pub fn new(node: &Node<Svc>) -> Result<Self, IpcError> {
        Self::with_buffer(node, settings_of::<T>().buffer)
    }

    /// A subscriber that records every sample (the recorder): the deepest
    /// buffer the service allows, so it loses samples only when it falls
    /// that many behind.
    pub fn tap(node: &Node<Svc>) -> Result<Self, IpcError> {
        Self::with_buffer(node, settings_of::<T>().tap_buffer)
    }

    fn with_buffer(node: &Node<Svc>, buffer: usize) -> Result<Self, IpcError> {
        let pubsub = open_pubsub::<T>(node)?;
        let subscriber = pubsub
            .subscriber_builder()
            .buffer_size(buffer)
            .create()
            .map_err(|e| IpcError::Port(format!("subscriber on '{}': {e:?}", T::SERVICE)))?;
        let listener = open_event(node, T::SERVICE)?
            .listener_builder()
            .create()
            .map_err(|e| IpcError::Port(format!("listener on '{}': {e:?}", T::SERVICE)))?;
        Ok(Self {
            subscriber,
            listener,
            _t: PhantomData,
        })
    }

    pub fn listener(&self) -> &Listener<Svc> {
        &self.listener
    }

    /// Consumes pending wake-ups (so a WaitSet does not spin).
    pub fn drain_events(&self) {
        let _ = self.listener.try_wait(|_| {});
    }

    /// Next sample in order, if any.
    pub fn receive(&self) -> Result<Option<Received<T>>, IpcError> {
        self.subscriber
            .receive()
            .map_err(|e| IpcError::Port(format!("receive on '{}': {e:?}", T::SERVICE)))
    }

    /// True when a sample is waiting.
    pub fn has_samples(&self) -> Result<bool, IpcError> {
        self.subscriber
            .has_samples()
            .map_err(|e| IpcError::Port(format!("has_samples on '{}': {e:?}", T::SERVICE)))
    }

    /// Newest sample accepted by `guard`; older ones are released. Returns
    /// the sample and how many were dropped by the guard.
    pub fn newest(
        &self,
        guard: &mut crate::runtime::SeqGuard,
    ) -> Result<(Option<Received<T>>, u64), IpcError> {
        let mut newest = None;
        let mut dropped = 0;
        while let Some(s) = self.receive()? {
            if guard.accept(Message::header(s.payload())).is_ok() {
                newest = Some(s);
            } else {
                dropped += 1;
            }
        }
        Ok((newest, dropped))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::{Header, SensorFrame};

    /// What a process built against another `SensorFrame` layout would
    /// bring: same service, same type name (keep it equal to the real one's
    /// at the current `LAYOUT_VERSION`), different size.
    #[repr(C)]
    #[derive(Clone, Copy, Debug, iceoryx2::prelude::ZeroCopySend)]
    #[type_name("tandem::SensorFrame::v3")]
    struct OtherSensorFrame {
        header: Header,
        extra: [u64; 3],
    }

    unsafe impl Message for OtherSensorFrame {
        const SERVICE: &'static str = SensorFrame::SERVICE;
        fn header(&self) -> &Header {
            &self.header
        }
        fn header_mut(&mut self) -> &mut Header {
            &mut self.header
        }
    }

    #[test]
    fn a_publisher_with_another_layout_is_refused_with_the_service_name() {
        let ctx = RunContext::new(&format!("layout-{}", std::process::id())).unwrap();
        let node = ctx.node(StageId::Aux, "a").unwrap();
        let _ours = Out::<SensorFrame>::new(&node).unwrap();
        let other = Out::<OtherSensorFrame>::new(&node);
        let e = other.err().expect("the other layout must be refused");
        assert!(matches!(e, IpcError::IncompatibleLayout { .. }), "{e}");
        assert!(e.to_string().contains("sensor_frame"), "{e}");
    }

    #[test]
    fn bad_run_ids_are_refused() {
        for id in ["", "UPPER", "has space", "a/b", &"x".repeat(40)] {
            assert!(RunContext::new(id).is_err(), "{id:?}");
        }
    }

    #[test]
    fn a_sample_written_in_place_arrives_whole() {
        let ctx = RunContext::new(&format!("inplace-{}", std::process::id())).unwrap();
        let node = ctx.node(StageId::Aux, "b").unwrap();
        let out = Out::<crate::messages::Forecast>::new(&node).unwrap();
        let inp = In::<crate::messages::Forecast>::new(&node).unwrap();
        out.publish(|f| {
            f.header.seq = 7;
            f.m = 4096;
            f.h = 40;
            f.particles[4096 * 40 - 1] = [1.5, -2.5];
        })
        .unwrap();
        let s = inp.receive().unwrap().expect("sample");
        assert_eq!(s.payload().header.seq, 7);
        assert_eq!(s.payload().particles[4096 * 40 - 1], [1.5, -2.5]);
    }
}
