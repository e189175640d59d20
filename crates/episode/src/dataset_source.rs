//! `DatasetSource`: a dump directory as a [`FrameSource`], so that `BatchEnv` replays the
//! stored scenes and frames instead of generating and rendering them.
//!
//! The reading is `circumspect-dataset`'s `DatasetReader`; this adapter adds what only an
//! episode needs: the check that the dump was made with the episode's config and seed, and
//! the rig's bounds on the views asked for. It neither writes dumps nor caches views (the
//! reader caches chunks, `BatchEnv` its views).

use std::path::Path;
use std::sync::Arc;

use circumspect_dataset::{DatasetReader, MANIFEST_FILE};
use circumspect_render::Frames;
use circumspect_scene::{CameraRig, Scene, SceneConfig};

use crate::error::EpisodeError;
use crate::frame_source::FrameSource;

/// Scenes and frames read from a dump directory.
pub struct DatasetSource {
    reader: DatasetReader,
}

impl DatasetSource {
    /// Open the dump directory `dir`.
    ///
    /// # Errors
    /// As [`DatasetReader::open`].
    pub fn open(dir: impl AsRef<Path>) -> Result<Self, EpisodeError> {
        Ok(Self {
            reader: DatasetReader::open(dir)?,
        })
    }

    /// The reader underneath.
    #[must_use]
    pub fn reader(&self) -> &DatasetReader {
        &self.reader
    }

    /// Check that `config` and `seed` are the dump's.
    ///
    /// # Errors
    /// `DatasetMismatch` naming the manifest and the field that differs.
    pub fn check(&self, config: &SceneConfig, seed: u64) -> Result<(), EpisodeError> {
        let path = self.reader.dir().join(MANIFEST_FILE);
        if config != self.reader.config() {
            return Err(EpisodeError::DatasetMismatch {
                path,
                what: "config",
                expected: serde_json::to_string(config).unwrap_or_default(),
                found: serde_json::to_string(self.reader.config()).unwrap_or_default(),
            });
        }
        if seed != self.reader.seed() {
            return Err(EpisodeError::DatasetMismatch {
                path,
                what: "seed",
                expected: seed.to_string(),
                found: self.reader.seed().to_string(),
            });
        }
        Ok(())
    }
}

impl FrameSource for DatasetSource {
    fn scenes(
        &mut self,
        config: &SceneConfig,
        seed: u64,
        indices: &[u64],
    ) -> Result<Vec<Arc<Scene>>, EpisodeError> {
        self.check(config, seed)?;
        indices
            .iter()
            .map(|&i| Ok(Arc::new(self.reader.scene(i)?)))
            .collect()
    }

    fn frames(
        &mut self,
        rig: &CameraRig,
        views: &[(&Scene, usize)],
    ) -> Result<Frames, EpisodeError> {
        let mut frames = Frames::default();
        for &(scene, view) in views {
            if view >= rig.views.len() {
                return Err(crate::frame_source::view_outside_rig(view, rig));
            }
            self.reader.append_view(scene.index, view, &mut frames)?;
        }
        Ok(frames)
    }

    fn describe(&self) -> String {
        format!(
            "dataset {} ({} scenes, seed {}, depth {})",
            self.reader.dir().display(),
            self.reader.len(),
            self.reader.seed(),
            self.reader.depth_encoding().name()
        )
    }
}
