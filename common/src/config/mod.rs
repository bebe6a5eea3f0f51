//! Scenario configuration: TOML in, validated typed config out.
//!
//! A scenario file holds any subset of the sections below; a missing key takes the default of
//! the paper scenarios (written once, in the `Default` impls), an unknown key is an error, and
//! every value is checked against its rule before anything runs. [`Scenario`] can only be built
//! through validation, so holding one means the numbers are usable. [`overrides`] sets keys by
//! name over a scenario's TOML table (`--set`, `study --vary`).

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

pub use crate::trajectory::Trajectory;
pub use overrides::{ScenarioOverrideError, ScenarioTable};
pub use sensing::{
    ObserverConfig, ObserverKind, SensorConfig, VelocitySource, MAX_OBSERVER_DELAY_PERIODS,
    MAX_SENSOR_DELAY_PERIODS,
};

pub mod overrides;
mod sensing;

/// Why a scenario could not be loaded. Each message names the field, the value and the rule.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioLoadError {
    /// The name is neither a built-in scenario nor an existing `.toml` file.
    #[error("unknown scenario '{name}' (built-in: {known}; or give a path to a .toml file)")]
    UnknownName {
        /// What was asked for.
        name: String,
        /// The built-in names, comma-separated.
        known: String,
    },
    /// The file could not be read.
    #[error("cannot read scenario file {path}: {source}")]
    Read {
        /// The file.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// The TOML is malformed or has a key or type that the schema does not know.
    #[error("invalid scenario file {path}: {message}")]
    Parse {
        /// The file (or `<built-in NAME>`).
        path: String,
        /// The parser's message: line, column, key and what was expected.
        message: String,
    },
    /// A value breaks its rule.
    #[error(transparent)]
    Invalid(#[from] InvalidField),
}

/// A value that breaks its rule.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("invalid scenario: {field} = {value} ({rule})")]
pub struct InvalidField {
    /// The dotted key, e.g. `plant.j`.
    pub field: &'static str,
    /// The offending value, as written.
    pub value: String,
    /// The rule it breaks.
    pub rule: &'static str,
}

/// Which control law runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LawKind {
    /// `u = w = k_d·s`: the paper's Fig. 3 baseline (no precompensator, no adaptation).
    Pd,
    /// The paper's robust adaptive deadzone compensator, eq. (13)–(21).
    Adaptive,
}

/// How an initial estimate outside its projection interval is treated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum InitialProjection {
    /// Clamp Ĵ(0), B̂(0) into their intervals, then project as usual (eq. 22 holds for all t).
    Clamp,
    /// Start where given; only block updates that point further outward.
    Onesided,
}

/// How the controller process waits for the next state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum WaitKind {
    /// Busy-poll the subscriber (lowest latency, a full core).
    Spin,
    /// Sleep on an absolute deadline until shortly before the next state is due, then poll.
    Hybrid,
    /// Block on the iceoryx2 event the plant notifies after each state.
    Event,
}

/// `[run]`: length, step and initial state.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// Simulated length of the run (s).
    pub duration_s: f64,
    /// Sample period dt: the controller step and the plant's hold interval (s).
    pub dt_s: f64,
    /// θ(0) (rad).
    pub theta0_rad: f64,
    /// θ̇(0) (rad/s).
    pub omega0_rad_s: f64,
}

impl Default for RunConfig {
    fn default() -> Self {
        Self { duration_s: 10.0, dt_s: 1e-4, theta0_rad: 0.0, omega0_rad_s: 0.0 }
    }
}

/// `[plant]`: the DC servo of eq. (8), `J·θ̈ + B·θ̇ + T_d = T`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlantConfig {
    /// Inertia J (V·s²/rad, the paper's units).
    pub j: f64,
    /// Viscous friction B (V·s/rad).
    pub b: f64,
    /// Coulomb friction level, added to T_d as `coulomb_v·sign(θ̇)` (V); 0 = none.
    pub coulomb_v: f64,
}

impl Default for PlantConfig {
    fn default() -> Self {
        Self { j: 7.876e-3, b: 8.666e-3, coulomb_v: 0.0 }
    }
}

/// `[amplifier]`: deadzone break points and an optional symmetric limit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AmplifierConfig {
    /// Upper break point d₊ ≥ 0 (V).
    pub d_plus_v: f64,
    /// Lower break point d₋ ≤ 0 (V).
    pub d_minus_v: f64,
    /// Output limit ±u_max (V); absent = no saturation.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub u_max_v: Option<f64>,
    /// The command's quantum (V): the amplifier takes the nearest multiple (half away from
    /// zero) before saturation and deadzone, as a DAC or a fieldbus torque unit does (an
    /// EtherCAT drive's is `ethercat.rated_torque_v / 1000`); 0 = none. Not written when 0, so
    /// a scenario without it reads and writes as before.
    #[serde(skip_serializing_if = "is_zero")]
    pub command_quantum_v: f64,
}

