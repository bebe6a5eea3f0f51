//! `trace.csv` (**contract**): one row per recorded step, SI units, full precision; and beside it
//! `sensing.csv`, the same rows' sensor and observer columns (the measured, estimated and true θ,
//! θ̇), so that `trace.csv` keeps docs/design.md's columns exactly.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

/// The header of `trace.csv`.
pub const TRACE_HEADER: &str = "t,theta,theta_d,e,s,w,u,torque,j_hat,b_hat,d_plus_hat,d_minus_hat";

/// The header of `sensing.csv`: `theta`, `omega` are the plant's true values where the driver
/// gives them (an emulator), else the measured ones; `omega_meas` is NaN for a driver that
/// measures no speed.
pub const SENSING_HEADER: &str = "t,theta,theta_meas,theta_hat,omega,omega_meas,omega_hat,disturbance_hat";

/// Row k: the plant state at `t_k = k·dt`, the controller outputs computed at `t_k` and held over
/// `[t_k, t_k + dt)`, the voltage the amplifier applied over that interval, and the estimates
/// used at `t_k` (before that step's update).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TraceRow {
    /// Step number k.
    pub step: u64,
    /// t_k (s).
    pub t_s: f64,
    /// θ (rad): the plant's true angle where the driver gives it (an emulator), else measured.
    pub theta_rad: f64,
    /// θd (rad).
    pub theta_d_rad: f64,
    /// e = θd − θ (rad).
    pub e_rad: f64,
    /// s = ė + λe (rad/s).
    pub s_rad_s: f64,
    /// w (V).
    pub w_v: f64,
    /// u the amplifier applied (V).
    pub u_v: f64,
    /// T = D_d(u) (V).
    pub torque_v: f64,
    /// Ĵ.
    pub j_hat: f64,
    /// B̂.
    pub b_hat: f64,
    /// d̂₊ (V).
    pub d_plus_hat_v: f64,
    /// d̂₋ (V).
    pub d_minus_hat_v: f64,
    /// θ as the driver measured it (rad).
    pub theta_meas_rad: f64,
    /// θ̂, the angle the law used (rad).
    pub theta_hat_rad: f64,
    /// θ̇ (rad/s): true where known, else measured.
    pub omega_rad_s: f64,
    /// θ̇ as the driver measured it (rad/s), NaN when it measured none.
    pub omega_meas_rad_s: f64,
    /// θ̇̂, the speed the law used (rad/s).
    pub omega_hat_rad_s: f64,
    /// The observer's lumped disturbance d̂ (V).
    pub disturbance_hat_v: f64,
}

/// Appends rows to `trace.csv` and `sensing.csv`; rows reach the files on
/// [`TraceWriter::flush`] (or drop), so a process that flushes regularly leaves readable files
/// up to its last flush.
#[derive(Debug)]
pub struct TraceWriter {
    out: BufWriter<File>,
    sensing: BufWriter<File>,
}

impl TraceWriter {
    /// Creates (truncates) `path` and `sensing.csv` beside it, and writes the headers.
    pub fn create(path: &Path) -> std::io::Result<Self> {
        let mut out = BufWriter::with_capacity(1 << 16, File::create(path)?);
        writeln!(out, "{TRACE_HEADER}")?;
        let mut sensing =
            BufWriter::with_capacity(1 << 16, File::create(path.with_file_name("sensing.csv"))?);
        writeln!(sensing, "{SENSING_HEADER}")?;
        Ok(Self { out, sensing })
    }

    /// Writes rows. Floats use Rust's shortest round-trip formatting: parsing a field gives
    /// back the exact f64.
    pub fn write_rows(&mut self, rows: &[TraceRow]) -> std::io::Result<()> {
        for r in rows {
            writeln!(
                self.out,
                "{},{},{},{},{},{},{},{},{},{},{},{}",
                r.t_s,
                r.theta_rad,
                r.theta_d_rad,
                r.e_rad,
                r.s_rad_s,
                r.w_v,
                r.u_v,
                r.torque_v,
                r.j_hat,
                r.b_hat,
                r.d_plus_hat_v,
                r.d_minus_hat_v,
            )?;
            writeln!(
                self.sensing,
                "{},{},{},{},{},{},{},{}",
                r.t_s,
                r.theta_rad,
                r.theta_meas_rad,
                r.theta_hat_rad,
                r.omega_rad_s,
                r.omega_meas_rad_s,
                r.omega_hat_rad_s,
                r.disturbance_hat_v
            )?;
        }
        Ok(())
    }

    /// Pushes buffered rows to the files.
    pub fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()?;
        self.sensing.flush()
    }
}
