//! `Manifest`: the `manifest.json` of a dump directory (what was dumped, and each shard's
//! file, scene range, size and checksum), with the file helpers a dump and a merge share:
//! shard names, streamed SHA-256, directory fsync.
//!
//! It reads and writes the manifest atomically and answers which shard holds a scene; it
//! does not open shards or check their checksums against it (`DatasetReader` checks sizes,
//! `circumspect dump` and `circumspect merge` compare checksums), and it does not decide
//! when a shard is finished.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{dataset_error, error_chain, DatasetError};
use crate::format::FORMAT_VERSION;

/// File name of the manifest inside a dump directory.
pub const MANIFEST_FILE: &str = "manifest.json";

/// One finished shard.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ShardEntry {
    /// File name inside the dump directory, e.g. `shard-00000.mcap`.
    pub file: String,
    /// First scene index in the shard (inclusive).
    pub first_index: u64,
    /// One past the last scene index in the shard.
    pub end_index: u64,
    /// File size in bytes.
    pub size_bytes: u64,
    /// SHA-256 of the file, lowercase hex.
    pub sha256: String,
}

/// The manifest of a dump directory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// [`FORMAT_VERSION`] of the writer.
    pub format_version: u32,
    /// Version of circumspect that wrote the dump.
    pub circumspect_version: String,
    /// The `SceneConfig` as JSON.
    pub config: serde_json::Value,
    /// Generator seed.
    pub seed: u64,
    /// First scene index of the dump.
    pub first_index: u64,
    /// Scenes in the dump (when complete).
    pub scene_count: u64,
    /// Scenes per shard (the last one may hold fewer).
    pub shard_size: u64,
    /// Depth encoding: `f32` (`32FC1` metres) or `u16mm` (`16UC1` millimetres).
    pub depth: String,
    /// Finished shards, in index order.
    pub shards: Vec<ShardEntry>,
}

impl Manifest {
    /// Read and parse `dir/manifest.json`.
    ///
    /// # Errors
    /// `File` naming the file when it is missing or not a manifest.
    pub fn read(dir: &Path) -> Result<Self, DatasetError> {
        let path = dir.join(MANIFEST_FILE);
        let text = std::fs::read_to_string(&path)
            .map_err(|e| dataset_error(&path, format!("cannot read the manifest: {e}")))?;
        let manifest: Manifest = serde_json::from_str(&text)
            .map_err(|e| dataset_error(&path, format!("not a circumspect manifest: {e}")))?;
        if manifest.format_version != FORMAT_VERSION {
            return Err(dataset_error(
                &path,
                format!(
                    "format version {} (this build reads {FORMAT_VERSION})",
                    manifest.format_version
                ),
            ));
        }
        Ok(manifest)
    }

    /// Write `dir/manifest.json` atomically: a temporary file, fsync, rename.
    ///
    /// # Errors
    /// `File` naming the file on I/O failure.
    pub fn write_atomic(&self, dir: &Path) -> Result<(), DatasetError> {
        use std::io::Write;
        let path = dir.join(MANIFEST_FILE);
        let tmp = dir.join(format!("{MANIFEST_FILE}.tmp"));
        let text = serde_json::to_string_pretty(self)
            .map_err(|e| dataset_error(&path, error_chain(&e)))?;
        let io = |e: std::io::Error| dataset_error(&tmp, error_chain(&e));
        let mut file = std::fs::File::create(&tmp).map_err(io)?;
        file.write_all(text.as_bytes()).map_err(io)?;
        file.write_all(b"\n").map_err(io)?;
        file.sync_all().map_err(io)?;
        drop(file);
        std::fs::rename(&tmp, &path).map_err(|e| dataset_error(&path, error_chain(&e)))?;
        sync_dir(dir);
        Ok(())
    }

    /// Scene indices held by the finished shards, ascending.
    #[must_use]
    pub fn scene_indices(&self) -> Vec<u64> {
        self.shards
            .iter()
            .flat_map(|s| s.first_index..s.end_index)
            .collect()
    }

    /// The shards a complete dump of this manifest's range holds, in order, as
    /// `(file, first_index, end_index)`: `scene_count` scenes from `first_index` on,
    /// `shard_size` per shard (the last one may hold fewer), files numbered from 0.
    #[must_use]
    pub fn planned_shards(&self) -> Vec<(String, u64, u64)> {
        let size = self.shard_size.max(1);
        let end = self.first_index.saturating_add(self.scene_count);
        (0..self.scene_count.div_ceil(size))
            .map(|k| {
                let first = self.first_index.saturating_add(k.saturating_mul(size));
                (
                    shard_file_name(k),
                    first,
                    first.saturating_add(size).min(end),
                )
            })
            .collect()
    }

    /// The shard holding scene `index`.
    #[must_use]
    pub fn shard_of(&self, index: u64) -> Option<(usize, &ShardEntry)> {
        self.shards
            .iter()
            .enumerate()
            .find(|(_, s)| (s.first_index..s.end_index).contains(&index))
    }
}

/// File name of shard `k`.
#[must_use]
pub fn shard_file_name(shard: u64) -> String {
    format!("shard-{shard:05}.mcap")
}

/// fsync a directory so that a rename in it is durable (best effort: not every platform
/// can open directories).
pub fn sync_dir(dir: &Path) {
    if let Ok(d) = std::fs::File::open(dir) {
        let _ = d.sync_all();
    }
}

/// SHA-256 of a file, lowercase hex, streamed.
///
/// # Errors
/// `File` naming the file when it cannot be read.
pub fn sha256_file(path: &Path) -> Result<String, DatasetError> {
    use sha2::Digest;
    use std::io::Read;
    let io = |e: std::io::Error| dataset_error(path, error_chain(&e));
    let mut file = std::fs::File::open(path).map_err(io)?;
    let mut hasher = sha2::Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = file.read(&mut buf).map_err(io)?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
    }
    Ok(hasher
        .finalize()
        .iter()
        .fold(String::with_capacity(64), |mut hex, b| {
            use std::fmt::Write as _;
            let _ = write!(hex, "{b:02x}");
            hex
        }))
}
