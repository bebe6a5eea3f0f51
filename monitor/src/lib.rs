//! servo-loop's recorder and report writers: tracking statistics, the decimated trace, estimator
//! convergence, latency histograms, and the files of docs/design.md's "Output folder". The offline
//! runner and the monitor process feed the same [`Recorder`], so both write the same files.

#![forbid(unsafe_code)]

pub mod cpustat;
pub mod figures;
pub mod foxglove;
pub mod hlog;
pub mod jitterhist;
pub mod ktrace;
pub mod latency;
pub mod live;
pub mod output;
pub mod plot;
pub mod process;
pub mod record;
pub mod recorder;
pub mod report;
pub mod status;
pub mod table;
pub mod trace;

pub use recorder::Recorder;
pub use report::Report;
