//! Fault injection for the service's fault tests (docs/RELIABILITY.md), set by the environment
//! variable `KINEHAND_FAULTS` and read once at start: a comma-separated list of
//!
//! - `panic-after-inference=SEQ`: a worker panics while it assembles the result of the frame
//!   with sequence `SEQ`, after the cascade ran (the code the cascade's own guard does not
//!   cover);
//! - `fail-publish=SEQ`: publishing the result of the frame with sequence `SEQ` fails as if
//!   iceoryx2 had refused it.
//!
//! Unset, nothing is injected; each check is one comparison with a value fixed at start.

/// The faults to inject.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct Faults {
    pub panic_after_inference: Option<u64>,
    pub fail_publish: Option<u64>,
}

impl Faults {
    /// The faults named by `KINEHAND_FAULTS`; unknown or malformed entries are errors, so a
    /// test that mistypes one fails instead of testing nothing.
    pub fn from_env() -> Result<Faults, String> {
        match std::env::var("KINEHAND_FAULTS") {
            Ok(text) => Faults::parse(&text),
            Err(_) => Ok(Faults::default()),
        }
    }

    fn parse(text: &str) -> Result<Faults, String> {
        let mut f = Faults::default();
        for entry in text.split(',').map(str::trim).filter(|e| !e.is_empty()) {
            match entry.split_once('=') {
                Some((name @ ("panic-after-inference" | "fail-publish"), seq)) => {
                    let seq = seq
                        .parse()
                        .map_err(|_| format!("KINEHAND_FAULTS: bad sequence in {entry:?}"))?;
                    if name == "fail-publish" {
                        f.fail_publish = Some(seq);
                    } else {
                        f.panic_after_inference = Some(seq);
                    }
                }
                _ => return Err(format!("KINEHAND_FAULTS: unknown fault {entry:?}")),
            }
        }
        Ok(f)
    }

    /// Whether publishing the result of `sequence` is to fail.
    pub fn publish_fails(&self, sequence: u64) -> bool {
        self.fail_publish == Some(sequence)
    }

    /// Panics when the result of `sequence` is to fail after inference.
    pub fn after_inference(&self, sequence: u64) {
        if self.panic_after_inference == Some(sequence) {
            panic!("injected fault: panic after inference on sequence {sequence}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn faults_parse_and_unknown_ones_are_errors() {
        assert_eq!(Faults::parse(""), Ok(Faults::default()));
        assert_eq!(
            Faults::parse("panic-after-inference=12"),
            Ok(Faults {
                panic_after_inference: Some(12),
                fail_publish: None,
            })
        );
        assert_eq!(
            Faults::parse("fail-publish=4, panic-after-inference=1"),
            Ok(Faults {
                panic_after_inference: Some(1),
                fail_publish: Some(4),
            })
        );
        assert!(Faults::parse("panic-after-inference=x").is_err());
        assert!(Faults::parse("explode").is_err());
    }
}
