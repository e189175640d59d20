//! `circumspect merge`: one data set from dumps of consecutive scene ranges, made apart.
//!
//! The parts are `circumspect dump` directories of one config, seed, shard size, depth
//! encoding and circumspect version whose scene ranges tile one range, each starting on a
//! shard boundary of it. `merge` checks all of that, and every shard against the sha256 in
//! its part's manifest, before it places anything; then it hard-links the shards into `OUT`
//! under the merged numbering (`--move` renames them; across filesystems they are copied and
//! the copy is checked) and writes `OUT/manifest.json` last, atomically, so that a reader
//! sees no data set or the whole one. A shard's bytes depend on its scenes, not on its number
//! (the writer puts no shard number or dump start into the file), so the result is byte for
//! byte what one `dump` of the whole range writes, given the same renderer: frames drawn on
//! another adapter or driver may differ, and no checksum in a part can tell. `merge` does not
//! render, re-encode or repair: an incomplete or altered part is refused, naming the part and
//! the file, and is fixed by running that part's dump again. It holds the same lock on `OUT`
//! as `dump`; it does not lock the parts.

use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use circumspect_dataset::{
    sha256_file, shard_file_name, sync_dir, Manifest, ShardEntry, MANIFEST_FILE,
};
use rayon::prelude::*;

use crate::output_lock::{lock_output, LOCK_FILE};

/// Merge dump directories of consecutive scene ranges into one data set in `OUT`, byte for
/// byte what one dump of the whole range writes.
#[derive(Debug, clap::Args)]
pub struct MergeArgs {
    /// Dump directories made with the same config, seed, shard size and depth encoding, in
    /// any order. Their ranges (--first-index, --scenes) must tile one range without gap or
    /// overlap, each starting on a shard boundary of it (its start plus a multiple of the shard
    /// size).
    #[arg(value_name = "PART", required = true)]
    pub parts: Vec<PathBuf>,
    /// Output directory (created if missing): new or empty; what an interrupted merge into it
    /// left is reused.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Move the shard files out of the parts instead of hard-linking them (each part keeps
    /// its manifest; delete the parts afterwards).
    #[arg(long = "move")]
    pub move_shards: bool,
}

/// One part: a dump directory and its manifest.
struct Part {
    dir: PathBuf,
    manifest: Manifest,
}

impl Part {
    fn first(&self) -> u64 {
        self.manifest.first_index
    }

    fn end(&self) -> u64 {
        self.manifest
            .first_index
            .saturating_add(self.manifest.scene_count)
    }

    /// `part DIR (scenes A..B)`.
    fn describe(&self) -> String {
        format!(
            "part {} (scenes {}..{})",
            self.dir.display(),
            self.first(),
            self.end()
        )
    }
}

/// One shard of the merged data set: where its bytes are, where they go, and the entry the
/// merged manifest lists for it.
struct Placement {
    part: usize,
    source: PathBuf,
    target: PathBuf,
    entry: ShardEntry,
}

/// How the shards got into `OUT`.
#[derive(Default)]
struct Placed {
    linked: usize,
    moved: usize,
    copied: usize,
}

pub fn run(args: &MergeArgs) -> Result<()> {
    let start = Instant::now();
    let mut parts = read_parts(&args.parts)?;
    check_same_dump(&parts)?;
    for part in &parts {
        check_complete(part)?;
    }
    parts.sort_by_key(Part::first);
    check_tiling(&parts)?;
    let (manifest, placements) = plan(&parts, &args.out);

    let out = &args.out;
    check_not_a_part(out, &parts)?;
    std::fs::create_dir_all(out)
        .with_context(|| format!("--out: cannot create {}", out.display()))?;
    let _lock = lock_output(out)?;
    check_out_dir(out, &placements)?;
    let in_place = verify(&parts, &placements, args.move_shards)?;
    let placed = place(out, &parts, &placements, &in_place, args.move_shards)?;
    sync_dir(out);
    manifest.write_atomic(out)?;

    let bytes: u64 = manifest.shards.iter().map(|s| s.size_bytes).sum();
    let how = [
        ("hard-linked", placed.linked),
        ("moved", placed.moved),
        ("copied", placed.copied),
    ]
    .iter()
    .filter(|(_, n)| *n > 0)
    .map(|(how, n)| format!("{n} {how}"))
    .collect::<Vec<_>>()
    .join(", ");
    crate::print_stdout(&format!(
        "merged {} parts ({} scenes, {} shards: {how}) into {}: {:.1} MB, {:.2} s",
        parts.len(),
        manifest.scene_count,
        manifest.shards.len(),
        out.display(),
        bytes as f64 / 1e6,
        start.elapsed().as_secs_f64()
    ))
}

