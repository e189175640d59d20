//! `DatasetReader`: scenes and frames of a dump directory, read through the MCAP indexes so
//! that only the chunks holding the asked-for (scene, view) pairs are read and decompressed.
//!
//! A chunk (1 MiB) holds several views of a scene, and an episode reads one view of its
//! scene after another, so decompressed chunks are kept (least recently used first out,
//! up to `CHUNK_CACHE_BYTES`): each chunk is decompressed once per stay in the cache instead
//! of once per view.
//!
//! Chunks are decompressed here, not by `mcap`'s chunk reader: that one grows its buffer to
//! whatever length a record inside the chunk claims, so a corrupt record could ask for any
//! allocation. Here a chunk decompresses into at most the size its (checked) index gives,
//! and every record's length is checked against what is left of the chunk.
//!
//! It only reads: it never repairs or rewrites a dump and does not hash shards (it checks a
//! shard's size against the manifest, its summary against the file and each chunk's CRC),
//! and it does not know episodes (`circumspect-episode`'s `DatasetSource` replays a dump
//! through it).

use std::collections::VecDeque;
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use circumspect_render::Frames;
use circumspect_scene::{Scene, SceneConfig};
use mcap::records::{op, Record};
use mcap::sans_io::summary_reader::{SummaryReadEvent, SummaryReader, SummaryReaderOptions};
use prost::Message as _;

use crate::error::{dataset_error, error_chain, DatasetError};
use crate::format::{
    log_time_ns, DepthEncoding, CHUNK_SIZE_BYTES, COLOR_ENCODING, MASK_ENCODING, METADATA_NAME,
    TOPIC_COLOR, TOPIC_DEPTH, TOPIC_GROUND_TRUTH, TOPIC_MASK,
};
use crate::foxglove::RawImage;
use crate::manifest::{Manifest, MANIFEST_FILE};

/// Shard indexes (MCAP summaries) kept open at once.
const CACHED_SHARDS: usize = 4;
/// Decompressed message bytes kept at once (see the module doc): 128 chunks, enough for
/// every env of a 64-env batch to find its last chunk again.
const CHUNK_CACHE_BYTES: usize = 128 << 20;

/// The messages of one decompressed chunk: `(log time, channel id, data)` in file order
/// (channel ids are those of its shard's summary).
struct DecodedChunk {
    shard: usize,
    offset: u64,
    messages: Vec<(u64, u16, Vec<u8>)>,
    bytes: usize,
}

struct OpenShard {
    shard: usize,
    path: PathBuf,
    file: File,
    summary: Arc<mcap::Summary>,
}

/// Reads a dump directory: its manifest, each scene's ground truth, and stored frames.
pub struct DatasetReader {
    dir: PathBuf,
    manifest: Manifest,
    config: SceneConfig,
    depth: DepthEncoding,
    open: VecDeque<OpenShard>,
    /// Decompressed chunks, least recently used first.
    chunks: VecDeque<DecodedChunk>,
    chunk_bytes: usize,
    decompressed: u64,
}

/// A shard's path and the `(topic, data)` pairs read from it.
type ShardMessages = (PathBuf, Vec<(String, Vec<u8>)>);

impl DatasetReader {
    /// Open `dir` (reads `manifest.json`; shards are opened when first needed).
    ///
    /// # Errors
    /// `File` naming the manifest when it is missing, not a manifest, or holds an
    /// invalid config.
    pub fn open(dir: impl AsRef<Path>) -> Result<Self, DatasetError> {
        let dir = dir.as_ref().to_path_buf();
        let manifest = Manifest::read(&dir)?;
        let manifest_path = dir.join(MANIFEST_FILE);
        let config = SceneConfig::from_json_value(manifest.config.clone())
            .map_err(|e| dataset_error(&manifest_path, format!("invalid config: {e}")))?;
        let depth = DepthEncoding::from_name(&manifest.depth)
            .map_err(|e| dataset_error(&manifest_path, error_chain(&e)))?;
        Ok(Self {
            dir,
            manifest,
            config,
            depth,
            open: VecDeque::new(),
            chunks: VecDeque::new(),
            chunk_bytes: 0,
            decompressed: 0,
        })
    }

    /// How many chunks this reader has decompressed so far (each read of one that was not
    /// in its cache counts), for measurements and tests of the cache.
    #[must_use]
    pub fn chunks_decompressed(&self) -> u64 {
        self.decompressed
    }

