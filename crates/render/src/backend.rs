//! `Backend`: which graphics API the renderer asks wgpu for.

use std::fmt;
use std::str::FromStr;

use serde::Serialize;

use crate::error::RenderError;

/// Environment variable that overrides [`Backend::Auto`].
pub const BACKEND_ENV: &str = "CIRCUMSPECT_BACKEND";

/// The graphics API to render with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Backend {
    /// A hardware adapter of any API if there is one, else the software Vulkan adapter
    /// (lavapipe), else software GL (llvmpipe). GL is probed only where a GPU device node
    /// exists or Vulkan has no adapter (see `Gpu`). `CIRCUMSPECT_BACKEND` overrides it.
    #[default]
    Auto,
    /// Vulkan only (hardware first, then lavapipe).
    Vulkan,
    /// OpenGL ES via EGL only (hardware first, then llvmpipe).
    Gl,
}

impl Backend {
    /// Lower-case name, as on the command line.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Backend::Auto => "auto",
            Backend::Vulkan => "vulkan",
            Backend::Gl => "gl",
        }
    }

    /// `Auto` replaced by the `CIRCUMSPECT_BACKEND` environment variable, if set.
    ///
    /// # Errors
    /// `UnknownBackend` when the variable holds something else than auto, vulkan, gl.
    pub fn resolve_env(self) -> Result<Backend, RenderError> {
        if self != Backend::Auto {
            return Ok(self);
        }
        match std::env::var(BACKEND_ENV) {
            Ok(value) if !value.trim().is_empty() => {
                Backend::parse(value.trim()).map_err(|_| RenderError::UnknownBackend {
                    name: value.clone(),
                    source_hint: format!(" (from {BACKEND_ENV})"),
                })
            }
            _ => Ok(Backend::Auto),
        }
    }

    fn parse(name: &str) -> Result<Backend, RenderError> {
        match name.to_ascii_lowercase().as_str() {
            "auto" => Ok(Backend::Auto),
            "vulkan" | "vk" => Ok(Backend::Vulkan),
            "gl" | "gles" | "opengl" => Ok(Backend::Gl),
            _ => Err(RenderError::UnknownBackend {
                name: name.to_owned(),
                source_hint: String::new(),
            }),
        }
    }
}

impl FromStr for Backend {
    type Err = RenderError;

    fn from_str(name: &str) -> Result<Self, Self::Err> {
        Backend::parse(name)
    }
}

impl fmt::Display for Backend {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}
