//! Integration tests: dataset dumps replayed through `BatchEnv` equal live episodes.

use std::path::{Path, PathBuf};
use std::process::Command;

use circumspect_episode::dataset::{DatasetReader, MANIFEST_FILE};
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
        Err(EpisodeError::Dataset { .. })
    ));

    // Truncated shard: a named error, not a panic.
    let shard = dir.join("shard-00000.mcap");
    let bytes = std::fs::read(&shard).unwrap();
    std::fs::write(&shard, &bytes[..bytes.len() / 2]).unwrap();
    let mut reader = DatasetReader::open(&dir).unwrap();
    match reader.scene(0) {
        Err(EpisodeError::Dataset { path, .. }) => assert_eq!(path, shard),
        other => panic!("expected a Dataset error, got {other:?}"),
    }
    // Foreign file of the right size.
    std::fs::write(&shard, vec![7u8; bytes.len()]).unwrap();
    let mut reader = DatasetReader::open(&dir).unwrap();
    assert!(matches!(
        reader.frames(1, &[0]),
        Err(EpisodeError::Dataset { .. })
    ));
    // Missing manifest.
    std::fs::remove_file(dir.join(MANIFEST_FILE)).unwrap();
    assert!(matches!(
        DatasetReader::open(&dir),
        Err(EpisodeError::Dataset { .. })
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
