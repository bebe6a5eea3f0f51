//! `servo-loop check-rt`: a preflight of the real-time settings a scenario asks for, on this
//! machine — which take effect, which the OS refuses, and how to fix each refused one.
//!
//! The probes live in `crate::preflight` (the settings they try are `common::rt`'s); this
//! is the subcommand around them: its arguments, the printed table, the JSON.

use crate::preflight::{check, CheckItem, CheckOptions, Verdict};
use common::config::Scenario;

/// `servo-loop check-rt`'s arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct CheckRtArgs {
    /// The scenario whose `[rt]` settings to check: a built-in name or a .toml file.
    #[arg(long, default_value = "paper-adaptive")]
    pub scenario: String,
    /// Check this core for both the plant and the controller (overrides the scenario).
    #[arg(long)]
    pub core: Option<usize>,
    /// Check this core for the plant (overrides the scenario and --core).
    #[arg(long)]
    pub plant_core: Option<usize>,
    /// Check this core for the controller (overrides the scenario and --core).
    #[arg(long)]
    pub controller_core: Option<usize>,
    /// Check this SCHED_FIFO priority (overrides the scenario's; 0 = off).
    #[arg(long)]
    pub priority: Option<i32>,
    /// Print the items as JSON instead.
    #[arg(long)]
    pub json: bool,
}

/// Invalid `check-rt` arguments.
#[derive(Debug, thiserror::Error)]
pub enum CheckRtArgsError {
    /// The scenario did not load.
    #[error(transparent)]
    Scenario(#[from] common::config::ScenarioLoadError),
    /// `--priority` outside 0..=99.
    #[error("--priority = {0} (must be 0 (off) to 99)")]
    Priority(i32),
}

impl CheckRtArgs {
    /// What to check: the scenario's settings with the overrides applied.
    pub(crate) fn options(&self) -> Result<CheckOptions, CheckRtArgsError> {
        let scenario = Scenario::load(&self.scenario)?;
        let mut opts = CheckOptions::of(&scenario);
        if let Some(core) = self.core {
            opts.rt.plant_core = Some(core);
            opts.rt.controller_core = Some(core);
        }
        opts.rt.plant_core = self.plant_core.or(opts.rt.plant_core);
        opts.rt.controller_core = self.controller_core.or(opts.rt.controller_core);
        if let Some(p) = self.priority {
            if !(0..=99).contains(&p) {
                return Err(CheckRtArgsError::Priority(p));
            }
            opts.rt.fifo_priority = p;
        }
        Ok(opts)
    }
}

impl common::exit::Fault for CheckRtArgsError {
    fn is_input(&self) -> bool {
        true
    }
}

/// `servo-loop check-rt`: runs the preflight of `args` and prints it (the table, or JSON with
/// `--json`).
pub fn main(args: &CheckRtArgs) -> Result<(), CheckRtArgsError> {
    let opts = args.options()?;
    let items = check(&opts);
    if args.json {
        println!("{}", serde_json::to_string_pretty(&items).unwrap_or_default());
    } else {
        print!("{}", render(&opts, &items));
    }
    Ok(())
}

/// The preflight as printed: a heading, one verdict line per item with its hint, a summary.
pub(crate) fn render(opts: &CheckOptions, items: &[CheckItem]) -> String {
    let core = |c: Option<usize>| c.map_or_else(|| "unpinned".to_owned(), |c| format!("core {c}"));
    let fifo = match opts.rt.fifo_priority {
        0 => "SCHED_FIFO off".to_owned(),
        p => format!("SCHED_FIFO {p}"),
    };
    let mut out = format!(
        "servo-loop check-rt: scenario {} (plant {}, controller {}, {fifo}, mlockall {})\n",
        opts.scenario,
        core(opts.rt.plant_core),
        core(opts.rt.controller_core),
        if opts.rt.lock_memory { "on" } else { "off" },
    );
    for i in items {
        out += &format!("{:<8} {:<21} {}\n", i.verdict, i.item, i.detail);
        if let Some(hint) = &i.hint {
            let label = if i.verdict == Verdict::Refused { "fix" } else { "hint" };
            out += &format!("{:<8} {:<21}   {label}: {hint}\n", "", "");
        }
    }
    let n = |v: Verdict| items.iter().filter(|i| i.verdict == v).count();
    let refused: Vec<String> = items
        .iter()
        .filter(|i| i.verdict == Verdict::Refused)
        .map(|i| format!("{} ({})", i.item, i.detail))
        .collect();
    out += &format!(
        "summary: {} OK, {} WARN, {} REFUSED",
        n(Verdict::Ok),
        n(Verdict::Warn),
        n(Verdict::Refused)
    );
    if refused.is_empty() {
        out += "\n";
    } else {
        out += &format!(
            "\nwarning: refused: {}; the loop runs without them, and each run's report.json (rt) names them\n",
            refused.join("; ")
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_names_an_impossible_core_as_refused() {
        let rt = common::config::RtConfig {
            plant_core: Some(10_000),
            controller_core: Some(0),
            fifo_priority: 80,
            lock_memory: true,
            break_us: None,
        };
        let opts = CheckOptions { scenario: "t".into(), rt };
        let items = check(&opts);
        let text = render(&opts, &items);
        assert!(text.contains("REFUSED  plant core"), "{text}");
        assert!(text.contains("warning: refused: plant core (core 10000 for plant-sim"), "{text}");
    }
}
