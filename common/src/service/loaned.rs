//! A publisher that holds its next sample already loaned.
//!
//! A loan in iceoryx2 0.10 is three pieces of work: it reclaims the samples the subscribers
//! have returned, allocates a chunk of the shared-memory data segment, and boxes the sample's
//! shared state on the heap (`ChunkMutSharedState::new`, one small `Rc`); `send_copy` loans the
//! same way, and a sent sample cannot be loaned again. None of it depends on what the sample
//! will say, so the loop makes the loan while it waits for its next input and only writes and
//! sends once it has the answer: the same calls, the same samples on the wire, out of the path
//! from input to output. Every loan still goes through [`crate::alloc_count::note_loan`].

use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::{ipc, ZeroCopySend};
use iceoryx2::sample_mut_uninit::SampleMutUninit;
use std::fmt::Debug;
use std::mem::MaybeUninit;

use super::PortIoError;

/// A publisher and, between a [`Self::prepare`] and the next send, its next sample (see the
/// module docs).
pub struct LoanedPublisher<T: Debug + ZeroCopySend + 'static> {
    publisher: Publisher<ipc::Service, T, ()>,
    next: Option<SampleMutUninit<ipc::Service, MaybeUninit<T>, ()>>,
}

impl<T: Debug + ZeroCopySend + 'static> Debug for LoanedPublisher<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LoanedPublisher")
            .field("publisher", &self.publisher)
            .field("loaned_ahead", &self.next.is_some())
            .finish()
    }
}

impl<T: Debug + ZeroCopySend + Copy + 'static> LoanedPublisher<T> {
    /// `publisher`, nothing loaned yet.
    pub fn new(publisher: Publisher<ipc::Service, T, ()>) -> Self {
        Self { publisher, next: None }
    }

    /// Loans the next sample now, unless one is held: call it where the loop waits.
    #[inline]
    pub fn prepare(&mut self) -> Result<(), PortIoError> {
        if self.next.is_none() {
            self.next = Some(self.loan()?);
        }
        Ok(())
    }

    fn loan(&self) -> Result<SampleMutUninit<ipc::Service, MaybeUninit<T>, ()>, PortIoError> {
        crate::alloc_count::note_loan();
        Ok(self.publisher.loan_uninit()?)
    }

    /// Sends `value` after `stamp` has filled in its last fields (a publish time), in the
    /// sample held, or in one loaned now if none is. Returns how many subscribers it reached
    /// (iceoryx2 picks them at the send, not at the loan: one connected after the loan gets it).
    #[inline]
    pub fn send(&mut self, mut value: T, stamp: impl FnOnce(&mut T)) -> Result<usize, PortIoError> {
        let sample = match self.next.take() {
            Some(sample) => sample,
            None => self.loan()?,
        };
        stamp(&mut value);
        Ok(sample.write_payload(value).send()?)
    }

    /// The publisher (its connections, its id).
    pub fn publisher(&self) -> &Publisher<ipc::Service, T, ()> {
        &self.publisher
    }
}
