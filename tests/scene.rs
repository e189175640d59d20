//! Integration tests: scene.
