//! `circumspect dump`: scenes with all their views as MCAP shards plus `manifest.json`.
//!
//! Each shard is written to `shard-XXXXX.mcap.partial`, fsynced and renamed when complete;
//! the manifest is rewritten atomically after every shard. A re-run skips shards whose file
//! matches the manifest's checksum and redoes the rest; a directory dumped with another
//! config, seed, first index, shard size or depth encoding is refused. One writer per
//! directory: the dump holds an exclusive OS lock on `OUT/.dump.lock` while it runs (released
//! by the OS when the process ends, however it ends; see `output_lock`), and a second dump
//! or merge into the same directory fails at once, naming the directory and the other process.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use circumspect_dataset::{
    sha256_file, shard_file_name, sync_dir, DepthEncoding, Manifest, ShardEntry, ShardWriter,
    FORMAT_VERSION, MANIFEST_FILE, MAX_SCENE_INDEX,
};
use circumspect_episode::add_depth_noise;
use circumspect_render::{visible_pixels, Backend, Frames, RenderRequest, Renderer};
use circumspect_scene::{generate_scenes, CameraRig, Scene, SceneConfig};

use crate::config_args::ConfigArgs;

/// Scenes rendered per render call (all their views in one submission).
const SCENES_PER_RENDER: usize = 4;

/// Dump `--scenes` scenes from `--first-index` on, every view of each, to
/// `OUT/shard-XXXXX.mcap` (`--shard-size` scenes each) and `OUT/manifest.json`.
#[derive(Debug, clap::Args)]
pub struct DumpArgs {
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Number of scenes.
    #[arg(long, value_name = "N")]
    pub scenes: u64,
    /// Generator seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output directory (created if missing).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Scenes per shard.
    #[arg(long, value_name = "K", default_value_t = 100)]
    pub shard_size: u64,
    /// First scene index.
    #[arg(long, value_name = "I", default_value_t = 0)]
    pub first_index: u64,
    /// Worker threads for scene generation [default: all cores].
    #[arg(long, value_name = "W")]
    pub workers: Option<usize>,
    /// Depth encoding: f32 (32FC1 metres, exact) or u16mm (16UC1 millimetres).
    #[arg(long, value_name = "f32|u16mm", default_value = "f32")]
    pub depth: String,
    /// Graphics backend: auto, vulkan or gl.
    #[arg(long, value_name = "auto|vulkan|gl", default_value = "auto")]
    pub backend: String,
}

struct Progress {
    bar: Option<indicatif::ProgressBar>,
    start: Instant,
    total: u64,
}

impl Progress {
    fn new(total: u64) -> Self {
        let bar = std::io::stderr().is_terminal().then(|| {
            let bar = indicatif::ProgressBar::new(total);
            if let Ok(style) = indicatif::ProgressStyle::with_template(
                "{bar:40} {pos}/{len} scenes  {per_sec}  ETA {eta}  {msg}",
            ) {
                bar.set_style(style);
            }
            bar
        });
        Self {
            bar,
            start: Instant::now(),
            total,
        }
    }

    fn advance(&self, scenes: u64) {
        if let Some(bar) = &self.bar {
            bar.inc(scenes);
        }
    }

    fn shard_done(&self, file: &str, done: u64, skipped: bool) {
        if let Some(bar) = &self.bar {
            if skipped {
                bar.inc(0);
            }
            bar.set_message(file.to_string());
        } else {
            let secs = self.start.elapsed().as_secs_f64();
            eprintln!(
                "{file}: {} ({done}/{} scenes, {:.1} s, {:.2} scenes/s)",
                if skipped {
                    "up to date, skipped"
                } else {
                    "written"
                },
                self.total,
                secs,
                done as f64 / secs.max(1e-9)
            );
        }
    }

    fn finish(&self) {
        if let Some(bar) = &self.bar {
            bar.finish();
        }
    }
}

