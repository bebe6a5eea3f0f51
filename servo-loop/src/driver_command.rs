//! A driver's command line, as `conform --driver` and `run --driver` take it: one string split
//! like a shell would, a bare program name looked up beside servo-loop, and the loop's own
//! arguments found in it.

use std::path::{Path, PathBuf};

/// A driver command that is not a list of words.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SplitError {
    /// Nothing but spaces.
    #[error("the command is empty")]
    Empty,
    /// A quote opened and never closed.
    #[error("unterminated {0} quote")]
    Unterminated(char),
    /// A backslash at the very end.
    #[error("trailing backslash")]
    TrailingBackslash,
}

/// Splits a command line into words, as a POSIX shell would for a plain command: blanks
/// separate words; `'…'` is literal; `"…"` is literal except `\"`, `\\`, `\$`, `` \` ``;
/// outside quotes a backslash escapes the next character. No expansion of any kind.
///
/// ```text
/// py "my dir/d.py" --x 'a b' c\ d   →   py | my dir/d.py | --x | a b | c d
/// ```
pub fn split_command(line: &str) -> Result<Vec<String>, SplitError> {
    let mut words = Vec::new();
    let mut word = String::new();
    let mut in_word = false;
    let mut chars = line.chars();
    while let Some(c) = chars.next() {
        match c {
            c if c.is_whitespace() => {
                if in_word {
                    words.push(std::mem::take(&mut word));
                    in_word = false;
                }
            }
            '\'' => {
                in_word = true;
                loop {
                    match chars.next() {
                        Some('\'') => break,
                        Some(c) => word.push(c),
                        None => return Err(SplitError::Unterminated('\'')),
                    }
                }
            }
            '"' => {
                in_word = true;
                loop {
                    match chars.next() {
                        Some('"') => break,
                        Some('\\') => match chars.next() {
                            Some(c @ ('"' | '\\' | '$' | '`')) => word.push(c),
                            Some(c) => {
                                word.push('\\');
                                word.push(c);
                            }
                            None => return Err(SplitError::Unterminated('"')),
                        },
                        Some(c) => word.push(c),
                        None => return Err(SplitError::Unterminated('"')),
                    }
                }
            }
            '\\' => {
                in_word = true;
                word.push(chars.next().ok_or(SplitError::TrailingBackslash)?);
            }
            c => {
                in_word = true;
                word.push(c);
            }
        }
    }
    if in_word {
        words.push(word);
    }
    if words.is_empty() {
        return Err(SplitError::Empty);
    }
    Ok(words)
}

/// The value of `--name V` or `--name=V` in `words`, if present.
pub fn option_value(words: &[String], name: &str) -> Option<String> {
    let flag = format!("--{name}");
    let eq = format!("--{name}=");
    let mut it = words.iter();
    while let Some(w) = it.next() {
        if *w == flag {
            return it.next().cloned();
        }
        if let Some(v) = w.strip_prefix(&eq) {
            return Some(v.to_owned());
        }
    }
    None
}

/// A bare program name found beside servo-loop (as `servo-loop run` finds its processes).
pub fn resolve_program(program: &str, bin_dir: &Path) -> Option<PathBuf> {
    if program.contains('/') {
        return None;
    }
    let beside = bin_dir.join(program);
    beside.is_file().then_some(beside)
}

/// Why a driver command cannot be run in the loop.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DriverCommandError {
    /// Not a list of words.
    #[error("--driver: {0}")]
    Split(#[from] SplitError),
    /// The command gives an argument the launcher sets for every process of the loop.
    #[error(
        "--driver gives --{0} itself: servo-loop run passes it to every process (give it to run instead)"
    )]
    Given(&'static str),
}

/// The driver command of `servo-loop run --driver LINE`: `line` split, its program looked up
/// beside servo-loop, and `--name value` appended for each of `args` (the loop's scenario file,
/// mode, axis, prefix, duration), which the command must not give itself: the controller and
/// monitor run with the launcher's values, and a driver on another axis or scenario would be
/// a different loop.
pub fn loop_driver_command(
    line: &str,
    bin_dir: &Path,
    args: &[(&'static str, String)],
) -> Result<Vec<String>, DriverCommandError> {
    let mut words = split_command(line)?;
    let gives = |name: &str| {
        let (flag, eq) = (format!("--{name}"), format!("--{name}="));
        words.iter().any(|w| *w == flag || w.starts_with(&eq))
    };
    if let Some((name, _)) = args.iter().find(|(name, _)| gives(name)) {
        return Err(DriverCommandError::Given(name));
    }
    if let Some(found) = resolve_program(&words[0], bin_dir) {
        words[0] = found.to_string_lossy().into_owned();
    }
    for (name, value) in args {
        words.extend([format!("--{name}"), value.clone()]);
    }
    Ok(words)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_split_like_a_shell() {
        assert_eq!(split_command("a b  c").unwrap(), to_words(&["a", "b", "c"]));
        let line = r#"py "my dir/d.py" --x 'a b' c\ d"#;
        assert_eq!(split_command(line).unwrap(), to_words(&["py", "my dir/d.py", "--x", "a b", "c d"]));
        assert_eq!(split_command(r#"a "b c" 'd e' f\ g"#).unwrap(), to_words(&["a", "b c", "d e", "f g"]));
        assert_eq!(split_command(r#""a\"b" 'x\y' """#).unwrap(), to_words(&["a\"b", "x\\y", ""]));
        assert_eq!(split_command("  "), Err(SplitError::Empty));
        assert_eq!(split_command("a 'b"), Err(SplitError::Unterminated('\'')));
        assert_eq!(split_command("a \"b"), Err(SplitError::Unterminated('"')));
        assert_eq!(split_command("a\\"), Err(SplitError::TrailingBackslash));
    }

    fn to_words(w: &[&str]) -> Vec<String> {
        w.iter().map(|s| (*s).to_owned()).collect()
    }

    #[test]
    fn the_loop_arguments_are_appended_and_never_given_twice() {
        let args = [("mode", "realtime".to_owned()), ("axis", "y".to_owned())];
        let words = loop_driver_command("py 'my d.py' --gain 2", Path::new("/nowhere"), &args).unwrap();
        assert_eq!(words, ["py", "my d.py", "--gain", "2", "--mode", "realtime", "--axis", "y"]);
        let bare = loop_driver_command("py d.py --mode", Path::new("/nowhere"), &args);
        assert_eq!(bare, Err(DriverCommandError::Given("mode")), "a flag without its value is given too");
        let given = loop_driver_command("py d.py --axis=x", Path::new("/nowhere"), &args);
        assert_eq!(given, Err(DriverCommandError::Given("axis")));
        assert!(given.unwrap_err().to_string().contains("--axis"));
        assert_eq!(loop_driver_command(" ", Path::new("/"), &args), Err(SplitError::Empty.into()));
    }
}
