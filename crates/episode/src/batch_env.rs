//! `BatchEnv`: `num_envs` active-vision episodes stepped together.
//!
//! Each env holds one scene, a current view and the episode's queries. Every episode runs
//! exactly `steps` frames: `reset` gives frame 0 from a seeded random start view, and
//! `steps − 1` calls of `step` give the rest. The current views of all envs are fetched
//! from the [`FrameSource`] in one batch, except the views an env has already observed in
//! its episode, which come from its view cache (byte-identical, see `view_cache`).

use std::sync::Arc;

use circumspect_render::Frames;
use circumspect_scene::{CameraRig, Scene, SceneConfig, SceneRng};

use crate::error::EpisodeError;
use crate::frame_source::FrameSource;
use crate::queries::Queries;
use crate::step_labels::StepLabels;
use crate::view_cache::{ViewCache, ViewCacheStats, DEFAULT_VIEW_CACHE};

/// Scene indices of the validation split start here; the train split uses
/// `0..VAL_FIRST_INDEX`.
pub const VAL_FIRST_INDEX: u64 = 1 << 39;
/// Scene indices of the test split start here; the validation split uses
/// `VAL_FIRST_INDEX..TEST_FIRST_INDEX`.
pub const TEST_FIRST_INDEX: u64 = 1 << 40;
/// Random-stream purpose of episode draws (start view, queries).
const PURPOSE_EPISODE: u64 = 1;

/// Which scene indices episodes draw from. The ranges never overlap: training, choosing
/// settings and checkpoints (validation), and reported numbers (test) see disjoint scenes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Split {
    /// Indices `0, 1, 2, ...`.
    Train,
    /// Indices `VAL_FIRST_INDEX, VAL_FIRST_INDEX + 1, ...`.
    Val,
    /// Indices `TEST_FIRST_INDEX, TEST_FIRST_INDEX + 1, ...`.
    Test,
}

impl Split {
    /// Parse `train` / `val` / `test`.
    ///
    /// # Errors
    /// `InvalidArgument` naming `split`.
    pub fn from_name(name: &str) -> Result<Self, EpisodeError> {
        match name {
            "train" => Ok(Split::Train),
            "val" => Ok(Split::Val),
            "test" => Ok(Split::Test),
            other => Err(EpisodeError::InvalidArgument {
                name: "split",
                reason: format!("expected `train`, `val` or `test`, got `{other}`"),
            }),
        }
    }

    /// Lower-case name, as `from_name` takes it.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }

    /// First scene index of the split.
    #[must_use]
    pub fn first_index(self) -> u64 {
        match self {
            Split::Train => 0,
            Split::Val => VAL_FIRST_INDEX,
            Split::Test => TEST_FIRST_INDEX,
        }
    }
}

/// One camera move: steps along the ring (wrapping) and rings up/down (clamped).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Move {
    /// Steps along the ring; positive is counter-clockwise.
    pub d_azimuth: i64,
    /// Rings up (positive) or down; 0 with a single ring.
    pub d_ring: i64,
}

/// Configuration of a batch of episodes.
#[derive(Debug, Clone, PartialEq)]
pub struct EnvConfig {
    /// Episodes stepped together.
    pub num_envs: usize,
    /// Frames per episode `T`.
    pub steps: usize,
    /// The action set: action `a` applies `actions[a]`.
    pub actions: Vec<Move>,
    /// Generator seed of the scenes and of the episodes.
    pub seed: u64,
    /// Scene index range.
    pub split: Split,
    /// Views kept per env for revisits within an episode (0: fetch every view from the
    /// source). Memory: about `view_cache + 1` batches of frames (8 bytes per pixel).
    pub view_cache: usize,
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            num_envs: 1,
            steps: 14,
            actions: [-5, -2, -1, 0, 1, 2, 5]
                .into_iter()
                .map(|d_azimuth| Move {
                    d_azimuth,
                    d_ring: 0,
                })
                .collect(),
            seed: 0,
            split: Split::Train,
            view_cache: DEFAULT_VIEW_CACHE,
        }
    }
}

impl EnvConfig {
    /// Check the fields; the error names the first one at fault.
    ///
    /// # Errors
    /// `InvalidArgument`.
    pub fn validate(&self) -> Result<(), EpisodeError> {
        let bad = |name: &'static str, reason: String| {
            Err(EpisodeError::InvalidArgument { name, reason })
        };
        if self.num_envs == 0 || self.num_envs > 65_536 {
            return bad(
                "num_envs",
                format!("must be in 1..=65536, got {}", self.num_envs),
            );
        }
        if self.steps < 1 || self.steps > 100_000 {
            return bad(
                "steps",
                format!("must be in 1..=100000, got {}", self.steps),
            );
        }
        if self.actions.is_empty() {
            return bad("actions", "the action set is empty".into());
        }
        Ok(())
    }
}