fn read_parts(dirs: &[PathBuf]) -> Result<Vec<Part>> {
    let mut seen: Vec<(PathBuf, &Path)> = Vec::new();
    let mut parts = Vec::with_capacity(dirs.len());
    for dir in dirs {
        let real = dir
            .canonicalize()
            .with_context(|| format!("part {}", dir.display()))?;
        if let Some((_, earlier)) = seen.iter().find(|(r, _)| *r == real) {
            bail!(
                "part {} is given twice (as {} and {})",
                real.display(),
                earlier.display(),
                dir.display()
            );
        }
        seen.push((real, dir));
        let manifest = Manifest::read(dir).with_context(|| format!("part {}", dir.display()))?;
        parts.push(Part {
            dir: dir.clone(),
            manifest,
        });
    }
    Ok(parts)
}

/// Every part must come from the same dump command but for its range.
fn check_same_dump(parts: &[Part]) -> Result<()> {
    let Some((first, rest)) = parts.split_first() else {
        bail!("no part to merge");
    };
    let a = &first.manifest;
    for part in rest {
        let b = &part.manifest;
        if a.config != b.config {
            bail!(
                "part {} was dumped with another config than part {}: {}",
                part.dir.display(),
                first.dir.display(),
                config_difference(&a.config, &b.config)
            );
        }
        let fields = [
            ("seed", a.seed.to_string(), b.seed.to_string()),
            (
                "shard size",
                a.shard_size.to_string(),
                b.shard_size.to_string(),
            ),
            ("depth encoding", a.depth.clone(), b.depth.clone()),
            (
                "format version",
                a.format_version.to_string(),
                b.format_version.to_string(),
            ),
            (
                "circumspect version",
                a.circumspect_version.clone(),
                b.circumspect_version.clone(),
            ),
        ];
        for (what, ours, theirs) in fields {
            if ours != theirs {
                bail!(
                    "part {} was dumped with another {what} than part {}: {theirs} against {ours}",
                    part.dir.display(),
                    first.dir.display()
                );
            }
        }
    }
    Ok(())
}

/// The config fields that differ, `name: theirs against ours, ...`.
fn config_difference(ours: &serde_json::Value, theirs: &serde_json::Value) -> String {
    match (ours.as_object(), theirs.as_object()) {
        (Some(a), Some(b)) => {
            let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
            let null = serde_json::Value::Null;
            keys.into_iter()
                .filter(|k| a.get(*k) != b.get(*k))
                .map(|k| {
                    format!(
                        "{k}: {} against {}",
                        b.get(k).unwrap_or(&null),
                        a.get(k).unwrap_or(&null)
                    )
                })
                .collect::<Vec<_>>()
                .join(", ")
        }
        _ => format!("{theirs} against {ours}"),
    }
}

/// A part's manifest must list exactly the shards its dump writes when it finishes.
fn check_complete(part: &Part) -> Result<()> {
    let m = &part.manifest;
    if m.shard_size == 0 || m.scene_count == 0 {
        bail!(
            "part {}: its manifest says {} scenes in shards of {}, which no dump writes",
            part.dir.display(),
            m.scene_count,
            m.shard_size
        );
    }
    let planned = m.planned_shards();
    let listed: Vec<(&str, u64, u64)> = m
        .shards
        .iter()
        .map(|s| (s.file.as_str(), s.first_index, s.end_index))
        .collect();
    let missing: Vec<&(String, u64, u64)> = planned
        .iter()
        .filter(|(file, a, b)| !listed.contains(&(file.as_str(), *a, *b)))
        .collect();
    if let Some((file, a, b)) = missing.first() {
        bail!(
            "{} is incomplete: its manifest lists {} of its {} shards ({file}, scenes {a}..{b}, is not among them); it is still being dumped, or its dump stopped: run that dump again to finish it",
            part.describe(),
            planned.len() - missing.len(),
            planned.len()
        );
    }
    if let Some(extra) = m.shards.iter().find(|s| {
        !planned.iter().any(|(file, a, b)| {
            (file.as_str(), *a, *b) == (s.file.as_str(), s.first_index, s.end_index)
        })
    }) {
        bail!(
            "{}: its manifest lists {} for scenes {}..{}, which a dump of that range in shards of {} does not write",
            part.describe(),
            extra.file,
            extra.first_index,
            extra.end_index,
            m.shard_size
        );
    }
    Ok(())
}

