//! iceoryx2 services of the sync module: `<prefix>/frameset`
//! ([`Frameset`]) and `<prefix>/trigger` ([`TriggerEvent`]), fixed-size
//! `#[repr(C)]` records, each with an event service of the same name that
//! is notified after every sample. Create publishers on the thread that
//! uses them (iceoryx2 ports are not `Send`).
//!
//! Sizing: one publisher; `max_subscribers` subscribers, each buffering
//! `subscriber_buffer` records (the oldest is overwritten when a subscriber
//! lags: safe overflow), no history.

use super::SyncError;
use super::trigger::{TriggerEvent, TriggerSink};
use gaitrig_core::frameset::Frameset;
use gaitrig_core::tap::{FramesetSink, SinkError};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use std::fmt::Debug;
use std::time::Duration;

/// `<prefix>/frameset`.
pub fn frameset_service(prefix: &str) -> String {
    format!("{prefix}/frameset")
}

/// `<prefix>/trigger`.
pub fn trigger_service(prefix: &str) -> String {
    format!("{prefix}/trigger")
}

fn err(service: &str, e: impl std::error::Error + Send + Sync + 'static) -> SyncError {
    SyncError::Publish { service: service.to_string(), source: Box::new(e) }
}

/// Sizes of a record service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RecordSizing {
    /// Most subscribers.
    pub max_subscribers: usize,
    /// Records buffered per subscriber.
    pub subscriber_buffer: usize,
}

impl Default for RecordSizing {
    fn default() -> Self {
        RecordSizing { max_subscribers: 8, subscriber_buffer: 256 }
    }
}

/// A publisher of fixed-size records on one service.
#[derive(Debug)]
pub struct RecordPublisher<T: ZeroCopySend + Debug + Copy + 'static> {
    _node: Node<ipc::Service>,
    publisher: Publisher<ipc::Service, T, ()>,
    notifier: Notifier<ipc::Service>,
    service: String,
}

impl<T: ZeroCopySend + Debug + Copy + 'static> RecordPublisher<T> {
    /// Opens or creates the service and a publisher on it.
    pub fn new(node_name: &str, service: &str, sizing: RecordSizing) -> Result<RecordPublisher<T>, SyncError> {
        let node = crate::publish::node(node_name).map_err(|e| err(service, e))?;
        let name = ServiceName::new(service).map_err(|e| err(service, e))?;
        let pubsub = node
            .service_builder(&name)
            .publish_subscribe::<T>()
            .max_publishers(1)
            .max_subscribers(sizing.max_subscribers)
            .subscriber_max_buffer_size(sizing.subscriber_buffer)
            .history_size(0)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| err(service, e))?;
        let publisher = pubsub.publisher_builder().max_loaned_samples(2).create().map_err(|e| err(service, e))?;
        let event = node.service_builder(&name).event().open_or_create().map_err(|e| err(service, e))?;
        let notifier = event.notifier_builder().create().map_err(|e| err(service, e))?;
        Ok(RecordPublisher { _node: node, publisher, notifier, service: service.to_string() })
    }

    /// Sends one record and wakes subscribers.
    pub fn send(&self, value: &T) -> Result<(), SyncError> {
        self.publisher.send_copy(*value).map_err(|e| err(&self.service, e))?;
        self.notifier.notify().map_err(|e| err(&self.service, e))?;
        Ok(())
    }
}

impl FramesetSink for RecordPublisher<Frameset> {
    fn publish(&mut self, fs: &Frameset) -> Result<(), SinkError> {
        self.send(fs).map_err(|e| SinkError { service: self.service.clone(), source: Box::new(e) })
    }
}

impl TriggerSink for RecordPublisher<TriggerEvent> {
    fn event(&mut self, ev: &TriggerEvent) -> Result<(), SyncError> {
        self.send(ev)
    }
}

/// A subscriber to a record service (clients, `gaitctl sync`, tests).
#[derive(Debug)]
pub struct RecordSubscriber<T: ZeroCopySend + Debug + Copy + 'static> {
    _node: Node<ipc::Service>,
    subscriber: Subscriber<ipc::Service, T, ()>,
    listener: Listener<ipc::Service>,
    service: String,
}

impl<T: ZeroCopySend + Debug + Copy + 'static> RecordSubscriber<T> {
    /// Opens the service (it must exist) with a buffer of `buffer` records.
    pub fn open(node_name: &str, service: &str, buffer: usize) -> Result<RecordSubscriber<T>, SyncError> {
        let node = crate::publish::node(node_name).map_err(|e| err(service, e))?;
        let name = ServiceName::new(service).map_err(|e| err(service, e))?;
        let pubsub = node.service_builder(&name).publish_subscribe::<T>().open().map_err(|e| err(service, e))?;
        let subscriber = pubsub.subscriber_builder().buffer_size(buffer).create().map_err(|e| err(service, e))?;
        let event = node.service_builder(&name).event().open_or_create().map_err(|e| err(service, e))?;
        let listener = event.listener_builder().create().map_err(|e| err(service, e))?;
        Ok(RecordSubscriber { _node: node, subscriber, listener, service: service.to_string() })
    }

    /// Takes the next record, waiting up to `timeout` for one.
    pub fn next(&self, timeout: Duration) -> Result<Option<T>, SyncError> {
        if let Some(s) = self.subscriber.receive().map_err(|e| err(&self.service, e))? {
            return Ok(Some(*s.payload()));
        }
        self.listener.timed_wait(|_| {}, timeout).map_err(|e| err(&self.service, e))?;
        Ok(self.subscriber.receive().map_err(|e| err(&self.service, e))?.map(|s| *s.payload()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn framesets_go_through_shared_memory() {
        crate::publish::quiet_iceoryx2();
        let prefix = format!("gaitrig-test-sync-{}", std::process::id());
        let service = frameset_service(&prefix);
        let mut publisher =
            RecordPublisher::<Frameset>::new("sync-test-pub", &service, RecordSizing::default()).expect("publisher");
        let sub = RecordSubscriber::<Frameset>::open("sync-test-sub", &service, 16).expect("subscriber");
        let mut f = Frameset::empty(2, 16_666_667, 5_555_555);
        f.tick_id = 42;
        publisher.publish(&f).expect("send");
        let got = sub.next(Duration::from_secs(1)).expect("receive").expect("a frameset");
        assert_eq!(got.tick_id, 42);
        assert!(got.validate().is_ok());
    }
}
