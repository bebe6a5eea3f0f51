//! The EtherCAT side of the driver: the group of SubDevices in OP (with or without DC, two of
//! ethercrab's typestates behind one type), its way there, and a poll of one of its futures
//! with a deadline and no executor.

use std::time::{Duration, Instant};

use ethercrab::error::Error as BusError;
use ethercrab::subdevice_group::{DcConfiguration, HasDc, NoDc, Op, PreOp};
use ethercrab::{DcSync, DefaultLock, MainDevice, RegisterAddress, SubDeviceGroup, SubDeviceState};

use crate::configure::{run_err, StartError};
use crate::{MAX_SUBDEVICES, PDI_LEN};

/// The group in OP, with or without a DC configuration (ethercrab's typestates).
pub(crate) enum OpGroup {
    Plain(SubDeviceGroup<MAX_SUBDEVICES, PDI_LEN, DefaultLock, Op, NoDc>),
    Dc(SubDeviceGroup<MAX_SUBDEVICES, PDI_LEN, DefaultLock, Op, HasDc>),
}

/// One cyclic exchange, as it came back.
pub(crate) struct Cycle {
    /// The working counter.
    pub(crate) wkc: u16,
    /// The drive's AL state.
    pub(crate) state: SubDeviceState,
    /// Where in the Sync0 cycle the frame reached the DC reference (ns), with DC.
    pub(crate) dc_offset_ns: Option<u64>,
    /// Every device of the group in OP.
    pub(crate) all_op: bool,
}

impl OpGroup {
    /// One LRW (with DC, ethercrab's DC cycle) for device `index`.
    pub(crate) async fn cycle(&self, md: &MainDevice<'_>, index: usize) -> Result<Cycle, BusError> {
        let state = |s: &[SubDeviceState]| s.get(index).copied().unwrap_or(SubDeviceState::None);
        match self {
            Self::Plain(g) => g.tx_rx(md).await.map(|r| Cycle {
                wkc: r.working_counter,
                state: state(&r.subdevice_states),
                dc_offset_ns: None,
                all_op: r.all_op(),
            }),
            Self::Dc(g) => g.tx_rx_dc(md).await.map(|r| Cycle {
                wkc: r.working_counter,
                state: state(&r.subdevice_states),
                dc_offset_ns: Some(u64::try_from(r.extra.cycle_start_offset.as_nanos()).unwrap_or(u64::MAX)),
                all_op: r.all_op(),
            }),
        }
    }

    /// `f(inputs, outputs)` on the drive's slice of the process image.
    pub(crate) fn with_io<R>(
        &self,
        md: &MainDevice<'_>,
        index: usize,
        f: impl FnOnce(&[u8], &mut [u8]) -> R,
    ) -> Option<R> {
        macro_rules! io {
            ($g:expr) => {{
                let sub = $g.subdevice(md, index).ok()?;
                // One guard for both halves: two guards would take the PDI's lock twice.
                let mut io = sub.io_raw_mut();
                let inputs: &[u8] = &*io.inputs();
                let copy: [u8; 32] = copy32(inputs);
                let len = inputs.len().min(32);
                Some(f(&copy[..len], io.outputs()))
            }};
        }
        match self {
            Self::Plain(g) => io!(g),
            Self::Dc(g) => io!(g),
        }
    }

    /// The working counter of the cyclic LRW when every device takes part: +1 for a device
    /// with inputs (read), +2 for one with outputs (write).
    pub(crate) fn expected_wkc(&self, md: &MainDevice<'_>) -> u16 {
        macro_rules! sum {
            ($g:expr) => {
                $g.iter(md)
                    .map(|sub| {
                        let io = sub.io_raw();
                        u16::from(!io.inputs().is_empty()) + 2 * u16::from(!io.outputs().is_empty())
                    })
                    .sum()
            };
        }
        match self {
            Self::Plain(g) => sum!(g),
            Self::Dc(g) => sum!(g),
        }
    }

    pub(crate) async fn set_al_control(
        &self,
        md: &MainDevice<'_>,
        index: usize,
        value: u16,
    ) -> Result<u16, BusError> {
        match self {
            Self::Plain(g) => g.subdevice(md, index)?.register_write(RegisterAddress::AlControl, value).await,
            Self::Dc(g) => g.subdevice(md, index)?.register_write(RegisterAddress::AlControl, value).await,
        }
    }

