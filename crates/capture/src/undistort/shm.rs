//! Undistorted images over iceoryx2: one service per camera,
//! `<prefix>/cam/<id>/image`, user header [`ImageHeader`], payload `[u8]`
//! (the planes), plus an event service of the same name to wake
//! subscribers. The image is written by the remap kernels straight into the
//! loaned sample. Sizing: images are large (4 MB at 1080p 4:2:2), so image
//! services keep few samples: each subscriber buffers
//! [`IMAGE_SUBSCRIBER_BUFFER`] and may borrow [`IMAGE_SUBSCRIBER_BORROWED`].

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;

use super::pool::{ImageSink, PoolCamera, PoolError};
use gaitrig_core::image::ImageHeader;

/// Samples each image subscriber buffers.
pub const IMAGE_SUBSCRIBER_BUFFER: usize = 2;
/// Samples each image subscriber may hold.
pub const IMAGE_SUBSCRIBER_BORROWED: usize = 2;

/// The service name of a camera's undistorted images.
pub fn image_service_name(prefix: &str, camera_id: &str) -> String {
    format!("{prefix}/cam/{camera_id}/image")
}

/// Shared memory one camera's image service needs, bytes.
pub fn image_service_bytes(width: usize, height: usize, max_subscribers: usize) -> u64 {
    let slots = max_subscribers * (IMAGE_SUBSCRIBER_BUFFER + IMAGE_SUBSCRIBER_BORROWED) + 1;
    let slot = (width * height * 2 + std::mem::size_of::<ImageHeader>() + 64) as u64;
    let data = slots as u64 * slot;
    data + data / 100 + 64 * 1024
}

struct Port {
    publisher: Publisher<ipc::Service, [u8], ImageHeader>,
    notifier: iceoryx2::port::notifier::Notifier<ipc::Service>,
    service: String,
}

/// A worker's publishers, one per camera it handles.
pub struct ShmImageSink {
    _node: Node<ipc::Service>,
    ports: Vec<Option<Port>>,
}

impl std::fmt::Debug for ShmImageSink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ShmImageSink").field("ports", &self.ports.iter().filter(|p| p.is_some()).count()).finish()
    }
}

impl ShmImageSink {
    /// Creates the services and publishers of `mine` (indices into `cameras`).
    pub fn new(
        prefix: &str,
        worker: usize,
        cameras: &[PoolCamera],
        mine: &[usize],
        max_subscribers: usize,
    ) -> Result<ShmImageSink, PoolError> {
        let err = |camera: &str, e: Box<dyn std::error::Error + Send + Sync>| PoolError::Sink {
            camera: camera.to_string(),
            source: e,
        };
        let node_name = NodeName::new(&format!("gaitd-undist-{worker}")).map_err(|e| err("-", Box::new(e)))?;
        let node = NodeBuilder::new().name(&node_name).create::<ipc::Service>().map_err(|e| err("-", Box::new(e)))?;
        let mut ports: Vec<Option<Port>> = (0..cameras.len()).map(|_| None).collect();
        for &c in mine {
            let cam = &cameras[c];
            let service = image_service_name(prefix, &cam.id);
            let name = ServiceName::new(&service).map_err(|e| err(&cam.id, Box::new(e)))?;
            let (w, h) = (cam.intrinsics.width as usize, cam.intrinsics.height as usize);
            let pubsub = node
                .service_builder(&name)
                .publish_subscribe::<[u8]>()
                .user_header::<ImageHeader>()
                .max_publishers(1)
                .max_subscribers(max_subscribers.max(1))
                .subscriber_max_buffer_size(IMAGE_SUBSCRIBER_BUFFER)
                .subscriber_max_borrowed_samples(IMAGE_SUBSCRIBER_BORROWED)
                .history_size(0)
                .enable_safe_overflow(true)
                .open_or_create()
                .map_err(|e| err(&cam.id, Box::new(e)))?;
            let publisher = pubsub
                .publisher_builder()
                // 4:2:2, the larger of the `chroma = "420"` and `"422"`
                // outputs whatever the JPEG's subsampling (4:4:4 frames under
                // `chroma = "source"` would not fit and are counted as output errors).
                .initial_max_slice_len(w * h * 2)
                .allocation_strategy(AllocationStrategy::Static)
                .max_loaned_samples(1)
                .backpressure_strategy(iceoryx2::port::backpressure_strategy::BackpressureStrategy::DiscardData)
                .create()
                .map_err(|e| err(&cam.id, Box::new(e)))?;
            let event = node.service_builder(&name).event().open_or_create().map_err(|e| err(&cam.id, Box::new(e)))?;
            let notifier = event.notifier_builder().create().map_err(|e| err(&cam.id, Box::new(e)))?;
            ports[c] = Some(Port { publisher, notifier, service });
        }
        Ok(ShmImageSink { _node: node, ports })
    }
}

