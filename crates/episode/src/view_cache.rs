//! `ViewCache`: the frames each env has already observed in its current episode.
//!
//! A view's frame is a pure function of (scene, view index): rendering is deterministic and
//! a view's bytes do not depend on its batch-mates, and a dataset stores each view once. So
//! when an episode comes back to a view (a "stay" action, a step back and forth, an oracle's
//! lookahead), `BatchEnv` copies the frame from here instead of asking its `FrameSource`
//! again, and the copy is byte-identical to what the source would have returned. Under a
//! random policy about 39 % of the steps of a 14-frame episode on the default 36-view ring
//! revisit a view. The cache keeps at most `capacity` views per env, dropping the least
//! recently observed one; `BatchEnv` clears it at every reset. Cached views live in the
//! batches the source returned (shared, not copied), and every answer is one copy of its
//! views, so a call costs one memory copy of the batch and fetches only the misses. It does
//! not render, read files, or compute labels, and knows nothing of scenes: the env index and
//! the view index are its whole key.

use std::sync::Arc;

use circumspect_render::Frames;

use crate::error::EpisodeError;

/// Views kept per env unless configured otherwise: under a random policy over the default
/// action set, 8 catch all but 0.2 % of the revisits of a 14-frame episode.
pub const DEFAULT_VIEW_CACHE: usize = 8;

/// One cached view: image `index` of a batch of frames the source returned. Entries share
/// their batch, so caching a fetched view copies nothing; a batch is freed with its last
/// entry.
#[derive(Debug)]
struct Entry {
    view: usize,
    batch: Arc<Frames>,
    index: usize,
}

/// How often observed views came from the cache, since the env was built.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ViewCacheStats {
    /// Views copied from the cache.
    pub hits: u64,
    /// Views fetched from the frame source.
    pub misses: u64,
}

/// Per-env least-recently-observed caches of frames (see the module doc).
#[derive(Debug)]
pub(crate) struct ViewCache {
    capacity: usize,
    /// Per env, its entries, least recently observed first.
    envs: Vec<Vec<Entry>>,
    stats: ViewCacheStats,
}

impl ViewCache {
    /// An empty cache of `capacity` views per env (0: never keeps anything).
    pub(crate) fn new(capacity: usize) -> Self {
        Self {
            capacity,
            envs: Vec::new(),
            stats: ViewCacheStats::default(),
        }
    }

    pub(crate) fn stats(&self) -> ViewCacheStats {
        self.stats
    }

    /// Forget every view (a new episode) and size for `num_envs` envs.
    pub(crate) fn clear(&mut self, num_envs: usize) {
        self.envs.clear();
        self.envs.resize_with(num_envs, Vec::new);
    }

    /// The frames of `views[env]` for every env: cached ones copied, the others from
    /// `fetch`, which gets the envs to fetch (ascending) and returns their frames in that
    /// order. Every observed view becomes the most recent entry of its env. With capacity 0
    /// the fetched frames are returned as they are; otherwise the answer is one copy of
    /// every view.
    ///
    /// # Errors
    /// `fetch`'s error, or `InvalidArgument` (naming `frames`) when it returns another
    /// number of views than asked for, or views of another size than the cached ones; the
    /// cache is unchanged then.
    pub(crate) fn frames(
        &mut self,
        views: &[usize],
        fetch: impl FnOnce(&[usize]) -> Result<Frames, EpisodeError>,
    ) -> Result<Frames, EpisodeError> {
        if self.envs.len() != views.len() {
            self.clear(views.len());
        }
        let slots: Vec<Option<usize>> = views
            .iter()
            .zip(&self.envs)
            .map(|(&view, entries)| entries.iter().position(|e| e.view == view))
            .collect();
        let misses: Vec<usize> = (0..views.len()).filter(|&k| slots[k].is_none()).collect();
        let fresh = if misses.is_empty() {
            None
        } else {
            let frames = fetch(&misses)?;
            if frames.count != misses.len() {
                return Err(frames_error(format!(
                    "the source returned {} views for {} requests",
                    frames.count,
                    misses.len()
                )));
            }
            if self.capacity == 0 {
                self.stats.misses += misses.len() as u64;
                return Ok(frames);
            }
            Some(Arc::new(frames))
        };
        let out = self.assemble(&slots, fresh.as_deref())?;
        self.stats.hits += (views.len() - misses.len()) as u64;
        self.stats.misses += misses.len() as u64;
        self.remember(views, &slots, fresh.as_ref());
        Ok(out)
    }

