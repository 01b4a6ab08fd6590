//! Publishing over iceoryx2 shared memory.
//!
//! Each camera has a publish-subscribe service `<prefix>/cam/<id>/mjpeg`
//! carrying a [`FrameHeader`] user header and a `[u8]` payload (the MJPEG
//! bytes), and an event service of the same name on which the publisher
//! notifies after every sample, so that subscribers wake at once instead of
//! polling. Services are sized explicitly ([`ServiceSizing`]) and created for
//! the worst case up front; [`check_shm_space`] refuses to start when
//! `/dev/shm` cannot hold them, instead of a SIGBUS later.
//!
//! Drop policy: subscriber buffers use iceoryx2's safe overflow, so a slow
//! subscriber loses its *oldest* unread samples (it sees a sequence gap) and
//! the publisher never waits. A publisher whose loans are exhausted reports
//! [`PublishError::Loan`]; the capture thread counts that frame as dropped.
//!
//! ```
//! use gaitrig_capture::publish::{service_name, ServiceSizing};
//! assert_eq!(service_name("gaitrig", "cam3"), "gaitrig/cam/cam3/mjpeg");
//! let s = ServiceSizing { max_payload_bytes: 1 << 20, max_subscribers: 4, subscriber_buffer: 8, subscriber_max_borrowed: 2 };
//! assert_eq!(s.publisher_slots(), 4 * (8 + 2) + 2);
//! ```

pub mod monitor;

use gaitrig_core::frame::FrameHeader;
use gaitrig_core::frame::FrameMeta;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Samples a publisher may hold on loan at once (the capture thread needs one).
pub const MAX_LOANS: usize = 2;

/// The service name of a camera's raw MJPEG stream.
pub fn service_name(prefix: &str, camera_id: &str) -> String {
    format!("{prefix}/cam/{camera_id}/mjpeg")
}

/// Errors of publishing and subscribing. Each names the service.
#[derive(Debug, thiserror::Error)]
pub enum PublishError {
    /// Creating the node, service or port failed.
    #[error("cannot set up shared-memory service: {source}: {service}")]
    Setup {
        /// iceoryx2's error.
        source: BoxError,
        /// The service name.
        service: String,
    },
    /// A thread of a subscriber could not start (or ended by a panic).
    #[error("{what}: {service}")]
    Thread {
        /// What happened.
        what: &'static str,
        /// The services it was for.
        service: String,
    },
    /// A subscriber thread could not be spawned.
    #[error("cannot spawn a subscriber thread: {source}: {service}")]
    Spawn {
        /// The OS error.
        source: std::io::Error,
        /// The services it was for.
        service: String,
    },
    /// No sample could be loaned (all slots in use).
    #[error("no free shared-memory sample ({source}): {service}")]
    Loan {
        /// iceoryx2's error.
        source: iceoryx2::port::LoanError,
        /// The service name.
        service: String,
    },
    /// The payload is larger than a sample holds.
    #[error("frame of {len} bytes exceeds publish.max_payload_bytes = {max}: {service}")]
    TooLarge {
        /// Payload length.
        len: usize,
        /// Configured maximum.
        max: usize,
        /// The service name.
        service: String,
    },
    /// Sending or receiving failed.
    #[error("shared-memory transfer failed ({source}): {service}")]
    Transfer {
        /// iceoryx2's error.
        source: BoxError,
        /// The service name.
        service: String,
    },
    /// Not enough free space in the shared-memory filesystem.
    #[error(
        "shared memory too small: the services need {needed_mib} MiB but only {free_mib} MiB are free; \
         enlarge the tmpfs (e.g. `mount -o remount,size=2G /dev/shm`) or lower publish.max_payload_bytes, \
         publish.max_subscribers or publish.subscriber_buffer: {path}"
    )]
    ShmSpace {
        /// Needed MiB.
        needed_mib: u64,
        /// Free MiB.
        free_mib: u64,
        /// The filesystem checked.
        path: PathBuf,
    },
    /// The shared-memory filesystem could not be inspected.
    #[error("cannot inspect shared-memory filesystem ({source}): {path}")]
    ShmStat {
        /// The OS error.
        source: nix::Error,
        /// The filesystem checked.
        path: PathBuf,
    },
}