    /// The dump directory.
    #[must_use]
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The manifest.
    #[must_use]
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// The scene config of the dump.
    #[must_use]
    pub fn config(&self) -> &SceneConfig {
        &self.config
    }

    /// The generator seed of the dump.
    #[must_use]
    pub fn seed(&self) -> u64 {
        self.manifest.seed
    }

    /// How depth is stored.
    #[must_use]
    pub fn depth_encoding(&self) -> DepthEncoding {
        self.depth
    }

    /// Scene indices in the finished shards, ascending.
    #[must_use]
    pub fn scene_indices(&self) -> Vec<u64> {
        self.manifest.scene_indices()
    }

    /// Number of scenes in the finished shards.
    #[must_use]
    pub fn len(&self) -> usize {
        self.manifest
            .shards
            .iter()
            .map(|s| (s.end_index - s.first_index) as usize)
            .sum()
    }

    /// Whether the dump holds no finished shard.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The `/ground_truth` JSON of scene `index` (the document of `circumspect scene`).
    ///
    /// # Errors
    /// `File` naming the file when the scene is not in the dump or the shard is
    /// missing, truncated or foreign.
    pub fn ground_truth_json(&mut self, index: u64) -> Result<String, DatasetError> {
        let t = log_time_ns(index, 0);
        let messages = self.messages_at(index, &[TOPIC_GROUND_TRUTH], t)?;
        let (path, found) = messages;
        let data = found
            .into_iter()
            .next()
            .ok_or_else(|| dataset_error(&path, format!("no ground truth for scene {index}")))?
            .1;
        String::from_utf8(data)
            .map_err(|e| dataset_error(&path, format!("ground truth of scene {index}: {e}")))
    }

    /// Scene `index`'s ground truth.
    ///
    /// # Errors
    /// As [`DatasetReader::ground_truth_json`], and `File` when the JSON is not a scene.
    pub fn scene(&mut self, index: u64) -> Result<Scene, DatasetError> {
        let json = self.ground_truth_json(index)?;
        let scene: Scene = serde_json::from_str(&json).map_err(|e| {
            dataset_error(
                &self.shard_path(index),
                format!("ground truth of scene {index} is not a scene: {e}"),
            )
        })?;
        if scene.index != index {
            return Err(dataset_error(
                &self.shard_path(index),
                format!("ground truth at scene {index} is of scene {}", scene.index),
            ));
        }
        Ok(scene)
    }

    /// The stored frames of `views` of scene `index`, in the order asked.
    ///
    /// # Errors
    /// `File` naming the file when a view is missing or malformed, or the shard is
    /// missing, truncated or foreign.
    pub fn frames(&mut self, index: u64, views: &[usize]) -> Result<Frames, DatasetError> {
        let mut frames = Frames::default();
        for &view in views {
            self.append_view(index, view, &mut frames)?;
        }
        Ok(frames)
    }

    /// Append the frames of (scene `index`, `view`) to `frames`.
    ///
    /// # Errors
    /// As [`DatasetReader::frames`].
    pub fn append_view(
        &mut self,
        index: u64,
        view: usize,
        frames: &mut Frames,
    ) -> Result<(), DatasetError> {
        let t = log_time_ns(index, view);
        let (path, messages) =
            self.messages_at(index, &[TOPIC_COLOR, TOPIC_DEPTH, TOPIC_MASK], t)?;
        let bad =
            |reason: String| dataset_error(&path, format!("scene {index} view {view}: {reason}"));
        let (mut rgb, mut depth, mut mask) = (None, None, None);
        for (topic, data) in messages {
            let image =
                RawImage::decode(data.as_slice()).map_err(|e| bad(format!("{topic}: {e}")))?;
            match topic.as_str() {
                TOPIC_COLOR => rgb = Some(image),
                TOPIC_DEPTH => depth = Some(image),
                TOPIC_MASK => mask = Some(image),
                _ => {}
            }
        }
        let (Some(rgb), Some(depth), Some(mask)) = (rgb, depth, mask) else {
            return Err(bad("colour, depth or mask missing".into()));
        };
        let (w, h) = (rgb.width, rgb.height);
        if frames.count == 0 {
            frames.width = w;
            frames.height = h;
        } else if (frames.width, frames.height) != (w, h) {
            return Err(bad(format!(
                "size {w}x{h} differs from {}x{}",
                frames.width, frames.height
            )));
        }
        let n = w as usize * h as usize;
        let check = |image: &RawImage, encoding: &str, bytes_per_pixel: usize| {
            if image.encoding != encoding
                || image.width != w
                || image.height != h
                || image.data.len() != n * bytes_per_pixel
            {
                Err(bad(format!(
                    "expected {encoding} {w}x{h}, got {} {}x{} with {} bytes",
                    image.encoding,
                    image.width,
                    image.height,
                    image.data.len()
                )))
            } else {
                Ok(())
            }
        };
        check(&rgb, COLOR_ENCODING, 3)?;
        check(&mask, MASK_ENCODING, 1)?;
        check(
            &depth,
            self.depth.image_encoding(),
            self.depth.bytes_per_pixel(),
        )?;
        self.depth.decode_into(&depth.data, &mut frames.depth_m);
        frames.rgb.extend_from_slice(&rgb.data);
        frames.mask.extend_from_slice(&mask.data);
        frames.count += 1;
        Ok(())
    }

