//! The ports a loop polls in its period, wrapped so that every call fails with one error type,
//! [`PortIoError`]: a process's loop then needs no iceoryx2 error of its own, and its crate no
//! iceoryx2 dependency. What the wrappers do not cover is reached through `inner()`.

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::{ConnectionFailure, UpdateConnections};
use iceoryx2::prelude::{ipc, ZeroCopySend};
use iceoryx2::sample::Sample;
use std::fmt::Debug;
use std::time::Duration;

use super::PortIoError;

/// A subscriber of samples `T`.
#[derive(Debug)]
pub struct Receiver<T: Debug + ZeroCopySend + 'static> {
    inner: Subscriber<ipc::Service, T, ()>,
}

impl<T: Debug + ZeroCopySend + 'static> Receiver<T> {
    pub(super) const fn new(inner: Subscriber<ipc::Service, T, ()>) -> Self {
        Self { inner }
    }

    /// The oldest sample waiting, or `None`. Connects to publishers that appeared since the
    /// last call (their data segment is mapped on the first call after they appear).
    #[inline]
    pub fn receive(&self) -> Result<Option<Sample<ipc::Service, T, ()>>, PortIoError> {
        Ok(self.inner.receive()?)
    }

    /// Connects to every publisher now, instead of at the next [`Self::receive`].
    pub fn update_connections(&self) -> Result<(), ConnectionFailure> {
        self.inner.update_connections()
    }

    /// The iceoryx2 subscriber.
    pub const fn inner(&self) -> &Subscriber<ipc::Service, T, ()> {
        &self.inner
    }
}

/// Sleeps until the peer's notifier fires (the `event` wait strategy).
#[derive(Debug)]
pub struct EventListener {
    inner: Listener<ipc::Service>,
}

impl EventListener {
    pub(super) const fn new(inner: Listener<ipc::Service>) -> Self {
        Self { inner }
    }

    /// Waits up to `timeout` for a notification, and takes every one that has come.
    #[inline]
    pub fn timed_wait(&self, timeout: Duration) -> Result<(), PortIoError> {
        self.inner.timed_wait(|_| {}, timeout)?;
        Ok(())
    }

    /// The iceoryx2 listener.
    pub const fn inner(&self) -> &Listener<ipc::Service> {
        &self.inner
    }
}

/// Wakes the peers waiting with the `event` strategy; notify right after `send()`.
#[derive(Debug)]
pub struct EventNotifier {
    inner: Notifier<ipc::Service>,
}

impl EventNotifier {
    pub(super) const fn new(inner: Notifier<ipc::Service>) -> Self {
        Self { inner }
    }

    /// Wakes every listener (without listeners it costs nothing).
    #[inline]
    pub fn notify(&self) -> Result<(), PortIoError> {
        self.inner.notify()?;
        Ok(())
    }

    /// Connects to every listener now, instead of at the next [`Self::notify`].
    pub fn update_connections(&self) -> Result<(), ConnectionFailure> {
        self.inner.update_connections()
    }

    /// The iceoryx2 notifier.
    pub const fn inner(&self) -> &Notifier<ipc::Service> {
        &self.inner
    }
}
