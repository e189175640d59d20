//! Integration tests: dataset dumps replayed through `BatchEnv` equal live episodes.

use std::path::{Path, PathBuf};
use std::process::Command;

use circumspect_dataset::{DatasetError, DatasetReader, MANIFEST_FILE};
use circumspect_episode::{
    BatchEnv, DatasetSource, EnvConfig, EpisodeError, FrameSource, LiveSource,
};
use circumspect_render::Backend;
use circumspect_scene::{generate_scene, SceneConfig, Setup};

fn dump(dir: &Path, extra: &[&str]) {
    let status = Command::new(env!("CARGO_BIN_EXE_circumspect"))
        .args([
            "dump",
            "--setup",
            "occluder",
            "--scenes",
            "3",
            "--shard-size",
            "2",
            "--seed",
            "5",
        ])
        .args(["--resolution", "32", "--n-views", "8", "--out"])
        .arg(dir)
        .args(extra)
        .status()
        .expect("run circumspect dump");
    assert!(status.success());
}

fn config() -> SceneConfig {
    SceneConfig {
        setup: Setup::Occluder,
        resolution: [32, 32],
        n_views: 8,
        ..SceneConfig::default()
    }
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("circumspect-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

#[test]
fn dataset_episodes_equal_live_episodes() {
    let dir = tmp("episodes");
    dump(&dir, &[]);
    let env_config = EnvConfig {
        num_envs: 3,
        steps: 5,
        seed: 5,
        ..EnvConfig::default()
    };
    let mut live = BatchEnv::new(
        config(),
        env_config.clone(),
        LiveSource::new(Backend::Auto).unwrap(),
    )
    .unwrap();
    let mut stored =
        BatchEnv::new(config(), env_config, DatasetSource::open(&dir).unwrap()).unwrap();
    let (a, b) = (live.reset(None).unwrap(), stored.reset(None).unwrap());
    assert_eq!(a.frames, b.frames);
    assert_eq!(a.labels, b.labels);
    for step in 0..4 {
        let actions = [step % 7, (step + 3) % 7, 6];
        let (a, b) = (live.step(&actions).unwrap(), stored.step(&actions).unwrap());
        assert_eq!(a.frames, b.frames, "step {step}");
        assert_eq!(a.labels, b.labels, "step {step}");
    }
    let mut reader = DatasetReader::open(&dir).unwrap();
    assert_eq!(reader.scene_indices(), vec![0, 1, 2]);
    assert_eq!(
        reader.scene(2).unwrap(),
        generate_scene(&config(), 5, 2).unwrap()
    );
    // Decompressed chunks are kept: reading the scene's views again, in another order,
    // decompresses nothing more and gives the same bytes.
    let views: Vec<usize> = (0..8).collect();
    let first = reader.frames(2, &views).unwrap();
    let decompressed = reader.chunks_decompressed();
    assert!(
        (1..=3).contains(&decompressed),
        "{decompressed} chunks for one small scene"
    );
    let backwards: Vec<usize> = views.iter().rev().copied().collect();
    let again = reader.frames(2, &backwards).unwrap();
    assert_eq!(reader.chunks_decompressed(), decompressed);
    let n = again.pixels_per_view();
    for (k, &v) in backwards.iter().enumerate() {
        assert_eq!(
            again.mask[k * n..(k + 1) * n],
            first.mask[v * n..(v + 1) * n]
        );
        assert_eq!(
            again.rgb[3 * k * n..3 * (k + 1) * n],
            first.rgb[3 * v * n..3 * (v + 1) * n]
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn dataset_source_refuses_other_config_seed_and_bad_files() {
    let dir = tmp("refuse");
    dump(&dir, &[]);
    let mut source = DatasetSource::open(&dir).unwrap();
    assert!(matches!(
        source.scenes(&config(), 6, &[0]),
        Err(EpisodeError::DatasetMismatch { what: "seed", .. })
    ));
    let other = SceneConfig {
        n_views: 9,
        ..config()
    };
    assert!(matches!(
        source.scenes(&other, 5, &[0]),
        Err(EpisodeError::DatasetMismatch { what: "config", .. })
    ));
    assert!(matches!(
        source.scenes(&config(), 5, &[7]),
        Err(EpisodeError::Dataset(DatasetError::File { .. }))
    ));

    // Truncated shard: a named error, not a panic.
    let shard = dir.join("shard-00000.mcap");
    let bytes = std::fs::read(&shard).unwrap();
    std::fs::write(&shard, &bytes[..bytes.len() / 2]).unwrap();
    let mut reader = DatasetReader::open(&dir).unwrap();
    match reader.scene(0) {
        Err(DatasetError::File { path, .. }) => assert_eq!(path, shard),
        other => panic!("expected a Dataset error, got {other:?}"),
    }
    // Foreign file of the right size.
    std::fs::write(&shard, vec![7u8; bytes.len()]).unwrap();
    let mut reader = DatasetReader::open(&dir).unwrap();
    assert!(matches!(
        reader.frames(1, &[0]),
        Err(DatasetError::File { .. })
    ));
    // Missing manifest.
    std::fs::remove_file(dir.join(MANIFEST_FILE)).unwrap();
    assert!(matches!(
        DatasetReader::open(&dir),
        Err(DatasetError::File { .. })
    ));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn dump_is_deterministic_and_refuses_another_seed() {
    let (a, b) = (tmp("det-a"), tmp("det-b"));
    dump(&a, &["--depth", "u16mm"]);
    dump(&b, &["--depth", "u16mm"]);
    let manifest = |d: &Path| std::fs::read_to_string(d.join(MANIFEST_FILE)).unwrap();
    assert_eq!(manifest(&a), manifest(&b));
    let status = Command::new(env!("CARGO_BIN_EXE_circumspect"))
        .args([
            "dump",
            "--setup",
            "occluder",
            "--scenes",
            "3",
            "--shard-size",
            "2",
            "--seed",
            "6",
        ])
        .args([
            "--resolution",
            "32",
            "--n-views",
            "8",
            "--depth",
            "u16mm",
            "--out",
        ])
        .arg(&a)
        .status()
        .unwrap();
    assert!(!status.success());
    let _ = std::fs::remove_dir_all(&a);
    let _ = std::fs::remove_dir_all(&b);
}

#[test]
fn the_fuzz_fixture_is_a_dump_this_build_reads_back() {
    // fuzz/fuzz_targets/mcap_reader.rs requires its fixture to read back completely; a format
    // change that leaves the fixture behind makes every fuzz run fail on its first input.
    // Fix: `cargo build --release --bin circumspect && python3 scripts/fuzz_mcap_fixture.py`.
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/fixtures/mcap_reader");
    let stale = "stale fuzz fixture: run scripts/fuzz_mcap_fixture.py";
    let mut reader = DatasetReader::open(&dir).expect(stale);
    assert_eq!(reader.len(), 2);
    let config = reader.config().clone();
    for index in 0..2 {
        let scene = reader.scene(index).expect(stale);
        assert_eq!(
            scene,
            generate_scene(&config, reader.seed(), index).unwrap(),
            "{stale}"
        );
        let frames = reader.frames(index, &[0, 1]).expect(stale);
        assert_eq!(frames.count, 2);
        assert_eq!(frames.mask.len(), 2 * 8 * 8);
    }
}

#[test]
fn a_chunk_header_that_disagrees_with_the_summary_is_an_error_not_an_allocation() {
    // Found by the mcap_reader fuzz target: the decompressor sizes its buffer from the chunk
    // record's own header, which the summary bounds check does not cover; a corrupt size
    // there was a capacity-overflow panic (or an abort on a huge allocation).
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/fixtures/mcap_reader");
    let dir = tmp("chunk-header");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::copy(fixture.join(MANIFEST_FILE), dir.join(MANIFEST_FILE)).unwrap();
    let mut shard = std::fs::read(fixture.join("shard-00000.mcap")).unwrap();
    // Records after the 8-byte magic: opcode (1), length (u64 LE), body. Chunk = 0x06; its
    // body starts with message start and end time (u64 each), then uncompressed_size.
    let mut at = 8;
    while shard[at] != 0x06 {
        let len = u64::from_le_bytes(shard[at + 1..at + 9].try_into().unwrap());
        at += 9 + usize::try_from(len).unwrap();
    }
    let size_field = at + 9 + 16;
    shard[size_field..size_field + 8].copy_from_slice(&(u64::MAX / 2).to_le_bytes());
    std::fs::write(dir.join("shard-00000.mcap"), &shard).unwrap();

    let mut reader = DatasetReader::open(&dir).unwrap();
    let err = reader.frames(0, &[0]).unwrap_err();
    assert!(
        matches!(&err, DatasetError::File { reason, .. } if reason.contains("disagrees")),
        "{err:?}"
    );
    // Nothing of the bad chunk was cached: asking again gives the error again.
    assert!(reader.frames(0, &[0]).is_err());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_record_inside_a_chunk_that_overruns_it_is_an_error_not_an_allocation() {
    // The mcap_reader fuzz input `regression_chunk_record_length`, replayed the way the fuzz
    // target does (byte 0 even: the rest is the shard; the manifest is the fixture's with the
    // shard size patched). A record inside a chunk claimed more bytes than the chunk holds,
    // and `mcap`'s chunk reader grew its buffer to that: a capacity-overflow panic.
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz");
    let input =
        std::fs::read(root.join("seeds/mcap_reader/regression_chunk_record_length")).unwrap();
    let (&mode, shard) = input.split_first().unwrap();
    assert_eq!(mode % 2, 0);
    let manifest =
        std::fs::read_to_string(root.join("fixtures/mcap_reader").join(MANIFEST_FILE)).unwrap();
    let mut manifest: serde_json::Value = serde_json::from_str(&manifest).unwrap();
    manifest["shards"][0]["size_bytes"] = serde_json::json!(shard.len());
    let dir = tmp("record-length");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("shard-00000.mcap"), shard).unwrap();
    std::fs::write(dir.join(MANIFEST_FILE), manifest.to_string()).unwrap();

    let mut reader = DatasetReader::open(&dir).unwrap();
    let err = reader.ground_truth_json(0).unwrap_err();
    assert!(
        matches!(&err, DatasetError::File { reason, .. } if reason.contains("chunk at")),
        "{err:?}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