/// Sorted by first index, the parts must cover one range without gap or overlap, and each
/// must start on a shard boundary of it, so that its shards are those of one dump.
fn check_tiling(parts: &[Part]) -> Result<()> {
    for pair in parts.windows(2) {
        let (a, b) = (&pair[0], &pair[1]);
        if b.first() < a.end() {
            bail!(
                "{} and {} overlap in scenes {}..{}",
                a.describe(),
                b.describe(),
                b.first(),
                a.end().min(b.end())
            );
        }
        if b.first() > a.end() {
            bail!(
                "scenes {}..{} are in no part: {} ends there and {} starts after them; dump the missing range as another part",
                a.end(),
                b.first(),
                a.describe(),
                b.describe()
            );
        }
    }
    let start = parts[0].first();
    let shard_size = parts[0].manifest.shard_size;
    for pair in parts.windows(2) {
        let (before, part) = (&pair[0], &pair[1]);
        if !(part.first() - start).is_multiple_of(shard_size) {
            bail!(
                "{} does not start on a shard boundary: the merged range starts at scene {start} in shards of {shard_size}, so its shards would not line up with those of one dump of the whole range ({} holds {} scenes, not a multiple of {shard_size}); every part must start at {start} plus a multiple of {shard_size}",
                part.describe(),
                before.describe(),
                before.manifest.scene_count
            );
        }
    }
    Ok(())
}

/// The merged manifest, and where each shard goes: shard `k` of the merged range is the
/// one whose first scene is `start + k * shard_size`, whatever its number in its part.
fn plan(parts: &[Part], out: &Path) -> (Manifest, Vec<Placement>) {
    let base = &parts[0].manifest;
    let start = base.first_index;
    let end = parts.last().map_or(start, Part::end);
    let mut placements: Vec<Placement> = parts
        .iter()
        .enumerate()
        .flat_map(|(i, part)| {
            part.manifest.shards.iter().map(move |entry| {
                let file = shard_file_name((entry.first_index - start) / base.shard_size);
                Placement {
                    part: i,
                    source: part.dir.join(&entry.file),
                    target: out.join(&file),
                    entry: ShardEntry {
                        file,
                        ..entry.clone()
                    },
                }
            })
        })
        .collect();
    placements.sort_by_key(|p| p.entry.first_index);
    let manifest = Manifest {
        first_index: start,
        scene_count: end - start,
        shards: placements.iter().map(|p| p.entry.clone()).collect(),
        ..base.clone()
    };
    (manifest, placements)
}

fn check_not_a_part(out: &Path, parts: &[Part]) -> Result<()> {
    let Ok(real) = out.canonicalize() else {
        return Ok(()); // not there yet: not a part
    };
    for part in parts {
        if part.dir.canonicalize().is_ok_and(|p| p == real) {
            bail!(
                "--out {} is part {}: merge into another directory",
                out.display(),
                part.dir.display()
            );
        }
    }
    Ok(())
}

/// `out` must hold no data set, and nothing but what an interrupted merge of these parts
/// leaves: the lock file, the merged shards (checked or replaced later) and temporary files.
fn check_out_dir(out: &Path, placements: &[Placement]) -> Result<()> {
    if out.join(MANIFEST_FILE).exists() {
        bail!(
            "--out {} already holds a data set ({MANIFEST_FILE}); merge into a new or empty directory",
            out.display()
        );
    }
    let mut ours: HashSet<String> = placements
        .iter()
        .flat_map(|p| [p.entry.file.clone(), format!("{}.partial", p.entry.file)])
        .collect();
    ours.insert(LOCK_FILE.to_string());
    ours.insert(format!("{MANIFEST_FILE}.tmp"));
    let entries =
        std::fs::read_dir(out).with_context(|| format!("--out: cannot list {}", out.display()))?;
    for entry in entries {
        let name = entry?.file_name();
        if !ours.contains(name.to_string_lossy().as_ref()) {
            bail!(
                "--out {} is not empty: it holds {}, which no merge of these parts writes; merge into a new or empty directory",
                out.display(),
                name.to_string_lossy()
            );
        }
    }
    Ok(())
}

/// Check every shard's size and sha256 against its part's manifest before anything is
/// placed. Per placement: whether an earlier `--move` merge already moved it into `out`.
fn verify(parts: &[Part], placements: &[Placement], move_shards: bool) -> Result<Vec<bool>> {
    let results: Vec<Result<bool>> = placements
        .par_iter()
        .map(|p| -> Result<bool> {
            let part = &parts[p.part].dir;
            let name = p
                .source
                .file_name()
                .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
            if p.source.exists() {
                check_bytes(&p.source, &p.entry)
                    .with_context(|| format!("part {}: {name}", part.display()))?;
                Ok(false)
            } else if move_shards && p.target.exists() {
                check_bytes(&p.target, &p.entry).with_context(|| {
                    format!(
                        "part {}: {name}, moved to {} by an earlier merge",
                        part.display(),
                        p.target.display()
                    )
                })?;
                Ok(true)
            } else {
                bail!(
                    "part {}: {name} is missing (its manifest lists it)",
                    part.display()
                )
            }
        })
        .collect();
    results.into_iter().collect()
}

