//! One mapping from an error to a process's exit code (**contract**, docs/driver-contract.md
//! "Command line and exit codes"): 0 the run went as asked, 1 it failed at run time (a peer
//! gone, an OS call refused), 2 the user must change something before trying again (bad input,
//! a peer of another layout version, a role already held). Every process `main` of the
//! workspace goes through [`Fault`] and [`fail`] (the broken-driver fixture and the `ipc` bench
//! keep their own codes).

use std::process::ExitCode;

/// Exit code of a run that failed at run time.
pub const RUNTIME_FAILURE: u8 = 1;
/// Exit code of input the user must change first.
pub const INPUT_ERROR: u8 = 2;

/// An error that ends a process.
pub trait Fault: std::fmt::Display {
    /// Whether the user must change something before trying again (exit 2), rather than a
    /// failure at run time (exit 1).
    fn is_input(&self) -> bool;

    /// The exit code of this error.
    fn exit_code(&self) -> u8 {
        if self.is_input() {
            INPUT_ERROR
        } else {
            RUNTIME_FAILURE
        }
    }
}

/// Prints `process: error` on stderr and returns the error's exit code.
pub fn fail(process: &str, error: &dyn Fault) -> ExitCode {
    eprintln!("{process}: {error}");
    ExitCode::from(error.exit_code())
}

/// Bad input, by its message (arguments, a scenario): exit 2.
#[derive(Debug)]
pub struct InputError(pub String);

impl std::fmt::Display for InputError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl Fault for InputError {
    fn is_input(&self) -> bool {
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Gone;
    impl std::fmt::Display for Gone {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.write_str("gone")
        }
    }
    impl Fault for Gone {
        fn is_input(&self) -> bool {
            false
        }
    }

    #[test]
    fn input_is_2_and_run_time_is_1() {
        assert_eq!(InputError("bad".into()).exit_code(), 2);
        assert_eq!(Gone.exit_code(), 1);
    }
}