impl Default for AmplifierConfig {
    fn default() -> Self {
        Self { d_plus_v: 0.08, d_minus_v: -0.2, u_max_v: None, command_quantum_v: 0.0 }
    }
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

/// `[ethercat]`: the units of an EtherCAT CiA 402 drive (`ecat-drive-sim`, `ecat-driver`) and
/// what the driver checks of it. Unused without a bus. Not written when all default, so a
/// scenario without it reads and writes as before.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EthercatConfig {
    /// The volts of the rated torque (0x6076): torque objects (0x6071, 0x6072, 0x6077) count
    /// ‰ of it, so a command is quantised to `rated_torque_v / 1000` V and limited to ±32.767
    /// times it.
    pub rated_torque_v: f64,
    /// Position counts per revolution (0x608F) when `[sensor]` has no encoder
    /// (`sensor.counts_per_rev = 0`); with one, the encoder's own counts are sent.
    pub position_counts_per_rev: u32,
    /// Velocity actual (0x606C) is in counts/s divided by this (1 = counts/s).
    pub velocity_subdivision: u32,
    /// The SM watchdog the driver sets (ms); 0 = `loop.watchdog_periods` periods of `run.dt_s`.
    pub watchdog_ms: f64,
    /// The vendor id (0x1018:01) the driver expects; absent = any CiA 402 drive.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub expected_vendor_id: Option<u32>,
    /// The product code (0x1018:02) the driver expects; absent = any.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub expected_product_code: Option<u32>,
}

impl Default for EthercatConfig {
    fn default() -> Self {
        Self {
            rated_torque_v: 1.0,
            position_counts_per_rev: 1 << 20,
            velocity_subdivision: 1,
            watchdog_ms: 0.0,
            expected_vendor_id: None,
            expected_product_code: None,
        }
    }
}

impl EthercatConfig {
    /// Whether every key is its default (the section is then not written).
    pub fn is_default(&self) -> bool {
        *self == Self::default()
    }

    /// The torque quantum (V): `rated_torque_v / 1000`, the `amplifier.command_quantum_v` that
    /// simulates this drive's quantisation without a bus.
    pub fn torque_quantum_v(&self) -> f64 {
        self.rated_torque_v / 1000.0
    }
}

/// The longest SM watchdog an ESC can time (ms): 65535 ticks of 100 µs.
pub const MAX_ETHERCAT_WATCHDOG_MS: f64 = 6553.5;

/// `[disturbance]`: a step of T_d in eq. (8).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DisturbanceConfig {
    /// T_d from `step_at_s` on (V); +0.4 is the paper's "−0.4 V at the motor input".
    pub step_v: f64,
    /// When the step starts (s).
    pub step_at_s: f64,
}

impl Default for DisturbanceConfig {
    fn default() -> Self {
        Self { step_v: 0.0, step_at_s: 2.0 }
    }
}

/// `[controller]`: the law and every gain of the paper's Section 4.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerConfig {
    /// `pd` or `adaptive`.
    pub law: LawKind,
    /// λ in s = ė + λe (1/s).
    pub lambda_per_s: f64,
    /// PD gain k_d.
    pub k_d: f64,
    /// Robust gain k* (V), must exceed the disturbance bound.
    pub k_star_v: f64,
    /// Boundary-layer width Φ (rad/s).
    pub phi_rad_s: f64,
    /// Adaptation gain k_J of Ĵ (0 disables it).
    pub k_j: f64,
    /// Adaptation gain k_B of B̂ (0 disables it).
    pub k_b: f64,
    /// Γ₊₊, the d̂₊ adaptation gain (0 disables it).
    pub gamma_plus: f64,
    /// Γ₋₋, the d̂₋ adaptation gain (0 disables it).
    pub gamma_minus: f64,
    /// σ-modification gain k.
    pub sigma_k: f64,
    /// Projection interval of Ĵ: lower end.
    pub j_min: f64,
    /// Projection interval of Ĵ: upper end.
    pub j_max: f64,
    /// Projection interval of B̂: lower end.
    pub b_min: f64,
    /// Projection interval of B̂: upper end.
    pub b_max: f64,
    /// Ĵ(0).
    pub j_hat0: f64,
    /// B̂(0).
    pub b_hat0: f64,
    /// d̂₊(0) (V).
    pub d_plus_hat0_v: f64,
    /// d̂₋(0) (V).
    pub d_minus_hat0_v: f64,
    /// What to do with Ĵ(0), B̂(0) outside their intervals.
    pub initial_projection: InitialProjection,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            law: LawKind::Adaptive,
            lambda_per_s: 10.0,
            k_d: 0.1,
            k_star_v: 0.5,
            phi_rad_s: 0.002,
            k_j: 0.001,
            k_b: 0.1,
            gamma_plus: 10.0,
            gamma_minus: 10.0,
            sigma_k: 50.0,
            j_min: 5.0e-3,
            j_max: 1.1e-2,
            b_min: 5.0e-3,
            b_max: 1.1e-2,
            j_hat0: 0.0,
            b_hat0: 0.0,
            d_plus_hat0_v: 0.0,
            d_minus_hat0_v: 0.0,
            initial_projection: InitialProjection::Clamp,
        }
    }
}

/// `[report]`: what the recorder computes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReportConfig {
    /// Settle band: settle time is when |e| < this holds to the end (rad).
    pub settle_band_rad: f64,
}