fn check_bytes(path: &Path, entry: &ShardEntry) -> Result<()> {
    let size = std::fs::metadata(path)
        .with_context(|| format!("cannot read {}", path.display()))?
        .len();
    if size != entry.size_bytes {
        bail!(
            "{size} bytes where its manifest says {}: the file changed after it was dumped; run that part's dump again (it rewrites shards that fail their checksum)",
            entry.size_bytes
        );
    }
    if sha256_file(path)? != entry.sha256 {
        bail!("does not match the sha256 in its manifest: the file changed after it was dumped; run that part's dump again (it rewrites shards that fail their checksum)");
    }
    Ok(())
}

/// Hard-link (or with `move_shards` rename) every shard into place; copy where the part
/// and `out` are on different filesystems, saying so once per part on stderr.
fn place(
    out: &Path,
    parts: &[Part],
    placements: &[Placement],
    in_place: &[bool],
    move_shards: bool,
) -> Result<Placed> {
    let mut placed = Placed::default();
    let mut told: HashSet<usize> = HashSet::new();
    for (p, &done) in placements.iter().zip(in_place) {
        let part = &parts[p.part].dir;
        if done {
            placed.moved += 1;
            continue;
        }
        if p.target.symlink_metadata().is_ok() {
            if same_file(&p.source, &p.target) {
                placed.linked += 1; // linked by an earlier, interrupted merge
                continue;
            }
            std::fs::remove_file(&p.target)
                .with_context(|| format!("cannot replace {}", p.target.display()))?;
        }
        let result = if move_shards {
            std::fs::rename(&p.source, &p.target)
        } else {
            std::fs::hard_link(&p.source, &p.target)
        };
        match result {
            Ok(()) if move_shards => placed.moved += 1,
            Ok(()) => placed.linked += 1,
            Err(e) if e.kind() == std::io::ErrorKind::CrossesDevices => {
                if told.insert(p.part) {
                    eprintln!(
                        "note: part {} and --out {} are on different filesystems: copying its shards instead of {}",
                        part.display(),
                        out.display(),
                        if move_shards { "moving them" } else { "hard-linking them" }
                    );
                }
                copy_checked(&p.source, &p.target, &p.entry)
                    .with_context(|| format!("part {}", part.display()))?;
                if move_shards {
                    std::fs::remove_file(&p.source)
                        .with_context(|| format!("cannot remove {}", p.source.display()))?;
                }
                placed.copied += 1;
            }
            Err(e) => {
                return Err(e).with_context(|| {
                    format!(
                        "part {}: cannot {} {} to {}",
                        part.display(),
                        if move_shards { "move" } else { "hard-link" },
                        p.source.display(),
                        p.target.display()
                    )
                })
            }
        }
    }
    Ok(placed)
}

/// Copy `source` to `target` through `target.partial`, fsynced and checked against the
/// manifest's sha256 before it is renamed into place.
fn copy_checked(source: &Path, target: &Path, entry: &ShardEntry) -> Result<()> {
    let partial = target.with_file_name(format!("{}.partial", entry.file));
    std::fs::copy(source, &partial)
        .with_context(|| format!("cannot copy {} to {}", source.display(), partial.display()))?;
    std::fs::File::open(&partial)
        .and_then(|f| f.sync_all())
        .with_context(|| format!("cannot sync {}", partial.display()))?;
    if sha256_file(&partial)? != entry.sha256 {
        let _ = std::fs::remove_file(&partial);
        bail!(
            "the copy of {} does not match the sha256 in its manifest",
            source.display()
        );
    }
    std::fs::rename(&partial, target)
        .with_context(|| format!("renaming {} to {}", partial.display(), target.display()))
}

/// Whether `a` and `b` are the same file (hard links of one inode).
fn same_file(a: &Path, b: &Path) -> bool {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        match (std::fs::metadata(a), std::fs::metadata(b)) {
            (Ok(x), Ok(y)) => x.dev() == y.dev() && x.ino() == y.ino(),
            _ => false,
        }
    }
    #[cfg(not(unix))]
    {
        let _ = (a, b);
        false
    }
}
