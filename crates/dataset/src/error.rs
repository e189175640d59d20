//! The error type of the dataset crate, and the two helpers that build its file errors.
//!
//! Every fallible public function in `circumspect-dataset` returns [`DatasetError`]: a
//! file error names the shard or manifest at fault and says what is wrong with it; the two
//! argument errors are what the writer refuses before it touches a file. The messages are
//! the ones users see (`circumspect-episode` wraps this type transparently). It does not
//! know about episodes: a dump made with another config than the one asked for is
//! `EpisodeError::DatasetMismatch`, raised where an episode opens the dump. The enum is
//! deliberately not `#[non_exhaustive]`, so the Python bindings map it with one exhaustive
//! `match`.

use std::path::{Path, PathBuf};

/// Everything that can go wrong writing or reading a dump.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// A dataset file is missing, truncated, foreign or malformed, or cannot be written.
    #[error("dataset file {}: {reason}", path.display())]
    File {
        /// The file (shard or manifest) at fault.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },

    /// The frames handed to the writer do not have the shape the rig implies.
    #[error("{what}: expected {expected}, got {got}")]
    Shape {
        /// Which input, e.g. `"frames"`.
        what: &'static str,
        /// The expected shape, human readable.
        expected: String,
        /// The shape actually passed.
        got: String,
    },

    /// An argument outside what the format can hold (an unknown depth encoding, more views
    /// per scene than log times tell apart).
    #[error("invalid argument `{name}`: {reason}")]
    InvalidArgument {
        /// The argument's name, e.g. `"depth"` or `"n_views"`.
        name: &'static str,
        /// Why the value is rejected, including the value.
        reason: String,
    },
}

/// A [`DatasetError::File`] about `path`.
pub(crate) fn dataset_error(path: &Path, reason: impl Into<String>) -> DatasetError {
    DatasetError::File {
        path: PathBuf::from(path),
        reason: reason.into(),
    }
}

/// `e` and the errors beneath it, `outer: inner: ...`: the `mcap` crate's I/O errors say only
/// "I/O error from writing", and the cause (a full disk, say) is in the source.
pub(crate) fn error_chain(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut source = e.source();
    while let Some(inner) = source {
        let inner_text = inner.to_string();
        if !text.contains(&inner_text) {
            text = format!("{text}: {inner_text}");
        }
        source = inner.source();
    }
    text
}

#[cfg(test)]
mod tests {
    use super::error_chain;

    #[test]
    fn error_chain_names_the_cause_under_an_mcap_io_error() {
        // What a full disk looks like from the MCAP writer: the cause is only in the source.
        let full = mcap::McapError::Io(std::io::Error::from_raw_os_error(28));
        let text = error_chain(&full);
        assert!(text.starts_with(&full.to_string()), "{text}");
        assert!(text.contains("os error 28"), "{text}");
        // An error that already says its cause is not repeated.
        let plain = std::io::Error::from_raw_os_error(28);
        assert_eq!(error_chain(&plain), plain.to_string());
    }
}