impl Default for ReportConfig {
    fn default() -> Self {
        Self { settle_band_rad: 0.01 }
    }
}

/// `[loop]`: how the processes run the loop across IPC.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LoopConfig {
    /// A command older than this many periods makes the driver output zero volts; a state
    /// missing this long makes the controller go safe.
    pub watchdog_periods: u32,
    /// How the controller waits for states.
    pub wait: WaitKind,
    /// `hybrid`: how long before the next state is due the controller stops sleeping (µs).
    pub spin_margin_us: f64,
}

impl Default for LoopConfig {
    fn default() -> Self {
        // 50 µs: about the p90 of how late an absolute sleep wakes on the 2-core VM (rt.rs).
        Self { watchdog_periods: 3, wait: WaitKind::Hybrid, spin_margin_us: 50.0 }
    }
}

/// `[limits]`: the physical range of every sample; a value outside is rejected as invalid
/// (counted, never passed on): the controller goes safe on such a state, the driver on such a
/// command.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LimitsConfig {
    /// Largest |θ| a state may report (rad).
    pub theta_max_rad: f64,
    /// Largest |θ̇| a state may report (rad/s).
    pub omega_max_rad_s: f64,
    /// Largest |u| a command may ask for (V).
    pub u_max_cmd_v: f64,
}

impl Default for LimitsConfig {
    fn default() -> Self {
        Self { theta_max_rad: 100.0, omega_max_rad_s: 100.0, u_max_cmd_v: 10.0 }
    }
}

/// `[rt]`: real-time settings, each applied where the OS allows (a warning names what is not).
/// The one statement of them: the processes, `check-rt` and `bench` all take this type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RtConfig {
    /// Core the plant/driver is pinned to; absent = not pinned.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub plant_core: Option<usize>,
    /// Core the controller is pinned to; absent = not pinned.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub controller_core: Option<usize>,
    /// SCHED_FIFO priority of the plant and controller (1–99); 0 = normal scheduling.
    pub fifo_priority: i32,
    /// Lock all memory (mlockall) in the loop processes.
    pub lock_memory: bool,
    /// Realtime: the first period whose wake latency or io_latency exceeds this (µs) stops the
    /// kernel trace `servo-loop run` armed, and the report names what held the loop's core
    /// (docs/jitter.md); absent = no trace.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub break_us: Option<u32>,
}

impl Default for RtConfig {
    fn default() -> Self {
        Self {
            plant_core: Some(1),
            controller_core: Some(0),
            fifo_priority: 80,
            lock_memory: true,
            break_us: None,
        }
    }
}

/// The longest sensor-to-actuator delay the offline simulation models, in periods of
/// `run.dt_s` (`delay.fixed_us` above it is invalid; a longer draw from a log is clamped to it).
pub const MAX_DELAY_PERIODS: f64 = 1000.0;

/// `[delay]`: the sensor-to-actuator delay of the **offline** simulation (`servo-loop sim`,
/// `servo-loop study`): each command is applied this long after the state it answers was
/// sampled, and the plant is integrated exactly across the split period (the old voltage up to
/// the arrival, the new one after). Across processes the delay is the real one; this section is
/// not used there.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DelayConfig {
    /// A fixed delay (µs), resolved to 1 ns; 0 = the command acts from the instant its state was
    /// sampled (docs/paper-notes.md #5, and the very same loop as without this section).
    pub fixed_us: f64,
    /// Draw each command's delay from the `io_latency` histograms of a recorded `latency.hlog`
    /// (HdrHistogram interval log, the output of a realtime run); relative to the working
    /// directory. Absent = no drawn delay.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub from_hlog: Option<PathBuf>,
    /// Seed of the draws: the same seed and log give the same run, bit for bit.
    pub seed: u64,
}

impl Default for DelayConfig {
    fn default() -> Self {
        Self { fixed_us: 0.0, from_hlog: None, seed: 0 }
    }
}

impl DelayConfig {
    /// No delay at all: the offline loop runs exactly as without this section.
    pub fn is_zero(&self) -> bool {
        self.fixed_us == 0.0 && self.from_hlog.is_none()
    }
}

/// A scenario file as written: every section optional (defaults of the paper scenarios).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct ScenarioFile {
    /// Short name, shown in reports.
    pub name: String,
    /// One line saying what the scenario shows.
    pub description: String,
    /// `[run]`
    pub run: RunConfig,
    /// `[reference]`
    pub reference: Trajectory,
    /// `[plant]`
    pub plant: PlantConfig,
    /// `[amplifier]`
    pub amplifier: AmplifierConfig,
    /// `[disturbance]`
    pub disturbance: DisturbanceConfig,
    /// `[controller]`
    pub controller: ControllerConfig,
    /// `[report]`
    pub report: ReportConfig,
    /// `[loop]`
    #[serde(rename = "loop")]
    pub loop_: LoopConfig,
    /// `[limits]`
    pub limits: LimitsConfig,
    /// `[rt]`
    pub rt: RtConfig,
    /// `[delay]` (offline simulation only)
    pub delay: DelayConfig,
    /// `[sensor]` (the emulator's encoder and velocity)
    pub sensor: SensorConfig,
    /// `[observer]` (the controller's state estimate)
    pub observer: ObserverConfig,
    /// `[ethercat]` (an EtherCAT drive's units; not written when default)
    #[serde(skip_serializing_if = "EthercatConfig::is_default")]
    pub ethercat: EthercatConfig,
}

