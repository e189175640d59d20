//! Batched active-vision episodes: views, labels, Hungarian matching, rewards, success rate, datasets.