/// Explicit sizes of a camera service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServiceSizing {
    /// Largest payload, bytes.
    pub max_payload_bytes: usize,
    /// Most subscribers.
    pub max_subscribers: usize,
    /// Buffered samples per subscriber.
    pub subscriber_buffer: usize,
    /// Samples a subscriber may hold at once.
    pub subscriber_max_borrowed: usize,
}

impl ServiceSizing {
    /// From the `[publish]` section.
    pub fn from_config(p: &gaitrig_core::config::PublishSection) -> ServiceSizing {
        ServiceSizing {
            max_payload_bytes: p.max_payload_bytes,
            max_subscribers: p.max_subscribers,
            subscriber_buffer: p.subscriber_buffer,
            subscriber_max_borrowed: p.subscriber_max_borrowed,
        }
    }

    /// Sample slots the publisher preallocates: subscribers x (buffer +
    /// borrowed) + history (0) + loans.
    pub fn publisher_slots(&self) -> usize {
        self.max_subscribers * (self.subscriber_buffer + self.subscriber_max_borrowed) + MAX_LOANS
    }

    /// Shared memory one camera service needs in the worst case, bytes
    /// (slots x (payload + header), plus 1% and 64 KiB for management data).
    pub fn bytes(&self) -> u64 {
        let slot = (self.max_payload_bytes + std::mem::size_of::<FrameHeader>() + 64) as u64;
        let data = self.publisher_slots() as u64 * slot;
        data + data / 100 + 64 * 1024
    }
}

/// Checks that the shared-memory filesystem at `path` has room for `needed` bytes.
pub fn check_shm_space(path: &Path, needed: u64) -> Result<(), PublishError> {
    let st = nix::sys::statvfs::statvfs(path)
        .map_err(|source| PublishError::ShmStat { source, path: path.to_path_buf() })?;
    let free = st.blocks_available() as u64 * st.fragment_size() as u64;
    if free < needed {
        return Err(PublishError::ShmSpace {
            needed_mib: needed.div_ceil(1 << 20),
            free_mib: free >> 20,
            path: path.to_path_buf(),
        });
    }
    Ok(())
}

/// Any error, boxed, kept as the source of a [`PublishError`].
pub type BoxError = Box<dyn std::error::Error + Send + Sync + 'static>;

fn setup_err<E: std::error::Error + Send + Sync + 'static>(service: &str) -> impl Fn(E) -> PublishError + use<E> {
    let service = service.to_string();
    move |e| PublishError::Setup { source: Box::new(e), service: service.clone() }
}

fn transfer(service: &str, e: impl std::error::Error + Send + Sync + 'static) -> PublishError {
    PublishError::Transfer { source: Box::new(e), service: service.to_string() }
}

/// Keeps iceoryx2's own logger to errors (it warns on stderr when no
/// iceoryx2 config file exists, which is the normal case here).
pub fn quiet_iceoryx2() {
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
}

/// Creates an iceoryx2 node for this thread.
pub fn node(name: &str) -> Result<Node<ipc::Service>, PublishError> {
    let node_name = NodeName::new(name).map_err(setup_err(name))?;
    NodeBuilder::new().name(&node_name).create::<ipc::Service>().map_err(setup_err(name))
}

/// The publisher of one camera's MJPEG stream. Create it on the thread that uses it.
#[derive(Debug)]
pub struct CameraPublisher {
    publisher: Publisher<ipc::Service, [u8], FrameHeader>,
    notifier: Notifier<ipc::Service>,
    template: FrameHeader,
    service: String,
    max_payload: usize,
}

impl CameraPublisher {
    /// Opens or creates the camera's services and a publisher.
    pub fn new(
        node: &Node<ipc::Service>,
        prefix: &str,
        camera_id: &str,
        camera_index: u16,
        sizing: ServiceSizing,
    ) -> Result<CameraPublisher, PublishError> {
        let service = service_name(prefix, camera_id);
        let name = ServiceName::new(&service).map_err(setup_err(&service))?;
        let pubsub = node
            .service_builder(&name)
            .publish_subscribe::<[u8]>()
            .user_header::<FrameHeader>()
            .max_publishers(1)
            .max_subscribers(sizing.max_subscribers)
            .subscriber_max_buffer_size(sizing.subscriber_buffer)
            .subscriber_max_borrowed_samples(sizing.subscriber_max_borrowed)
            .history_size(0)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(setup_err(&service))?;
        let publisher = pubsub
            .publisher_builder()
            .initial_max_slice_len(sizing.max_payload_bytes)
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(MAX_LOANS)
            .backpressure_strategy(iceoryx2::port::backpressure_strategy::BackpressureStrategy::DiscardData)
            .create()
            .map_err(setup_err(&service))?;
        let event = node.service_builder(&name).event().open_or_create().map_err(setup_err(&service))?;
        let notifier = event.notifier_builder().create().map_err(setup_err(&service))?;
        Ok(CameraPublisher {
            publisher,
            notifier,
            template: FrameHeader::new(camera_id, camera_index),
            service,
            max_payload: sizing.max_payload_bytes,
        })
    }