/// A validated scenario. Built only by [`Scenario::validate`], [`Scenario::load`] or
/// [`Scenario::builtin`].
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    file: ScenarioFile,
    steps: u64,
}

/// The built-in scenario names, in the order `servo-loop scenarios` lists them.
pub const BUILTIN_NAMES: [&str; 7] = [
    "paper-pd",
    "paper-adaptive",
    "paper-disturbance",
    "paper-disturbance-neg",
    "paper-saturated",
    "encoder-16k",
    "encoder-16k-observer",
];

/// The built-in identification scenarios (docs/identify.md), listed after [`BUILTIN_NAMES`]:
/// excitations closed around a PD, for `servo-loop identify`. Not in `paper`'s set.
pub const IDENTIFICATION_NAMES: [&str; 2] = ["identify", "identify-ramps"];

/// Whether `name` is a built-in scenario (the paper's or an identification one).
pub fn is_builtin(name: &str) -> bool {
    BUILTIN_NAMES.contains(&name) || IDENTIFICATION_NAMES.contains(&name)
}

/// The most steps one run may have (10⁹: a day at 10 kHz is 8.6·10⁸).
pub const MAX_STEPS: f64 = 1e9;

impl ScenarioFile {
    /// The built-in scenario file of that name.
    pub fn builtin(name: &str) -> Option<Self> {
        let mut f = ScenarioFile { name: name.to_owned(), ..Default::default() };
        match name {
            "paper-pd" => {
                f.description = "Fig. 3: PD alone (u = k_d·s) against the deadzone".into();
                f.controller.law = LawKind::Pd;
            }
            "paper-adaptive" => {
                f.description = "Figs. 4-6: the robust adaptive deadzone compensator".into();
            }
            "paper-disturbance" => {
                f.description = "Fig. 7: adaptive, T_d = +0.4 V in eq. (8) from t = 2 s".into();
                f.disturbance.step_v = 0.4;
            }
            "paper-disturbance-neg" => {
                f.description = "Fig. 7 with the other sign: T_d = -0.4 V from t = 2 s".into();
                f.disturbance.step_v = -0.4;
            }
            "paper-saturated" => {
                f.description = "Fig. 7 through a 0.8 V amplifier limit".into();
                f.disturbance.step_v = 0.4;
                f.amplifier.u_max_v = Some(0.8);
            }
            "encoder-16k" => {
                f.description =
                    "Figs. 4-6 through a real drive's sensor: 16384 counts/rev, velocity differenced".into();
                f.sensor = SensorConfig::encoder_16k();
            }
            "encoder-16k-observer" => {
                f.description = "encoder-16k with the controller's Kalman observer of theta, omega, d".into();
                f.sensor = SensorConfig::encoder_16k();
                f.observer.kind = ObserverKind::Kalman;
            }
            "identify" | "identify-ramps" => identification(&mut f),
            _ => return None,
        }
        Some(f)
    }

    /// Parses TOML text; `origin` names the source in errors.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, ScenarioLoadError> {
        toml::from_str(text).map_err(|e| {
            let what = e.message().trim_end().replace('\n', "; ");
            let line = e.span().map(|span| text[..span.start.min(text.len())].matches('\n').count() + 1);
            let message = match line {
                Some(n) => format!("line {n} `{}`: {what}", text.lines().nth(n - 1).unwrap_or("").trim()),
                None => what,
            };
            ScenarioLoadError::Parse { path: origin.to_owned(), message }
        })
    }

    /// The file as TOML text (every key, defaults included).
    pub fn to_toml(&self) -> String {
        // Serialising plain structs of numbers, strings and enums cannot fail.
        toml::to_string(self).unwrap_or_default()
    }
}