    fn shard_path(&self, index: u64) -> PathBuf {
        match self.manifest.shard_of(index) {
            Some((_, s)) => self.dir.join(&s.file),
            None => self.dir.join(MANIFEST_FILE),
        }
    }

    /// The shard holding scene `index`, opened (or found in the cache).
    fn shard(&mut self, index: u64) -> Result<usize, DatasetError> {
        let Some((shard, entry)) = self.manifest.shard_of(index) else {
            return Err(dataset_error(
                &self.dir.join(MANIFEST_FILE),
                format!(
                    "scene {index} is not in the dump ({} scenes in finished shards)",
                    self.len()
                ),
            ));
        };
        if let Some(pos) = self.open.iter().position(|o| o.shard == shard) {
            return Ok(pos);
        }
        let path = self.dir.join(&entry.file);
        let mut file = File::open(&path)
            .map_err(|e| dataset_error(&path, format!("cannot open shard: {e}")))?;
        let size = file
            .metadata()
            .map_err(|e| dataset_error(&path, error_chain(&e)))?
            .len();
        if size != entry.size_bytes {
            return Err(dataset_error(
                &path,
                format!(
                    "shard is {size} bytes, the manifest says {} (truncated or replaced)",
                    entry.size_bytes
                ),
            ));
        }
        let summary = read_summary(&path, &mut file, size)?;
        check_summary_bounds(&path, &summary, size, &self.config)?;
        check_metadata(&path, &mut file, &summary)?;
        if self.open.len() >= CACHED_SHARDS {
            self.open.pop_front();
        }
        self.open.push_back(OpenShard {
            shard,
            path,
            file,
            summary: Arc::new(summary),
        });
        Ok(self.open.len() - 1)
    }

    /// Messages of `topics` with log time `t` from scene `index`'s shard: the shard path and
    /// `(topic, data)` pairs in file order, from every chunk whose time range holds `t`.
    fn messages_at(
        &mut self,
        index: u64,
        topics: &[&str],
        t: u64,
    ) -> Result<ShardMessages, DatasetError> {
        let slot = self.shard(index)?;
        let path = self.open[slot].path.clone();
        let summary = Arc::clone(&self.open[slot].summary);
        let mut out = Vec::new();
        for chunk in summary
            .chunk_indexes
            .iter()
            .filter(|c| c.message_start_time <= t && t <= c.message_end_time)
        {
            let cached = self.chunk(slot, chunk)?;
            let decoded = &self.chunks[cached];
            for (time, channel, data) in &decoded.messages {
                if *time != t {
                    continue;
                }
                if let Some(c) = summary.channels.get(channel) {
                    if topics.contains(&c.topic.as_str()) {
                        out.push((c.topic.clone(), data.clone()));
                    }
                }
            }
        }
        Ok((path, out))
    }