fn check_same(manifest: &Manifest, fresh: &Manifest, dir: &Path) -> Result<()> {
    let path = dir.join(MANIFEST_FILE);
    let fields = [
        ("config", manifest.config != fresh.config),
        ("seed", manifest.seed != fresh.seed),
        ("first index", manifest.first_index != fresh.first_index),
        ("shard size", manifest.shard_size != fresh.shard_size),
        ("depth encoding", manifest.depth != fresh.depth),
    ];
    for (what, differs) in fields {
        if differs {
            bail!(
                "{} holds a dump with another {what}; use another --out directory (or delete it)",
                path.display()
            );
        }
    }
    Ok(())
}

#[allow(clippy::too_many_lines)] // the dump's steps in order: resume check, progress, workers, manifest
pub fn run(args: &DumpArgs) -> Result<()> {
    let config = args.config.to_config()?;
    let depth = DepthEncoding::from_name(&args.depth).context("--depth")?;
    if args.shard_size == 0 {
        bail!("--shard-size must be at least 1");
    }
    if args.scenes == 0 {
        bail!("--scenes must be at least 1");
    }
    match args.first_index.checked_add(args.scenes) {
        Some(end) if end - 1 <= MAX_SCENE_INDEX => {}
        _ => bail!(
            "--first-index {} + --scenes {}: scene indices must stay below {MAX_SCENE_INDEX} (log times are u64 nanoseconds)",
            args.first_index,
            args.scenes
        ),
    }
    if let Some(workers) = args.workers {
        rayon::ThreadPoolBuilder::new()
            .num_threads(workers.max(1))
            .build_global()
            .context("--workers")?;
    }
    let backend: Backend = args.backend.parse().context("--backend")?;
    let dir = &args.out;
    std::fs::create_dir_all(dir)
        .with_context(|| format!("--out: cannot create {}", dir.display()))?;
    let _lock = crate::output_lock::lock_output(dir)?;

    let fresh = Manifest {
        format_version: FORMAT_VERSION,
        circumspect_version: env!("CARGO_PKG_VERSION").to_string(),
        config: serde_json::to_value(&config)?,
        seed: args.seed,
        first_index: args.first_index,
        scene_count: args.scenes,
        shard_size: args.shard_size,
        depth: depth.name().to_string(),
        shards: Vec::new(),
    };
    let mut manifest = if dir.join(MANIFEST_FILE).exists() {
        let old = Manifest::read(dir)?;
        check_same(&old, &fresh, dir)?;
        Manifest {
            scene_count: args.scenes.max(old.scene_count),
            ..old
        }
    } else {
        fresh
    };

    let rig = CameraRig::from_config(&config);
    let mut renderer: Option<Renderer> = None;
    let progress = Progress::new(args.scenes);
    let end = args.first_index + args.scenes;
    let n_shards = args.scenes.div_ceil(args.shard_size);
    let mut done = 0u64;
    for k in 0..n_shards {
        let first = args.first_index + k * args.shard_size;
        let shard_end = (first + args.shard_size).min(end);
        let file = shard_file_name(k);
        let path = dir.join(&file);
        let existing = manifest.shards.iter().find(|s| s.file == file).cloned();
        if let Some(entry) = existing.filter(|e| e.first_index == first && e.end_index == shard_end)
        {
            if path.exists() && sha256_file(&path)? == entry.sha256 {
                done += shard_end - first;
                progress.advance(shard_end - first);
                progress.shard_done(&file, done, true);
                continue;
            }
        }
        let renderer = match &mut renderer {
            Some(r) => r,
            None => renderer.insert(Renderer::new(backend)?),
        };
        let partial = dir.join(format!("{file}.partial"));
        write_shard(
            &partial, &config, args.seed, depth, &rig, renderer, first, shard_end, &progress,
        )?;
        std::fs::rename(&partial, &path)
            .with_context(|| format!("renaming {} to {}", partial.display(), path.display()))?;
        sync_dir(dir);
        let entry = ShardEntry {
            file: file.clone(),
            first_index: first,
            end_index: shard_end,
            size_bytes: std::fs::metadata(&path)?.len(),
            sha256: sha256_file(&path)?,
        };
        manifest.shards.retain(|s| s.file != file);
        manifest.shards.push(entry);
        manifest.shards.sort_by_key(|s| s.first_index);
        manifest.write_atomic(dir)?;
        done += shard_end - first;
        progress.shard_done(&file, done, false);
    }
    manifest.write_atomic(dir)?;
    progress.finish();
    let secs = progress.start.elapsed().as_secs_f64();
    let bytes: u64 = manifest.shards.iter().map(|s| s.size_bytes).sum();
    crate::print_stdout(&format!(
        "dumped {} scenes ({} views each) in {} shards to {}: {:.1} s, {:.2} scenes/s, {:.1} MB",
        args.scenes,
        rig.views.len(),
        n_shards,
        dir.display(),
        secs,
        args.scenes as f64 / secs.max(1e-9),
        bytes as f64 / 1e6
    ))?;
    Ok(())
}

