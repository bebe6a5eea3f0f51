//! Every QoS value of the servo-loop services (**contract**): each process asks for the same,
//! so whoever comes first creates a service and the others open it.

/// Most publishers on the state and on the command service: one. The loop's roles are
/// exclusive (one driver, one controller per axis, `crate::role`), and iceoryx2 refuses a
/// second publisher atomically, so of two processes racing for a role exactly one gets it. A
/// dead holder's publisher is removed with its node when the next process starts
/// ([`ServoNode::create`](super::ServoNode::create) cleans dead nodes up before anything else).
pub const MAX_PUBLISHERS: usize = 1;
/// Most publishers on the monitor-progress service: the monitors of a lockstep run.
pub const MAX_PROGRESS_PUBLISHERS: usize = 2;
/// Most publishers on the status service: a driver and a controller, and their successors
/// while a dead one's port is cleaned up.
pub const MAX_STATUS_PUBLISHERS: usize = 4;
/// Most subscribers per pub/sub service: controller, monitor, plant, and room for tools.
pub const MAX_SUBSCRIBERS: usize = 8;
/// Largest buffer a subscriber may ask for: the monitor drains every millisecond or so and must
/// hold thousands of 100 µs samples across a hypervisor stall.
pub const SUBSCRIBER_MAX_BUFFER_SIZE: usize = 8192;
/// Samples a subscriber may hold at once; every process reads one sample at a time.
pub const SUBSCRIBER_MAX_BORROWED_SAMPLES: usize = 2;
/// No history: a late joiner must never act on an old state or command.
pub const HISTORY_SIZE: usize = 0;
/// The status service keeps each publisher's last reports for a monitor that joins later: the
/// start-up report and the end-of-run one.
pub const STATUS_HISTORY_SIZE: usize = 2;
/// A full subscriber buffer drops its oldest sample, so a slow monitor never blocks the loop.
pub const ENABLE_SAFE_OVERFLOW: bool = true;
/// Most nodes per service (iceoryx2's default, made explicit).
pub const MAX_NODES: usize = 20;
/// Samples a publisher may have loaned at once: the loop loans, writes and sends one per period.
pub const PUBLISHER_MAX_LOANED_SAMPLES: usize = 2;
/// Most notifiers per event service: one, plus a restarted one.
pub const MAX_NOTIFIERS: usize = 2;
/// Most listeners per event service.
pub const MAX_LISTENERS: usize = 8;
/// Subscriber buffer for the loop processes: they read every sample within a period, and a
/// short buffer keeps them from acting on a backlog of stale samples after a stall.
pub const CONTROLLER_BUFFER_SIZE: usize = 16;
/// Subscriber buffer for the monitor: drained about every millisecond, sized for long stalls.
pub const MONITOR_BUFFER_SIZE: usize = SUBSCRIBER_MAX_BUFFER_SIZE;
/// Subscriber buffer for monitor progress reports: only the newest matters.
pub const PROGRESS_BUFFER_SIZE: usize = 4;
/// Subscriber buffer for status reports (two per loop process), and the status service's
/// largest: a publisher's segment holds `MAX_SUBSCRIBERS × (buffer + borrowed)` samples, so the
/// 1 KiB status sample must not get the 8192 of the loop's services (70 MB per publisher).
pub const STATUS_BUFFER_SIZE: usize = 8;
