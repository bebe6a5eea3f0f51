//! The one error type of a loop's iceoryx2 calls in its period: every process's loop receives,
//! loans, sends and notifies or waits, and each call can fail the same few ways.

use iceoryx2::port::listener::ListenerWaitError;
use iceoryx2::port::notifier::NotifierNotifyError;
use iceoryx2::port::{LoanError, ReceiveError, SendError};

/// An iceoryx2 call of the loop failed (after start-up: the run ends, exit 1).
#[derive(Debug, thiserror::Error)]
pub enum PortIoError {
    /// Receiving a sample failed.
    #[error("cannot receive a sample: {0}")]
    Receive(#[from] ReceiveError),
    /// Loaning a sample to publish failed.
    #[error("cannot loan a sample: {0}")]
    Loan(#[from] LoanError),
    /// Sending a sample failed.
    #[error("cannot send a sample: {0}")]
    Send(#[from] SendError),
    /// Notifying an event failed.
    #[error("cannot notify an event: {0}")]
    Notify(#[from] NotifierNotifyError),
    /// Waiting on an event failed.
    #[error("cannot wait on an event: {0}")]
    Listen(#[from] ListenerWaitError),
}