    /// Each env's view from its cache slot, or the next of `fresh` (which holds the misses
    /// in env order), copied into one new batch.
    fn assemble(
        &self,
        slots: &[Option<usize>],
        fresh: Option<&Frames>,
    ) -> Result<Frames, EpisodeError> {
        // Every cached batch passed this check when it came in, so one of them stands for
        // all; only the fresh one can differ.
        let cached = slots
            .iter()
            .enumerate()
            .find_map(|(env, slot)| slot.map(|i| &*self.envs[env][i].batch));
        let (width, height) = match (cached, fresh) {
            (Some(c), Some(f)) if (c.width, c.height) != (f.width, f.height) => {
                return Err(frames_error(format!(
                    "the source returned {}×{} views, the cached views are {}×{}",
                    f.width, f.height, c.width, c.height
                )));
            }
            (Some(f), _) | (None, Some(f)) => (f.width, f.height),
            (None, None) => (0, 0),
        };
        let pixels = width as usize * height as usize;
        let count = slots.len();
        let mut out = Frames {
            width,
            height,
            count,
            rgb: Vec::with_capacity(3 * pixels * count),
            depth_m: Vec::with_capacity(pixels * count),
            mask: Vec::with_capacity(pixels * count),
        };
        let mut next_fresh = 0;
        for (env, slot) in slots.iter().enumerate() {
            let view = if let Some(i) = slot {
                let e = &self.envs[env][*i];
                e.batch.view(e.index)
            } else {
                next_fresh += 1;
                fresh.and_then(|f| f.view(next_fresh - 1))
            }
            .ok_or_else(|| frames_error("the source returned fewer images than views".into()))?;
            out.rgb.extend_from_slice(view.rgb);
            out.depth_m.extend_from_slice(view.depth_m);
            out.mask.extend_from_slice(view.mask);
        }
        Ok(out)
    }

    /// Make every env's observed view the most recent entry of its env (a fetched one
    /// shares `fresh`), evicting the least recent one of a full env.
    fn remember(&mut self, views: &[usize], slots: &[Option<usize>], fresh: Option<&Arc<Frames>>) {
        let mut next_fresh = 0;
        for (env, (&view, slot)) in views.iter().zip(slots).enumerate() {
            let entries = &mut self.envs[env];
            let entry = match (slot, fresh) {
                (Some(i), _) => entries.remove(*i),
                (None, Some(batch)) => {
                    if entries.len() >= self.capacity {
                        entries.remove(0);
                    }
                    next_fresh += 1;
                    Entry {
                        view,
                        batch: Arc::clone(batch),
                        index: next_fresh - 1,
                    }
                }
                (None, None) => continue,
            };
            entries.push(entry);
        }
    }
}