/// The identification built-ins (docs/identify.md, "Excitation"): a PD (no adaptation, no
/// precompensator: the deadzone must show in the data) tracking slow ramps across the deadzone
/// both ways, and for `identify` a chirp on top. Stated bounds: |θd| ≤ 1.3 rad (`identify`) or
/// 1.3 rad (`identify-ramps`), a state beyond |θ| = 2 rad sends the controller safe
/// (`limits.theta_max_rad`), the amplifier limit is ±2 V and the PD stays well inside it (the
/// largest |u| of the emulator's run is in the identification test).
fn identification(f: &mut ScenarioFile) {
    f.reference = Trajectory {
        offset_rad: 0.0,
        a1_rad: 0.0,
        a2_rad: 0.0,
        ramp_rad_s: 1.0,
        ramp_period_s: 4.0,
        ..Trajectory::default()
    };
    if f.name == "identify" {
        f.description =
            "identification: ramps of +-1 rad/s across the deadzone and a 0.3 rad 0.4-2 Hz chirp, under a PD"
                .into();
        // 5 s·(0.4 + 2)/2 = 6 whole turns of phase: the chirp is continuous where it repeats.
        f.reference.chirp_a_rad = 0.3;
        f.reference.chirp_f0_hz = 0.4;
        f.reference.chirp_f1_hz = 2.0;
        f.reference.chirp_period_s = 5.0;
    } else {
        f.description =
            "identification, gentle: ramps of +-0.5 rad/s and a slow 0.3 rad sine, under a PD".into();
        f.reference.ramp_rad_s = 0.5;
        f.reference.ramp_period_s = 8.0;
        f.reference.a1_rad = 0.3;
        f.reference.w1_rad_s = 4.0;
    }
    f.controller.law = LawKind::Pd;
    f.controller.k_d = 0.2;
    f.controller.lambda_per_s = 20.0;
    f.amplifier.u_max_v = Some(2.0);
    f.limits.theta_max_rad = 2.0;
    // The emulator's truth to recover: the paper's plant with some Coulomb friction, read
    // through a 16384-count encoder with noise (a real drive brings its own).
    f.plant.coulomb_v = 0.03;
    f.sensor = SensorConfig { noise_rad: 2e-4, seed: 1, ..SensorConfig::encoder_16k() };
    // A differenced 16k encoder is ±3.8 rad/s a count at 10 kHz: low-passed, the PD's k_d·θ̇
    // stays a dither of ~0.1 V instead of saturating the amplifier.
    f.observer.kind = ObserverKind::Lowpass;
    f.observer.tau_s = 2e-3;
}

fn check(field: &'static str, value: f64, ok: bool, rule: &'static str) -> Result<(), InvalidField> {
    if ok && value.is_finite() {
        Ok(())
    } else {
        Err(InvalidField { field, value: value.to_string(), rule })
    }
}

fn positive(field: &'static str, v: f64) -> Result<(), InvalidField> {
    check(field, v, v > 0.0, "must be finite and > 0")
}

fn non_negative(field: &'static str, v: f64) -> Result<(), InvalidField> {
    check(field, v, v >= 0.0, "must be finite and >= 0")
}

fn finite(field: &'static str, v: f64) -> Result<(), InvalidField> {
    check(field, v, true, "must be finite")
}