impl ImageSink for ShmImageSink {
    fn send(
        &mut self,
        camera: usize,
        len: usize,
        fill: &mut dyn FnMut(&mut [u8], &mut ImageHeader) -> bool,
    ) -> Result<(), PoolError> {
        let Some(Some(port)) = self.ports.get(camera) else {
            return Err(PoolError::NoPublisher { camera: camera.to_string() });
        };
        let err =
            |e: Box<dyn std::error::Error + Send + Sync>| PoolError::Sink { camera: port.service.clone(), source: e };
        let mut sample = port.publisher.loan_slice_uninit(len).map_err(|e| err(Box::new(e)))?;
        let mut header = ImageHeader::new("", 0);
        let payload = sample.payload_mut();
        // SAFETY: u8 has no invalid values and the shared-memory pages are
        // mapped (initialised by the OS); `fill` writes every byte of the
        // planes it reports, and the sample is sent only if it succeeded.
        let bytes = unsafe { std::slice::from_raw_parts_mut(payload.as_mut_ptr() as *mut u8, payload.len()) };
        if !fill(bytes, &mut header) {
            return Ok(());
        }
        *sample.user_header_mut() = header;
        // SAFETY: see above; every payload byte the header describes was written.
        let sample = unsafe { sample.assume_init() };
        sample.send().map_err(|e| err(Box::new(e)))?;
        port.notifier.notify().map_err(|e| err(Box::new(e)))?;
        Ok(())
    }
}

/// A subscriber to a camera's undistorted images, for clients and tests.
pub struct ImageSubscriber {
    subscriber: Subscriber<ipc::Service, [u8], ImageHeader>,
    service: String,
}

impl std::fmt::Debug for ImageSubscriber {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ImageSubscriber").field("service", &self.service).finish()
    }
}

/// A received image (borrowed from shared memory until dropped).
pub type ImageSample = Sample<ipc::Service, [u8], ImageHeader>;

impl ImageSubscriber {
    /// Opens a camera's image service (the daemon creates it).
    pub fn open(node: &Node<ipc::Service>, prefix: &str, camera_id: &str) -> Result<ImageSubscriber, PoolError> {
        let service = image_service_name(prefix, camera_id);
        let err =
            |e: Box<dyn std::error::Error + Send + Sync>| PoolError::Sink { camera: camera_id.to_string(), source: e };
        let name = ServiceName::new(&service).map_err(|e| err(Box::new(e)))?;
        let pubsub = node
            .service_builder(&name)
            .publish_subscribe::<[u8]>()
            .user_header::<ImageHeader>()
            .open()
            .map_err(|e| err(Box::new(e)))?;
        let subscriber =
            pubsub.subscriber_builder().buffer_size(IMAGE_SUBSCRIBER_BUFFER).create().map_err(|e| err(Box::new(e)))?;
        Ok(ImageSubscriber { subscriber, service })
    }

    /// Takes the next image, if any.
    pub fn receive(&self) -> Result<Option<ImageSample>, PoolError> {
        self.subscriber.receive().map_err(|e| PoolError::Sink { camera: self.service.clone(), source: Box::new(e) })
    }
}