    /// The service name.
    pub fn service(&self) -> &str {
        &self.service
    }

    /// Publishes one frame: loans a sample, writes the header and copies the
    /// payload into it (the one copy), sends, and wakes subscribers. `ready`
    /// is when the capture thread had the frame in hand; it becomes the
    /// header's `publish_mono_ns`, so a subscriber measures the whole path.
    /// Returns the header as sent.
    pub fn publish(
        &self,
        meta: &FrameMeta,
        lost_before: u32,
        realtime_offset_ns: i64,
        data: &[u8],
        ready: gaitrig_core::clock::MonoNs,
    ) -> Result<FrameHeader, PublishError> {
        if data.len() > self.max_payload {
            return Err(PublishError::TooLarge {
                len: data.len(),
                max: self.max_payload,
                service: self.service.clone(),
            });
        }
        let mut sample = self
            .publisher
            .loan_slice_uninit(data.len())
            .map_err(|source| PublishError::Loan { source, service: self.service.clone() })?;
        let mut h = self.template;
        h.sequence = meta.sequence;
        h.capture_mono_ns = meta.capture.0;
        h.capture_realtime_ns = (meta.capture.0 as i64).saturating_add(realtime_offset_ns);
        h.width = meta.width;
        h.height = meta.height;
        h.fourcc = meta.fourcc;
        h.payload_len = data.len() as u32;
        h.flags = meta.flags;
        h.lost_before = lost_before;
        h.publish_mono_ns = ready.0;
        *sample.user_header_mut() = h;
        let sample = sample.write_from_slice(data);
        sample.send().map_err(|e| transfer(&self.service, e))?;
        self.notifier.notify().map_err(|e| transfer(&self.service, e))?;
        Ok(h)
    }
}

/// A subscriber to one camera's MJPEG stream, for clients and tests.
#[derive(Debug)]
pub struct CameraSubscriber {
    subscriber: Subscriber<ipc::Service, [u8], FrameHeader>,
    listener: Listener<ipc::Service>,
    service: String,
}

/// A received frame sample (borrowed from shared memory until dropped).
pub type FrameSample = Sample<ipc::Service, [u8], FrameHeader>;

impl CameraSubscriber {
    /// Opens the camera's services (they must exist: the daemon creates them).
    pub fn open(
        node: &Node<ipc::Service>,
        prefix: &str,
        camera_id: &str,
        buffer: usize,
    ) -> Result<CameraSubscriber, PublishError> {
        let service = service_name(prefix, camera_id);
        let name = ServiceName::new(&service).map_err(setup_err(&service))?;
        let pubsub = node
            .service_builder(&name)
            .publish_subscribe::<[u8]>()
            .user_header::<FrameHeader>()
            .open()
            .map_err(setup_err(&service))?;
        let subscriber = pubsub.subscriber_builder().buffer_size(buffer).create().map_err(setup_err(&service))?;
        let event = node.service_builder(&name).event().open_or_create().map_err(setup_err(&service))?;
        let listener = event.listener_builder().create().map_err(setup_err(&service))?;
        Ok(CameraSubscriber { subscriber, listener, service })
    }

    /// Waits up to `timeout` for a notification (returns early when samples
    /// are already waiting).
    pub fn wait(&self, timeout: Duration) -> Result<(), PublishError> {
        if self.subscriber.has_samples().unwrap_or(false) {
            return Ok(());
        }
        self.listener.timed_wait(|_| {}, timeout).map(|_| ()).map_err(|e| transfer(&self.service, e))
    }

    /// Takes the next sample, if any.
    pub fn receive(&self) -> Result<Option<FrameSample>, PublishError> {
        self.subscriber.receive().map_err(|e| transfer(&self.service, e))
    }

    /// The service name.
    pub fn service(&self) -> &str {
        &self.service
    }
}