impl Scenario {
    /// Validates every field; the first broken rule is the error.
    ///
    /// Long because it is the list of rules, section by section in the file's order: one line
    /// each, so a rule and its error message are found together.
    pub fn validate(file: ScenarioFile) -> Result<Self, InvalidField> {
        let r = &file.run;
        positive("run.duration_s", r.duration_s)?;
        positive("run.dt_s", r.dt_s)?;
        check("run.dt_s", r.dt_s, r.dt_s <= r.duration_s, "must be <= run.duration_s")?;
        let steps = (r.duration_s / r.dt_s).round();
        check("run.duration_s", r.duration_s, steps <= MAX_STEPS, "must be <= 1e9 steps of run.dt_s")?;
        finite("run.theta0_rad", r.theta0_rad)?;
        finite("run.omega0_rad_s", r.omega0_rad_s)?;

        let t = &file.reference;
        finite("reference.offset_rad", t.offset_rad)?;
        finite("reference.a1_rad", t.a1_rad)?;
        non_negative("reference.w1_rad_s", t.w1_rad_s)?;
        finite("reference.a2_rad", t.a2_rad)?;
        non_negative("reference.w2_rad_s", t.w2_rad_s)?;
        finite("reference.ramp_rad_s", t.ramp_rad_s)?;
        positive("reference.ramp_period_s", t.ramp_period_s)?;
        finite("reference.chirp_a_rad", t.chirp_a_rad)?;
        non_negative("reference.chirp_f0_hz", t.chirp_f0_hz)?;
        non_negative("reference.chirp_f1_hz", t.chirp_f1_hz)?;
        positive("reference.chirp_period_s", t.chirp_period_s)?;

        let p = &file.plant;
        positive("plant.j", p.j)?;
        non_negative("plant.b", p.b)?;
        non_negative("plant.coulomb_v", p.coulomb_v)?;

        let a = &file.amplifier;
        non_negative("amplifier.d_plus_v", a.d_plus_v)?;
        check("amplifier.d_minus_v", a.d_minus_v, a.d_minus_v <= 0.0, "must be finite and <= 0")?;
        if let Some(u) = a.u_max_v {
            positive("amplifier.u_max_v", u)?;
        }
        non_negative("amplifier.command_quantum_v", a.command_quantum_v)?;

        let d = &file.disturbance;
        finite("disturbance.step_v", d.step_v)?;
        non_negative("disturbance.step_at_s", d.step_at_s)?;

        let c = &file.controller;
        positive("controller.lambda_per_s", c.lambda_per_s)?;
        positive("controller.k_d", c.k_d)?;
        non_negative("controller.k_star_v", c.k_star_v)?;
        positive("controller.phi_rad_s", c.phi_rad_s)?;
        non_negative("controller.k_j", c.k_j)?;
        non_negative("controller.k_b", c.k_b)?;
        non_negative("controller.gamma_plus", c.gamma_plus)?;
        non_negative("controller.gamma_minus", c.gamma_minus)?;
        non_negative("controller.sigma_k", c.sigma_k)?;
        positive("controller.j_min", c.j_min)?;
        check("controller.j_max", c.j_max, c.j_max >= c.j_min, "must be finite and >= controller.j_min")?;
        non_negative("controller.b_min", c.b_min)?;
        check("controller.b_max", c.b_max, c.b_max >= c.b_min, "must be finite and >= controller.b_min")?;
        finite("controller.j_hat0", c.j_hat0)?;
        finite("controller.b_hat0", c.b_hat0)?;
        finite("controller.d_plus_hat0_v", c.d_plus_hat0_v)?;
        finite("controller.d_minus_hat0_v", c.d_minus_hat0_v)?;

        positive("report.settle_band_rad", file.report.settle_band_rad)?;

        let l = &file.loop_;
        let wd = f64::from(l.watchdog_periods);
        check("loop.watchdog_periods", wd, l.watchdog_periods >= 1, "must be >= 1")?;
        non_negative("loop.spin_margin_us", l.spin_margin_us)?;

        let lim = &file.limits;
        positive("limits.theta_max_rad", lim.theta_max_rad)?;
        positive("limits.omega_max_rad_s", lim.omega_max_rad_s)?;
        positive("limits.u_max_cmd_v", lim.u_max_cmd_v)?;

        let rt = &file.rt;
        let prio = f64::from(rt.fifo_priority);
        check("rt.fifo_priority", prio, (0..=99).contains(&rt.fifo_priority), "must be 0 (off) to 99")?;
        if let Some(b) = rt.break_us {
            check("rt.break_us", f64::from(b), b >= 1, "must be at least 1 µs")?;
        }

        let dl = &file.delay;
        let max_delay_us = MAX_DELAY_PERIODS * r.dt_s * 1e6;
        let rule = "must be finite, >= 0 and <= 1000 periods of run.dt_s";
        check("delay.fixed_us", dl.fixed_us, dl.fixed_us >= 0.0 && dl.fixed_us <= max_delay_us, rule)?;
        if let Some(path) = &dl.from_hlog {
            if path.as_os_str().is_empty() {
                let rule = "must be the path of a latency.hlog";
                return Err(InvalidField { field: "delay.from_hlog", value: "\"\"".into(), rule });
            }
            let rule = "must be 0 when delay.from_hlog is set (the drawn delay is the whole delay)";
            check("delay.fixed_us", dl.fixed_us, dl.fixed_us == 0.0, rule)?;
        }
        if i64::try_from(dl.seed).is_err() {
            let rule = "must be <= 9223372036854775807 (a TOML integer)";
            return Err(InvalidField { field: "delay.seed", value: dl.seed.to_string(), rule });
        }

        sensing::validate(&file.sensor, &file.observer)?;

        let e = &file.ethercat;
        positive("ethercat.rated_torque_v", e.rated_torque_v)?;
        let counts = f64::from(e.position_counts_per_rev);
        check("ethercat.position_counts_per_rev", counts, counts >= 1.0, "must be >= 1")?;
        let sub = f64::from(e.velocity_subdivision);
        check("ethercat.velocity_subdivision", sub, sub >= 1.0, "must be >= 1")?;
        let rule = "must be finite, >= 0 (0 = loop.watchdog_periods) and <= 6553.5 (the ESC's limit)";
        check(
            "ethercat.watchdog_ms",
            e.watchdog_ms,
            (0.0..=MAX_ETHERCAT_WATCHDOG_MS).contains(&e.watchdog_ms),
            rule,
        )?;

        Ok(Self { file, steps: steps as u64 })
    }

    /// A built-in scenario by name.
    pub fn builtin(name: &str) -> Result<Self, ScenarioLoadError> {
        let file = ScenarioFile::builtin(name).ok_or_else(|| ScenarioLoadError::UnknownName {
            name: name.to_owned(),
            known: BUILTIN_NAMES.iter().chain(&IDENTIFICATION_NAMES).copied().collect::<Vec<_>>().join(", "),
        })?;
        Ok(Self::validate(file)?)
    }

    /// A built-in name, or a path to a TOML file (anything ending in `.toml` or that exists).
    pub fn load(name_or_path: &str) -> Result<Self, ScenarioLoadError> {
        let path = Path::new(name_or_path);
        if name_or_path.ends_with(".toml") || (path.is_file() && !is_builtin(name_or_path)) {
            let text = std::fs::read_to_string(path)
                .map_err(|source| ScenarioLoadError::Read { path: name_or_path.to_owned(), source })?;
            let mut file = ScenarioFile::from_toml(&text, name_or_path)?;
            if file.name.is_empty() {
                file.name = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
            }
            Ok(Self::validate(file)?)
        } else {
            Self::builtin(name_or_path)
        }
    }

    /// The scenario as written (all defaults filled in).
    pub fn file(&self) -> &ScenarioFile {
        &self.file
    }

    /// Short name.
    pub fn name(&self) -> &str {
        &self.file.name
    }