    /// OP → SAFE-OP → PRE-OP → INIT.
    pub(crate) async fn down(self, md: &MainDevice<'_>) -> Result<(), BusError> {
        match self {
            Self::Plain(g) => g.into_safe_op(md).await?.into_pre_op(md).await?.into_init(md).await.map(drop),
            Self::Dc(g) => g.into_safe_op(md).await?.into_pre_op(md).await?.into_init(md).await.map(drop),
        }
    }
}

/// The first 32 bytes of `b`, zero-padded (the CST inputs are 15).
fn copy32(b: &[u8]) -> [u8; 32] {
    let mut out = [0u8; 32];
    let n = b.len().min(32);
    out[..n].copy_from_slice(&b[..n]);
    out
}

/// Polls `f` on this thread until it is ready or `deadline` passes (`None`; the future is
/// dropped, which gives its frame back to ethercrab). The waker unparks this thread: no timer
/// of an executor's, no allocation after the first call on a thread.
pub(crate) fn block_on_until<F: std::future::Future>(f: F, deadline: Instant) -> Option<F::Output> {
    use std::task::{Context, Poll, Wake, Waker};
    struct Unpark(std::thread::Thread);
    impl Wake for Unpark {
        fn wake(self: std::sync::Arc<Self>) {
            self.0.unpark();
        }
        fn wake_by_ref(self: &std::sync::Arc<Self>) {
            self.0.unpark();
        }
    }
    thread_local! {
        static WAKER: Waker = Waker::from(std::sync::Arc::new(Unpark(std::thread::current())));
    }
    let mut f = std::pin::pin!(f);
    WAKER.with(|waker| {
        let mut cx = Context::from_waker(waker);
        loop {
            if let Poll::Ready(out) = f.as_mut().poll(&mut cx) {
                return Some(out);
            }
            let now = Instant::now();
            if now >= deadline {
                return None;
            }
            std::thread::park_timeout(deadline - now);
        }
    })
}

/// The group from PRE-OP to OP, with cyclic frames all the way (the SM watchdog is armed by the
/// first outputs; a drive that sees none in SAFE-OP→OP may refuse OP); with `dc`, Sync0 every
/// `period` on device `index` first.
pub(crate) async fn to_op(
    md: &MainDevice<'_>,
    mut group: SubDeviceGroup<MAX_SUBDEVICES, PDI_LEN, DefaultLock, PreOp, NoDc>,
    index: usize,
    dc: bool,
    period: Duration,
) -> Result<OpGroup, StartError> {
    let group = if dc {
        for (i, mut sub) in group.iter_mut(md).enumerate() {
            if i == index {
                sub.set_dc_sync(DcSync::Sync0);
            }
        }
        let g = group.into_pre_op_pdi(md).await.map_err(run_err("PRE-OP with PDI"))?;
        let sync = DcConfiguration {
            start_delay: Duration::from_millis(100),
            sync0_period: period,
            sync0_shift: Duration::ZERO,
        };
        let g = g.configure_dc_sync(md, sync).await.map_err(run_err("DC configuration"))?;
        let g = g.into_safe_op(md).await.map_err(run_err("SAFE-OP"))?;
        OpGroup::Dc(g.request_into_op(md).await.map_err(run_err("request OP"))?)
    } else {
        let g = group.into_pre_op_pdi(md).await.map_err(run_err("PRE-OP with PDI"))?;
        let g = g.into_safe_op(md).await.map_err(run_err("SAFE-OP"))?;
        OpGroup::Plain(g.request_into_op(md).await.map_err(run_err("request OP"))?)
    };
    let deadline = Instant::now() + Duration::from_secs(10);
    while !group.cycle(md, index).await.map_err(run_err("cyclic frame on the way to OP"))?.all_op {
        if Instant::now() > deadline {
            return Err(StartError::Run("the drive did not reach OP within 10 s".into()));
        }
        smol::Timer::after(period).await;
    }
    Ok(group)
}