    /// The position in the cache of the decompressed `chunk` of open shard `slot`, reading and
    /// decompressing it (and evicting the least recently used chunks) when it is not there.
    fn chunk(
        &mut self,
        slot: usize,
        chunk: &mcap::records::ChunkIndex,
    ) -> Result<usize, DatasetError> {
        let shard = self.open[slot].shard;
        let key = (shard, chunk.chunk_start_offset);
        if let Some(hit) = self
            .chunks
            .iter()
            .position(|c| (c.shard, c.offset) == key)
            .and_then(|pos| self.chunks.remove(pos))
        {
            // The most recently used goes to the back.
            self.chunks.push_back(hit);
            return Ok(self.chunks.len() - 1);
        }
        let open = &mut self.open[slot];
        let path = open.path.clone();
        let offset = chunk.chunk_start_offset;
        let bad = |reason: String| dataset_error(&path, format!("chunk at {offset}: {reason}"));
        // Record: opcode (1 byte), length (u64 LE), body; `check_summary_bounds` has checked
        // that it lies inside the file and the chunk length against the writer's.
        let mut record =
            vec![0u8; usize::try_from(chunk.chunk_length).map_err(|e| bad(e.to_string()))?];
        open.file
            .seek(SeekFrom::Start(offset))
            .and_then(|_| open.file.read_exact(&mut record))
            .map_err(|e| bad(format!("reading: {e}")))?;
        if record.first() != Some(&op::CHUNK) {
            return Err(bad("not a chunk record".into()));
        }
        let body = record.get(9..).unwrap_or_default();
        let Record::Chunk { header, data } =
            mcap::read::parse_record(op::CHUNK, body).map_err(|e| bad(e.to_string()))?
        else {
            return Err(bad("not a chunk record".into()));
        };
        // The decompressor sizes its buffer from the record's own header, which
        // `check_summary_bounds` has not seen: it must agree with the (checked) chunk index,
        // or a corrupt header asks for an allocation of any size.
        if header.uncompressed_size != chunk.uncompressed_size
            || header.compressed_size != chunk.compressed_size
            || header.compression != chunk.compression
        {
            return Err(bad(format!(
                "chunk header ({} bytes, {} compressed, {:?}) disagrees with the summary's index \
                 ({} bytes, {} compressed, {:?})",
                header.uncompressed_size,
                header.compressed_size,
                header.compression,
                chunk.uncompressed_size,
                chunk.compressed_size,
                chunk.compression
            )));
        }
        let messages = chunk_messages(&header, &data).map_err(bad)?;
        let bytes = messages.iter().map(|(_, _, data)| data.len()).sum();
        while !self.chunks.is_empty() && self.chunk_bytes + bytes > CHUNK_CACHE_BYTES {
            if let Some(old) = self.chunks.pop_front() {
                self.chunk_bytes -= old.bytes;
            }
        }
        self.chunk_bytes += bytes;
        self.decompressed += 1;
        self.chunks.push_back(DecodedChunk {
            shard,
            offset,
            messages,
            bytes,
        });
        Ok(self.chunks.len() - 1)
    }
}

fn read_summary(path: &Path, file: &mut File, size: u64) -> Result<mcap::Summary, DatasetError> {
    let not_ours =
        |reason: String| dataset_error(path, format!("not a complete MCAP shard: {reason}"));
    let mut reader =
        SummaryReader::new_with_options(SummaryReaderOptions::default().with_file_size(size));
    while let Some(event) = reader.next_event() {
        match event.map_err(|e| not_ours(e.to_string()))? {
            SummaryReadEvent::ReadRequest(need) => {
                let read = file
                    .read(reader.insert(need))
                    .map_err(|e| not_ours(e.to_string()))?;
                reader.notify_read(read);
            }
            SummaryReadEvent::SeekRequest(to) => {
                let pos = file.seek(to).map_err(|e| not_ours(e.to_string()))?;
                reader.notify_seeked(pos);
            }
        }
    }
    reader
        .finish()
        .ok_or_else(|| not_ours("it has no summary section (truncated?)".into()))
}