    /// Number of controller steps: `round(duration / dt)`.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// The sample period (s).
    pub fn dt_s(&self) -> f64 {
        self.file.run.dt_s
    }

    /// The sample period (ns, rounded).
    pub fn period_ns(&self) -> u64 {
        (self.file.run.dt_s * 1e9).round() as u64
    }

    /// Sim time of step `k`: `k·dt`, multiplied, never accumulated.
    #[inline]
    pub fn t_of_step(&self, k: u64) -> f64 {
        k as f64 * self.file.run.dt_s
    }

    /// The same scenario run for another length; validated again.
    pub fn with_duration(&self, duration_s: f64) -> Result<Self, InvalidField> {
        let mut file = self.file.clone();
        file.run.duration_s = duration_s;
        Self::validate(file)
    }

    /// `[run]`
    pub fn run(&self) -> &RunConfig {
        &self.file.run
    }
    /// `[reference]`
    pub fn reference(&self) -> &Trajectory {
        &self.file.reference
    }
    /// `[plant]`
    pub fn plant(&self) -> &PlantConfig {
        &self.file.plant
    }
    /// `[amplifier]`
    pub fn amplifier(&self) -> &AmplifierConfig {
        &self.file.amplifier
    }
    /// `[disturbance]`
    pub fn disturbance(&self) -> &DisturbanceConfig {
        &self.file.disturbance
    }
    /// `[controller]`
    pub fn controller(&self) -> &ControllerConfig {
        &self.file.controller
    }
    /// `[report]`
    pub fn report(&self) -> &ReportConfig {
        &self.file.report
    }
    /// `[loop]`
    pub fn loop_config(&self) -> &LoopConfig {
        &self.file.loop_
    }
    /// `[limits]`
    pub fn limits(&self) -> &LimitsConfig {
        &self.file.limits
    }
    /// `[rt]`
    pub fn rt(&self) -> &RtConfig {
        &self.file.rt
    }
    /// `[delay]` (offline simulation only)
    pub fn delay(&self) -> &DelayConfig {
        &self.file.delay
    }
    /// `[sensor]`
    pub fn sensor(&self) -> &SensorConfig {
        &self.file.sensor
    }
    /// `[observer]`
    pub fn observer(&self) -> &ObserverConfig {
        &self.file.observer
    }
    /// `[ethercat]`
    pub fn ethercat(&self) -> &EthercatConfig {
        &self.file.ethercat
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field_of(text: &str) -> Result<&'static str, String> {
        let file = ScenarioFile::from_toml(text, "test").map_err(|e| e.to_string())?;
        match Scenario::validate(file) {
            Ok(_) => Err("accepted".into()),
            Err(e) => Ok(e.field),
        }
    }

    #[test]
    fn every_builtin_is_valid_and_round_trips_through_toml() {
        for name in BUILTIN_NAMES.iter().chain(&IDENTIFICATION_NAMES) {
            let s = Scenario::builtin(name).expect(name);
            assert_eq!(s.steps(), 100_000);
            let again = ScenarioFile::from_toml(&s.file().to_toml(), name).expect("reparse");
            assert_eq!(&again, s.file(), "{name}");
        }
    }

    #[test]
    fn each_invalid_field_gets_its_own_error() {
        let table: &[(&str, &str)] = &[
            ("[plant]\nj = -1.0", "plant.j"),
            ("[plant]\nj = nan", "plant.j"),
            ("[plant]\nb = inf", "plant.b"),
            ("[controller]\nj_min = 0.02", "controller.j_max"),
            ("[controller]\nb_min = 0.02", "controller.b_max"),
            ("[controller]\nphi_rad_s = 0.0", "controller.phi_rad_s"),
            ("[controller]\nphi_rad_s = -1.0", "controller.phi_rad_s"),
            ("[controller]\nlambda_per_s = nan", "controller.lambda_per_s"),
            ("[controller]\nk_d = 0.0", "controller.k_d"),
            ("[run]\ndt_s = 0.0", "run.dt_s"),
            ("[run]\ndt_s = -1e-4", "run.dt_s"),
            ("[run]\nduration_s = 0.0", "run.duration_s"),
            ("[run]\nduration_s = -3.0", "run.duration_s"),
            ("[amplifier]\nd_minus_v = 0.1", "amplifier.d_minus_v"),
            ("[amplifier]\nd_plus_v = -0.1", "amplifier.d_plus_v"),
            ("[amplifier]\nu_max_v = 0.0", "amplifier.u_max_v"),
            ("[loop]\nwatchdog_periods = 0", "loop.watchdog_periods"),
            ("[rt]\nfifo_priority = 100", "rt.fifo_priority"),
            ("[limits]\nomega_max_rad_s = 0.0", "limits.omega_max_rad_s"),
            ("[delay]\nfixed_us = -1.0", "delay.fixed_us"),
            ("[delay]\nfixed_us = nan", "delay.fixed_us"),
            ("[delay]\nfixed_us = 100001.0", "delay.fixed_us"),
            ("[delay]\nfixed_us = 5.0\nfrom_hlog = \"run/latency.hlog\"", "delay.fixed_us"),
            ("[delay]\nfrom_hlog = \"\"", "delay.from_hlog"),
            ("[reference]\nramp_period_s = 0.0", "reference.ramp_period_s"),
            ("[reference]\nchirp_f1_hz = -1.0", "reference.chirp_f1_hz"),
            ("[amplifier]\ncommand_quantum_v = -0.001", "amplifier.command_quantum_v"),
            ("[amplifier]\ncommand_quantum_v = inf", "amplifier.command_quantum_v"),
            ("[ethercat]\nrated_torque_v = 0.0", "ethercat.rated_torque_v"),
            ("[ethercat]\nposition_counts_per_rev = 0", "ethercat.position_counts_per_rev"),
            ("[ethercat]\nvelocity_subdivision = 0", "ethercat.velocity_subdivision"),
            ("[ethercat]\nwatchdog_ms = 7000.0", "ethercat.watchdog_ms"),
            ("[ethercat]\nwatchdog_ms = -1.0", "ethercat.watchdog_ms"),
        ];
        for (text, field) in table {
            assert_eq!(field_of(text).as_deref(), Ok(*field), "{text}");
        }
    }