/// What `reset`, `step` and `peek` return: the frames of every env's (new) view and its labels.
#[derive(Debug, Clone)]
pub struct StepOutput {
    /// Colour, depth and mask of the current view of each env, `[B, ...]`.
    pub frames: Frames,
    /// Labels of the current view of each env.
    pub labels: StepLabels,
    /// Frame number within the episode: 0 after `reset`, `steps − 1` at the last frame.
    pub frame: usize,
    /// Whether this was the episode's last frame.
    pub done: bool,
}

struct EnvState {
    scene: Arc<Scene>,
    view: usize,
    queries: Queries,
}

/// A batch of synchronous episodes over scenes of one `SceneConfig`.
pub struct BatchEnv<S: FrameSource> {
    scene_config: SceneConfig,
    config: EnvConfig,
    rig: CameraRig,
    source: S,
    seed: u64,
    round: u64,
    frame: usize,
    envs: Vec<EnvState>,
    cache: ViewCache,
}

impl<S: FrameSource> BatchEnv<S> {
    /// A batch over `source`. Nothing is generated or rendered before `reset`.
    ///
    /// # Errors
    /// `Scene` (`InvalidConfig`) or `InvalidArgument` for bad configs.
    pub fn new(
        scene_config: SceneConfig,
        config: EnvConfig,
        source: S,
    ) -> Result<Self, EpisodeError> {
        scene_config.validate()?;
        config.validate()?;
        if scene_config.n_rings() == 1 && config.actions.iter().any(|m| m.d_ring != 0) {
            return Err(EpisodeError::InvalidArgument {
                name: "actions",
                reason: "moves between rings need several rings (elevations_deg)".into(),
            });
        }
        let rig = CameraRig::from_config(&scene_config);
        let cache = ViewCache::new(config.view_cache);
        Ok(Self {
            seed: config.seed,
            scene_config,
            config,
            rig,
            source,
            round: 0,
            frame: 0,
            envs: Vec::new(),
            cache,
        })
    }

    /// The scene config.
    #[must_use]
    pub fn scene_config(&self) -> &SceneConfig {
        &self.scene_config
    }

    /// The env config.
    #[must_use]
    pub fn config(&self) -> &EnvConfig {
        &self.config
    }

    /// The view each action leads to from each view: row `v`, column `a` is where action
    /// `a` moves a camera at view `v` (the rule `step` applies), `[total_views][n_actions]`.
    #[must_use]
    pub fn view_table(&self) -> Vec<Vec<usize>> {
        (0..self.rig.views.len())
            .map(|v| {
                self.config
                    .actions
                    .iter()
                    .map(|m| self.rig.step(v, m.d_azimuth, m.d_ring))
                    .collect()
            })
            .collect()
    }

    /// The camera rig.
    #[must_use]
    pub fn rig(&self) -> &CameraRig {
        &self.rig
    }

    /// The frame source.
    #[must_use]
    pub fn source(&self) -> &S {
        &self.source
    }

    /// How many observed views came from the view cache and how many from the source,
    /// since the env was built.
    #[must_use]
    pub fn view_cache_stats(&self) -> ViewCacheStats {
        self.cache.stats()
    }

    /// The current frame number (0 right after `reset`).
    #[must_use]
    pub fn frame(&self) -> usize {
        self.frame
    }

    /// The scenes of the current episodes (empty before the first `reset`).
    #[must_use]
    pub fn scenes(&self) -> Vec<Arc<Scene>> {
        self.envs.iter().map(|e| Arc::clone(&e.scene)).collect()
    }

    /// Current view of each env.
    #[must_use]
    pub fn views(&self) -> Vec<usize> {
        self.envs.iter().map(|e| e.view).collect()
    }

    /// Scene index that env `env` uses in episode round `round` of the current seed.
    #[must_use]
    pub fn scene_index(&self, round: u64, env: usize) -> u64 {
        self.config.split.first_index() + round * self.config.num_envs as u64 + env as u64
    }