type Rendered = (Scene, Frames);

/// Generate, render and write scenes `first..end` to `partial`. Generation runs on the rayon
/// pool, rendering on this thread, encoding and compression on a writer thread.
#[allow(clippy::too_many_arguments)]
fn write_shard(
    partial: &Path,
    config: &SceneConfig,
    seed: u64,
    depth: DepthEncoding,
    rig: &CameraRig,
    renderer: &mut Renderer,
    first: u64,
    end: u64,
    progress: &Progress,
) -> Result<()> {
    let mut writer = ShardWriter::create(partial, config, seed, depth)?;
    let (tx, rx) = mpsc::sync_channel::<Vec<Rendered>>(2);
    std::thread::scope(|scope| -> Result<()> {
        let writer_thread = scope.spawn(move || -> Result<ShardWriter> {
            for batch in rx {
                for (scene, frames) in batch {
                    let visible: Vec<Vec<u32>> = (0..frames.count)
                        .filter_map(|v| frames.view(v))
                        .map(|view| visible_pixels(view.mask, scene.objects.len()))
                        .collect();
                    let json = crate::scene_cmd::scene_json(config, &scene, Some(&visible), false)?;
                    writer.write_scene(rig, &scene, &frames, &json)?;
                    progress.advance(1);
                }
            }
            Ok(writer)
        });
        let mut produce = || -> Result<()> {
            let indices: Vec<u64> = (first..end).collect();
            for batch in indices.chunks(SCENES_PER_RENDER) {
                let scenes = generate_scenes(config, seed, batch)?
                    .into_iter()
                    .zip(batch)
                    .map(|(s, i)| s.with_context(|| format!("generating scene {i} of seed {seed}")))
                    .collect::<Result<Vec<Scene>>>()?;
                let requests: Vec<RenderRequest> = scenes
                    .iter()
                    .flat_map(|scene| {
                        rig.views.iter().map(move |v| RenderRequest {
                            scene,
                            world_from_camera: v.world_from_camera,
                        })
                    })
                    .collect();
                let mut frames = renderer.render(&rig.intrinsics, &requests)?;
                let views: Vec<(&Scene, usize)> = scenes
                    .iter()
                    .flat_map(|scene| (0..rig.views.len()).map(move |v| (scene, v)))
                    .collect();
                add_depth_noise(rig, &views, &mut frames)?;
                let per_scene = split_frames(&frames, scenes.len());
                if tx
                    .send(scenes.into_iter().zip(per_scene).collect())
                    .is_err()
                {
                    break; // the writer failed; its error is reported below
                }
            }
            Ok(())
        };
        let produced = produce();
        drop(tx);
        let written = writer_thread
            .join()
            .map_err(|_| anyhow::anyhow!("the shard writer thread panicked"))?;
        produced?;
        written?.finish()?;
        Ok(())
    })
}

/// Split the frames of `n` scenes × V views (scene-major) into one `Frames` per scene.
fn split_frames(frames: &Frames, n: usize) -> Vec<Frames> {
    let per = frames.count / n.max(1);
    let px = frames.pixels_per_view();
    (0..n)
        .map(|s| {
            let (a, b) = (s * per * px, (s + 1) * per * px);
            Frames {
                width: frames.width,
                height: frames.height,
                count: per,
                rgb: frames.rgb[3 * a..3 * b].to_vec(),
                depth_m: frames.depth_m[a..b].to_vec(),
                mask: frames.mask[a..b].to_vec(),
            }
        })
        .collect()
}