fn frames_error(reason: String) -> EpisodeError {
    EpisodeError::InvalidArgument {
        name: "frames",
        reason,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Frames of the given views at 2×1 pixels, every byte derived from (tag, view).
    fn frames_of(tag: u8, views: &[usize]) -> Frames {
        let mut f = Frames {
            width: 2,
            height: 1,
            count: views.len(),
            ..Frames::default()
        };
        for &v in views {
            let b = tag.wrapping_mul(31).wrapping_add(v as u8);
            f.rgb.extend_from_slice(&[b; 6]);
            f.depth_m.extend_from_slice(&[f32::from(b); 2]);
            f.mask.extend_from_slice(&[b; 2]);
        }
        f
    }

    /// A fetch that renders `views[env]` of "scene" `tag` and records what it was asked.
    fn fetch<'a>(
        tag: u8,
        views: &'a [usize],
        asked: &'a mut Vec<usize>,
    ) -> impl FnOnce(&[usize]) -> Result<Frames, EpisodeError> + 'a {
        move |envs: &[usize]| {
            asked.extend_from_slice(envs);
            let wanted: Vec<usize> = envs.iter().map(|&e| views[e]).collect();
            Ok(frames_of(tag, &wanted))
        }
    }

    fn observe(cache: &mut ViewCache, views: &[usize]) -> (Frames, Vec<usize>) {
        let mut asked = Vec::new();
        let out = cache.frames(views, fetch(7, views, &mut asked)).unwrap();
        (out, asked)
    }

    #[test]
    fn hits_are_copies_of_what_the_source_returned_and_misses_keep_env_order() {
        let mut cache = ViewCache::new(3);
        cache.clear(3);
        let (first, asked) = observe(&mut cache, &[4, 5, 6]);
        assert_eq!(asked, vec![0, 1, 2]);
        assert_eq!(first, frames_of(7, &[4, 5, 6]));
        // Env 0 stays, env 1 moves, env 2 stays: only env 1 is fetched.
        let (second, asked) = observe(&mut cache, &[4, 9, 6]);
        assert_eq!(asked, vec![1]);
        assert_eq!(second, frames_of(7, &[4, 9, 6]));
        // Env 1 steps back to a view it has seen.
        let (third, asked) = observe(&mut cache, &[4, 5, 6]);
        assert!(asked.is_empty());
        assert_eq!(third, first);
        assert_eq!(cache.stats(), ViewCacheStats { hits: 5, misses: 4 });
    }

    #[test]
    fn the_least_recently_observed_view_is_evicted() {
        let mut cache = ViewCache::new(2);
        cache.clear(1);
        for v in [1, 2, 1, 3] {
            observe(&mut cache, &[v]);
        }
        // 2 was the least recent when 3 came in; 1 was refreshed by its revisit.
        assert!(observe(&mut cache, &[1]).1.is_empty());
        assert_eq!(observe(&mut cache, &[2]).1, vec![0]);
    }

    #[test]
    fn capacity_zero_keeps_nothing_and_clear_forgets() {
        let mut cache = ViewCache::new(0);
        cache.clear(2);
        observe(&mut cache, &[1, 2]);
        assert_eq!(observe(&mut cache, &[1, 2]).1, vec![0, 1]);
        let mut cache = ViewCache::new(4);
        cache.clear(2);
        observe(&mut cache, &[1, 2]);
        cache.clear(2);
        assert_eq!(observe(&mut cache, &[1, 2]).1, vec![0, 1]);
    }

    #[test]
    fn a_source_that_returns_the_wrong_views_is_an_error_and_changes_nothing() {
        let mut cache = ViewCache::new(4);
        cache.clear(2);
        observe(&mut cache, &[1, 2]);
        let short = cache.frames(&[1, 3], |_| Ok(frames_of(7, &[])));
        assert!(matches!(
            short,
            Err(EpisodeError::InvalidArgument { name: "frames", .. })
        ));
        let mut wide = frames_of(7, &[3]);
        wide.width = 1;
        wide.height = 2;
        let resized = cache.frames(&[1, 3], |_| Ok(wide));
        assert!(matches!(
            resized,
            Err(EpisodeError::InvalidArgument { name: "frames", .. })
        ));
        assert_eq!(cache.stats(), ViewCacheStats { hits: 0, misses: 2 });
        assert_eq!(observe(&mut cache, &[1, 3]).1, vec![1]);
    }
}