/// The messages `(log_time, channel_id, data)` of one chunk record, in file order.
///
/// The chunk decompresses into at most `header.uncompressed_size` bytes (which the caller
/// has checked against the summary's bounded index), must fill exactly that, must match its
/// CRC when the writer stored one, and every record in it must fit in what is left.
fn chunk_messages(
    header: &mcap::records::ChunkHeader,
    data: &[u8],
) -> Result<Vec<(u64, u16, Vec<u8>)>, String> {
    let expected = usize::try_from(header.uncompressed_size).map_err(|e| e.to_string())?;
    let raw: std::borrow::Cow<'_, [u8]> = match header.compression.as_str() {
        "zstd" => zstd::bulk::decompress(data, expected)
            .map_err(|e| format!("zstd: {e}"))?
            .into(),
        "" => data.into(),
        other => return Err(format!("compression {other:?} is not one a dump writes")),
    };
    if raw.len() != expected {
        return Err(format!(
            "decompressed to {} bytes, the header says {expected}",
            raw.len()
        ));
    }
    if header.uncompressed_crc != 0 && crc32fast::hash(&raw) != header.uncompressed_crc {
        return Err("CRC of the decompressed records does not match".into());
    }
    let mut messages = Vec::new();
    let mut rest: &[u8] = &raw;
    while !rest.is_empty() {
        // Record: opcode (1 byte), length (u64 LE), body.
        let (&opcode, after) = rest.split_first().ok_or("empty record")?;
        let (len, after) = after
            .split_first_chunk::<8>()
            .ok_or_else(|| format!("record header cut short ({} bytes left)", rest.len()))?;
        let len = usize::try_from(u64::from_le_bytes(*len))
            .ok()
            .filter(|&len| len <= after.len())
            .ok_or_else(|| {
                format!(
                    "a record claims {} bytes, {} are left in the chunk",
                    u64::from_le_bytes(*len),
                    after.len()
                )
            })?;
        let (body, next) = after.split_at(len);
        rest = next;
        if opcode == op::MESSAGE {
            if let Record::Message { header, data } =
                mcap::read::parse_record(opcode, body).map_err(|e| e.to_string())?
            {
                messages.push((header.log_time, header.channel_id, data.into_owned()));
            }
        }
    }
    Ok(messages)
}

/// The chunk and metadata indexes of a shard's summary must lie inside the file, and no
/// chunk may claim more uncompressed bytes than the writer can put in one (its chunk size
/// plus one message: an image of the config's resolution, or a ground truth document).
/// These fields size buffers that are allocated before anything is read (here, and in the
/// MCAP crate's decompressor), so a corrupt summary would otherwise abort the process on a
/// failed allocation instead of giving an error. Found by `fuzz/fuzz_targets/mcap_reader.rs`.
fn check_summary_bounds(
    path: &Path,
    summary: &mcap::Summary,
    size: u64,
    config: &SceneConfig,
) -> Result<(), DatasetError> {
    let bad = |reason: String| dataset_error(path, format!("corrupt MCAP summary: {reason}"));
    let [w, h] = config.resolution;
    let max_uncompressed = CHUNK_SIZE_BYTES + (16 * u64::from(w) * u64::from(h)).max(64 << 20);
    for c in &summary.chunk_indexes {
        let end = c.chunk_start_offset.checked_add(c.chunk_length);
        if end.is_none_or(|e| e > size) || c.compressed_size > c.chunk_length {
            return Err(bad(format!(
                "chunk at {} of {} bytes ({} compressed) does not fit the {size}-byte file",
                c.chunk_start_offset, c.chunk_length, c.compressed_size
            )));
        }
        if c.uncompressed_size > max_uncompressed {
            return Err(bad(format!(
                "chunk at {} claims {} uncompressed bytes, more than the {max_uncompressed} a dump writes",
                c.chunk_start_offset, c.uncompressed_size
            )));
        }
    }
    for m in &summary.metadata_indexes {
        if m.offset.checked_add(m.length).is_none_or(|e| e > size) {
            return Err(bad(format!(
                "metadata `{}` at {} of {} bytes does not fit the {size}-byte file",
                m.name, m.offset, m.length
            )));
        }
    }
    Ok(())
}

/// Check that the shard carries the `circumspect` metadata record.
fn check_metadata(
    path: &Path,
    file: &mut File,
    summary: &mcap::Summary,
) -> Result<(), DatasetError> {
    let Some(index) = summary
        .metadata_indexes
        .iter()
        .find(|m| m.name == METADATA_NAME)
    else {
        return Err(dataset_error(
            path,
            format!("MCAP file without `{METADATA_NAME}` metadata: not a circumspect dump"),
        ));
    };
    let mut record = vec![0u8; index.length as usize];
    file.seek(SeekFrom::Start(index.offset))
        .and_then(|_| file.read_exact(&mut record))
        .map_err(|e| dataset_error(path, format!("reading metadata: {e}")))?;
    // Record: opcode (1 byte), length (u64 LE), body.
    let body = record.get(9..).unwrap_or_default();
    match record.first().map(|&op| mcap::read::parse_record(op, body)) {
        Some(Ok(mcap::records::Record::Metadata(m)))
            if m.name == METADATA_NAME && m.metadata.contains_key("config") =>
        {
            Ok(())
        }
        _ => Err(dataset_error(
            path,
            "malformed `circumspect` metadata record",
        )),
    }
}