    #[test]
    fn unknown_key_is_named_with_its_line() {
        let err = ScenarioFile::from_toml("[plant]\nj = 1.0\ninertia = 2.0\n", "f.toml").unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("inertia") && msg.contains("line 3") && msg.contains("f.toml"), "{msg}");
        let err = ScenarioFile::from_toml("[plantt]\n", "f.toml").unwrap_err().to_string();
        assert!(err.contains("plantt"), "{err}");
        let err = ScenarioFile::from_toml("[controller]\nlaw = \"pid\"\n", "f.toml").unwrap_err().to_string();
        assert!(err.contains("pid") && err.contains("adaptive"), "{err}");
    }

    #[test]
    fn unknown_name_lists_the_known_ones() {
        let msg = Scenario::load("paper-nope").unwrap_err().to_string();
        for name in BUILTIN_NAMES.iter().chain(&IDENTIFICATION_NAMES) {
            assert!(msg.contains(name), "{msg}");
        }
    }

    #[test]
    fn error_message_names_field_value_and_rule() {
        let msg = field_of("[plant]\nj = -1.0").unwrap();
        assert_eq!(msg, "plant.j");
        let file = ScenarioFile::from_toml("[plant]\nj = -1.5", "t").unwrap();
        let e = Scenario::validate(file).unwrap_err().to_string();
        assert_eq!(e, "invalid scenario: plant.j = -1.5 (must be finite and > 0)");
    }

    #[test]
    fn delay_section_defaults_to_none_and_round_trips() {
        let s = Scenario::builtin("paper-adaptive").unwrap();
        assert!(s.delay().is_zero());
        let text = "[delay]\nfixed_us = 100000.0\nseed = 7\n";
        let s = Scenario::validate(ScenarioFile::from_toml(text, "t").unwrap()).unwrap();
        assert_eq!((s.delay().fixed_us, s.delay().seed), (1e5, 7), "1000 periods is the limit, inclusive");
        let f = ScenarioFile::from_toml("[delay]\nfrom_hlog = \"run/latency.hlog\"\n", "t").unwrap();
        let again = ScenarioFile::from_toml(&f.to_toml(), "t").unwrap();
        assert_eq!(again.delay.from_hlog.as_deref(), Some(Path::new("run/latency.hlog")));
        let mut f = ScenarioFile::default();
        f.delay.seed = u64::MAX;
        assert_eq!(Scenario::validate(f).unwrap_err().field, "delay.seed");
    }

    #[test]
    fn ethercat_and_quantum_are_absent_by_default_and_round_trip_when_set() {
        let s = Scenario::builtin("paper-adaptive").unwrap();
        let text = s.file().to_toml();
        assert!(!text.contains("ethercat") && !text.contains("command_quantum_v"), "{text}");
        assert_eq!(s.ethercat(), &EthercatConfig::default());
        assert_eq!(s.ethercat().torque_quantum_v(), 0.001);
        let text = "[amplifier]\ncommand_quantum_v = 0.001\n[ethercat]\nrated_torque_v = 2.0\nexpected_vendor_id = 1582039040\n";
        let s = Scenario::validate(ScenarioFile::from_toml(text, "t").unwrap()).unwrap();
        assert_eq!((s.amplifier().command_quantum_v, s.ethercat().rated_torque_v), (0.001, 2.0));
        assert_eq!(s.ethercat().expected_vendor_id, Some(0x5E4C_0000));
        let again = ScenarioFile::from_toml(&s.file().to_toml(), "t").unwrap();
        assert_eq!(&again, s.file());
    }

    #[test]
    fn partial_file_takes_paper_defaults() {
        let f = ScenarioFile::from_toml("[disturbance]\nstep_v = 0.4\n", "t").unwrap();
        let s = Scenario::validate(f).unwrap();
        assert_eq!(s.plant().j, 7.876e-3);
        assert_eq!(s.disturbance().step_v, 0.4);
        assert_eq!(s.t_of_step(20_000), 20_000.0 * 1e-4);
    }
}
