//! `servo-loop scenarios` and `servo-loop scenario NAME`, and the scenario arguments the
//! subcommands share: a scenario by name or file, with `--set KEY=VALUE` applied.

use common::config::overrides::parse_assignment;
use common::config::{
    Scenario, ScenarioFile, ScenarioLoadError, ScenarioOverrideError, BUILTIN_NAMES, IDENTIFICATION_NAMES,
};

/// `--set KEY=VALUE`, repeatable (`sim`, `run`).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct SetArgs {
    /// Set a scenario key, KEY=VALUE (repeatable, applied in order): a dotted key, a key
    /// name unique across sections, or one of study's aliases, e.g. controller.lambda_per_s=20.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

impl SetArgs {
    /// `scenario` with each `--set KEY=VALUE` applied, in order, and validated again.
    pub(crate) fn apply(&self, scenario: Scenario) -> Result<Scenario, ScenarioOverrideError> {
        let pairs = self.set.iter().map(|s| parse_assignment(s)).collect::<Result<Vec<_>, _>>()?;
        scenario.with_overrides(&pairs)
    }
}

/// A scenario that does not load, or a `--set` it refuses: exit 2.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioArgError {
    /// The scenario did not load.
    #[error(transparent)]
    Load(#[from] ScenarioLoadError),
    /// A `--set` is malformed or breaks the scenario's rules.
    #[error("--set: {0}")]
    Set(#[from] ScenarioOverrideError),
}

impl common::exit::Fault for ScenarioArgError {
    fn is_input(&self) -> bool {
        true
    }
}

/// The scenario `name` (a built-in name or a .toml file) with `set` applied.
pub(crate) fn load_with(name: &str, set: &SetArgs) -> Result<Scenario, ScenarioArgError> {
    Ok(set.apply(Scenario::load(name)?)?)
}

/// `servo-loop scenarios`: one line per built-in scenario, its name and description (the
/// paper's, then the identification ones).
#[allow(clippy::expect_used, reason = "every built-in name resolves (unit-tested)")]
pub fn list() {
    for name in BUILTIN_NAMES.iter().chain(&IDENTIFICATION_NAMES) {
        let file = ScenarioFile::builtin(name).expect("built-in names resolve");
        println!("{name:<24} {}", file.description);
    }
}

/// `servo-loop scenario`'s arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct ScenarioArgs {
    /// The name.
    pub name: String,
}

/// `servo-loop scenario NAME`: the scenario as TOML, to copy and edit.
pub fn print(args: &ScenarioArgs) -> Result<(), ScenarioArgError> {
    let scenario = Scenario::load(&args.name)?;
    print!("{}", scenario.file().to_toml());
    Ok(())
}
