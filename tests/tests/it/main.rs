//! servo-loop's multi-process integration and fault tests, one binary (one link, as ripgrep's
//! tests/ is laid out): each module spawns the real binaries, each test its own service prefix.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))] // tests may unwrap and expect: a panic is the failure report

mod alloc;
mod architecture;
mod bench;
mod check_rt;
mod conform;
mod faults;
mod late_answer;
mod latency;
mod layout;
mod live;
mod python_sensing;
mod record;
mod run_loop;
