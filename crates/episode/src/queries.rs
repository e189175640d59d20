//! Per-episode queries of the streams that take a (shape, colour) input.
//!
//! Drawn once per episode from the episode's own random stream, so that the same
//! `(seed, scene index)` always asks the same questions. Balanced: about
//! half of the `exists` queries name an absent pair; `on_top` and `below_shape` queries
//! prefer objects that take part in a stack.

use circumspect_scene::{Colour, Scene, SceneConfig, SceneRng, Shape};

/// Share of `exists` queries that name a present pair.
const EXISTS_PRESENT_SHARE: f32 = 0.5;
/// Share of `on_top` / `below_shape` queries that name a stack member when there is one.
const STACK_SHARE: f32 = 0.75;

/// The queries of one episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Queries {
    /// `exists`: the pair asked about (present or not).
    pub exists: (Shape, Colour),
    /// `locate`: the object asked about.
    pub locate: usize,
    /// `on_top`: the object whose top is asked about.
    pub on_top: usize,
    /// `below_shape`: the object whose support is asked about.
    pub below_shape: usize,
    /// `screen`: the object whose image position is asked about.
    pub screen: usize,
}

impl Queries {
    /// Draw the queries of an episode on `scene`.
    pub fn draw(scene: &Scene, config: &SceneConfig, rng: &mut SceneRng) -> Self {
        let n = scene.objects.len() as u64;
        let mut any = || rng.below(n) as usize;
        let locate = any();
        let screen = any();
        let uniform_on_top = any();
        let uniform_below = any();
        let exists = if rng.chance(EXISTS_PRESENT_SHARE) {
            let o = &scene.objects[rng.below(n) as usize];
            (o.shape, o.colour)
        } else {
            let absent: Vec<(Shape, Colour)> = config
                .shapes
                .iter()
                .flat_map(|&s| config.colours.iter().map(move |&c| (s, c)))
                .filter(|&(s, c)| !scene.exists(s, c))
                .collect();
            if absent.is_empty() {
                let o = &scene.objects[rng.below(n) as usize];
                (o.shape, o.colour)
            } else {
                absent[rng.below(absent.len() as u64) as usize]
            }
        };
        let stacked = !scene.rests_on.is_empty();
        let k = scene.rests_on.len() as u64;
        let on_top = if stacked && rng.chance(STACK_SHARE) {
            scene.rests_on[rng.below(k) as usize].1
        } else {
            uniform_on_top
        };
        let below_shape = if stacked && rng.chance(STACK_SHARE) {
            scene.rests_on[rng.below(k) as usize].0
        } else {
            uniform_below
        };
        Self {
            exists,
            locate,
            on_top,
            below_shape,
            screen,
        }
    }
}
