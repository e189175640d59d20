//! The dataset reader (`circumspect_dataset::DatasetReader`) on a dump directory
//! with one fuzzed file: it must return errors, never panic.
//!
//! Input byte 0 chooses what is fuzzed, the rest is that file's content:
//! - even: the shard `shard-00000.mcap`; the manifest is the valid fixture with the shard's
//!   size patched to the input's length (so the reader gets past its size check and parses
//!   the MCAP records);
//! - odd: `manifest.json`; the shard is the valid fixture.
//!
//! The fixtures (`fuzz/fixtures/mcap_reader/`) are a 2-scene, 2-view, 8x8 dump written by
//! `circumspect dump`; the seeds (`fuzz/seeds/mcap_reader/`) are that shard and manifest,
//! whole, truncated and edited, plus the inputs that once crashed it (`regression_*`).
//! `scripts/fuzz_mcap_fixture.py` rewrites the fixture and the derived seeds after a format
//! change. The intact fixture must read back completely, so a check that rejects valid
//! shards fails too.
#![no_main]

use std::path::PathBuf;
use std::sync::OnceLock;

use circumspect_dataset::{DatasetReader, MANIFEST_FILE};
use libfuzzer_sys::fuzz_target;

const SHARD_FILE: &str = "shard-00000.mcap";
static SHARD: &[u8] = include_bytes!("../fixtures/mcap_reader/shard-00000.mcap");
static MANIFEST: &str = include_str!("../fixtures/mcap_reader/manifest.json");

fn work_dir() -> &'static PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("circumspect-fuzz-mcap-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("create the fuzz work dir");
        dir
    })
}

fn manifest_for_shard_of(len: usize) -> String {
    let mut manifest: serde_json::Value = serde_json::from_str(MANIFEST).expect("fixture manifest is JSON");
    manifest["shards"][0]["size_bytes"] = serde_json::json!(len);
    manifest.to_string()
}

fuzz_target!(|data: &[u8]| {
    let Some((&mode, content)) = data.split_first() else {
        return;
    };
    let dir = work_dir();
    let (shard, manifest): (&[u8], Vec<u8>) = if mode % 2 == 0 {
        (content, manifest_for_shard_of(content.len()).into_bytes())
    } else {
        (SHARD, content.to_vec())
    };
    std::fs::write(dir.join(SHARD_FILE), shard).expect("write shard");
    std::fs::write(dir.join(MANIFEST_FILE), manifest).expect("write manifest");

    let intact = shard == SHARD && (mode % 2 == 0 || content == MANIFEST.as_bytes());
    let mut reader = match DatasetReader::open(dir) {
        Ok(reader) => reader,
        Err(e) => {
            assert!(!intact, "the intact fixture dump does not open: {e}");
            return;
        }
    };
    if intact {
        // The oracle for false alarms: the untouched fixture must read back completely.
        for index in 0..2 {
            let scene = reader.scene(index).expect("fixture scene reads");
            assert_eq!(scene.index, index);
            let frames = reader.frames(index, &[0, 1]).expect("fixture frames read");
            assert_eq!(frames.count, 2);
        }
    }
    let _ = (reader.len(), reader.is_empty(), reader.seed(), reader.depth_encoding());
    let _ = reader.config().total_views();
    if reader.len() <= 100_000 {
        let _ = reader.scene_indices();
    }
    let firsts: Vec<u64> = reader.manifest().shards.iter().take(4).map(|s| s.first_index).collect();
    for index in firsts.into_iter().chain([0, 1, u64::MAX]) {
        let _ = reader.ground_truth_json(index);
        let _ = reader.scene(index);
        let _ = reader.frames(index, &[0, 1, 2, usize::MAX]);
    }
});