    /// Start new episodes in every env. With `seed`, restart the scene sequence of that seed
    /// (round 0); without, continue with the next scenes.
    ///
    /// # Errors
    /// When scenes or frames cannot be produced.
    pub fn reset(&mut self, seed: Option<u64>) -> Result<StepOutput, EpisodeError> {
        if let Some(seed) = seed {
            self.seed = seed;
            self.round = 0;
        }
        let indices: Vec<u64> = (0..self.config.num_envs)
            .map(|e| self.scene_index(self.round, e))
            .collect();
        let scenes = self
            .source
            .scenes(&self.scene_config, self.seed, &indices)?;
        self.round += 1;
        let n_total = self.rig.views.len() as u64;
        self.envs = scenes
            .into_iter()
            .map(|scene| {
                let mut rng = SceneRng::new(self.seed, scene.index, PURPOSE_EPISODE);
                let view = rng.below(n_total) as usize;
                let queries = Queries::draw(&scene, &self.scene_config, &mut rng);
                EnvState {
                    scene,
                    view,
                    queries,
                }
            })
            .collect();
        self.frame = 0;
        self.cache.clear(self.envs.len());
        let views = self.views();
        self.observe(&views)
    }

    fn check_actions(&self, actions: &[usize]) -> Result<Vec<usize>, EpisodeError> {
        if self.envs.is_empty() {
            return Err(EpisodeError::NotReset);
        }
        if actions.len() != self.config.num_envs {
            return Err(EpisodeError::Shape {
                what: "actions",
                expected: format!("[{}] (one per env)", self.config.num_envs),
                got: format!("[{}]", actions.len()),
            });
        }
        let n = self.config.actions.len();
        actions
            .iter()
            .zip(&self.envs)
            .enumerate()
            .map(|(env, (&a, state))| {
                let m = self
                    .config
                    .actions
                    .get(a)
                    .ok_or(EpisodeError::InvalidAction {
                        env,
                        action: a as i64,
                        n_actions: n,
                    })?;
                Ok(self.rig.step(state.view, m.d_azimuth, m.d_ring))
            })
            .collect()
    }

    /// Apply one action per env (indices into the action set) and observe the new views.
    ///
    /// # Errors
    /// `NotReset`, `Shape` (wrong number of actions), `InvalidAction`, `EpisodeOver` (the
    /// episode already showed its `steps` frames); nothing changes on error.
    pub fn step(&mut self, actions: &[usize]) -> Result<StepOutput, EpisodeError> {
        if !self.envs.is_empty() && self.frame + 1 >= self.config.steps {
            return Err(EpisodeError::EpisodeOver {
                steps: self.config.steps,
            });
        }
        let views = self.check_actions(actions)?;
        let output = self.observe_at(&views, self.frame + 1)?;
        for (state, view) in self.envs.iter_mut().zip(views) {
            state.view = view;
        }
        self.frame += 1;
        Ok(output)
    }

    /// What `step(actions)` would observe, without moving (for one-step lookahead).
    ///
    /// # Errors
    /// As `step`, except that peeking after the last frame is allowed.
    pub fn peek(&mut self, actions: &[usize]) -> Result<StepOutput, EpisodeError> {
        let views = self.check_actions(actions)?;
        self.observe_at(&views, self.frame + 1)
    }

    fn observe(&mut self, views: &[usize]) -> Result<StepOutput, EpisodeError> {
        self.observe_at(views, self.frame)
    }

    fn observe_at(&mut self, views: &[usize], frame: usize) -> Result<StepOutput, EpisodeError> {
        let (envs, source, rig) = (&self.envs, &mut self.source, &self.rig);
        let frames = self.cache.frames(views, |misses| {
            let requests: Vec<(&Scene, usize)> = misses
                .iter()
                .map(|&k| (envs[k].scene.as_ref(), views[k]))
                .collect();
            source.frames(rig, &requests)
        })?;
        let mut labels = StepLabels::with_capacity(self.envs.len(), self.scene_config.max_objects);
        let pixels = frames.pixels_per_view();
        for (k, (state, &view)) in self.envs.iter().zip(views).enumerate() {
            let mask = frames.mask.get(k * pixels..(k + 1) * pixels).ok_or(
                EpisodeError::InvalidArgument {
                    name: "frames",
                    reason: format!(
                        "the source returned {} views for {} requests",
                        frames.count,
                        views.len()
                    ),
                },
            )?;
            labels.push(&state.scene, &self.rig, view, &state.queries, mask)?;
        }
        Ok(StepOutput {
            frames,
            labels,
            frame,
            done: frame + 1 >= self.config.steps,
        })
    }
}
