//! Integration tests: episode.
