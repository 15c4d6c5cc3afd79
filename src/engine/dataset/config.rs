//! The generation config (RON): what to randomise and how much to make.

use crate::core::manipulation::{KnifeSpec, Range, Ranges};
use crate::core::mesh::Tessellation;
use crate::core::scene::{CameraSpec, Kitchen, PhysicsSpec, Rgb, WorldSettings};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// An ingredient kind the generator may draw.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Kind {
    /// A box.
    Cuboid,
    /// A flat-ended cylinder.
    Cylinder,
    /// A cylinder with rounded ends.
    Cucumber,
    /// A tapered root.
    Carrot,
    /// An ellipsoid.
    Potato,
}

/// Ranges the ingredient is drawn from (uniformly), metres and radians.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IngredientRanges {
    /// Kinds to draw from, uniformly.
    pub kinds: Vec<Kind>,
    /// Length along the long axis (cuboid x, cylinder, cucumber, carrot, potato x), metres.
    pub length: Range,
    /// Radius (cylinder, cucumber, carrot thick end), metres.
    pub radius: Range,
    /// Carrot tip radius as a fraction of its radius.
    pub tip_fraction: Range,
    /// Cuboid and potato width (y) and height (z) as fractions of the length.
    pub cross_fraction: Range,
    /// Skin colour: each channel drawn from its range (sRGB).
    pub skin: ColourRange,
    /// Flesh colour.
    pub flesh: ColourRange,
    /// Centre position on the board, x (metres, board coordinates).
    pub x: Range,
    /// Centre position on the board, y.
    pub y: Range,
    /// Heading, radians.
    pub yaw: Range,
}

/// A colour range per sRGB channel.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ColourRange {
    /// Lowest colour.
    pub min: Rgb,
    /// Highest colour.
    pub max: Rgb,
}

impl Default for IngredientRanges {
    fn default() -> Self {
        Self {
            kinds: vec![Kind::Cuboid, Kind::Cylinder, Kind::Cucumber, Kind::Carrot, Kind::Potato],
            length: Range(0.07, 0.16),
            radius: Range(0.014, 0.025),
            tip_fraction: Range(0.2, 0.45),
            cross_fraction: Range(0.35, 0.6),
            skin: ColourRange { min: Rgb(0.1, 0.1, 0.05), max: Rgb(0.9, 0.7, 0.4) },
            flesh: ColourRange { min: Rgb(0.75, 0.7, 0.45), max: Rgb(1.0, 0.95, 0.85) },
            x: Range(-0.04, 0.04),
            y: Range(-0.03, 0.03),
            yaw: Range(-0.5, 0.5),
        }
    }
}

/// A data-set generation config: its name, seed and size, the world its
/// samples are made in (the scene's [`WorldSettings`]), and how samples
/// are drawn. Written flat in a `.ron` file (`GenerateConfigRepr`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(from = "GenerateConfigRepr", into = "GenerateConfigRepr")]
pub struct GenerateConfig {
    /// Name of the data set.
    pub name: String,
    /// Seed of everything random; with the config it fixes every byte.
    pub seed: u64,
    /// Number of samples.
    pub samples: u64,
    /// Samples per shard file.
    pub shard_size: u64,
    /// Kitchen, camera (its resolution is the data set's), knife, physics,
    /// tessellation and the manipulation ranges (what the network sees as
    /// [-1, 1]).
    pub world: WorldSettings,
    /// How ingredients are drawn.
    pub ingredients: IngredientRanges,
    /// Earlier random cuts before the recorded one: drawn uniformly from
    /// `min..=max` (0: single cuts only).
    pub earlier_cuts: (u32, u32),
    /// Samples as episodes: the ids `e·L .. e·L + L` (`L = max - min + 1`
    /// of `earlier_cuts`) are the successive cuts of one world, sample `k`
    /// of an episode made after `min + k` earlier cuts, its pre-state the
    /// state its predecessor's cut left. Each sample costs one cut and one
    /// render instead of up to `max + 1` cuts and two renders; the earlier
    /// cuts keep their uniform spread, and an episode's samples share their
    /// ingredient and their split (see [`GenerateConfig::episode_first`]).
    pub episodes: bool,
    /// Longest settle after placing and after each cut, seconds (a settle
    /// ends as soon as every body sleeps).
    pub settle_seconds: f64,
    /// Draws of a sample before it is given up (each rejected draw is counted).
    pub max_attempts: u32,
    /// Draws of a manipulation before a cut is given up as infeasible.
    pub max_cut_attempts: u32,
}

/// A generation config as written in a `.ron` file: [`GenerateConfig`] with
/// the world's sections flat, as in a scene file (see
/// [`crate::core::scene::SceneFileRepr`] for why it is its own struct).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename = "Generate", deny_unknown_fields)]
pub struct GenerateConfigRepr {
    /// Name of the data set.
    pub name: String,
    /// Seed of everything random; with the config it fixes every byte.
    #[serde(default)]
    pub seed: u64,
    /// Number of samples.
    pub samples: u64,
    /// Samples per shard file.
    #[serde(default = "default_shard_size")]
    pub shard_size: u64,
    /// Table and board.
    #[serde(default)]
    pub kitchen: Kitchen,
    /// Camera (its resolution is the data set's).
    #[serde(default)]
    pub camera: CameraSpec,
    /// Knife.
    #[serde(default)]
    pub knife: KnifeSpec,
    /// Physics.
    #[serde(default)]
    pub physics: PhysicsSpec,
    /// Tessellation of round ingredients.
    #[serde(default)]
    pub tessellation: Tessellation,
    /// Ranges of the manipulation parameters (what the network sees as [-1, 1]).
    #[serde(default)]
    pub manipulation_ranges: Ranges,
    /// How ingredients are drawn.
    #[serde(default)]
    pub ingredients: IngredientRanges,
    /// Earlier random cuts before the recorded one: drawn uniformly from
    /// `min..=max` (0: single cuts only).
    #[serde(default)]
    pub earlier_cuts: (u32, u32),
    /// Samples as episodes of successive cuts of one world
    /// ([`GenerateConfig::episodes`]).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub episodes: bool,
    /// Longest settle after placing and after each cut, seconds (a settle
    /// ends as soon as every body sleeps).
    #[serde(default = "default_settle")]
    pub settle_seconds: f64,
    /// Draws of a sample before it is given up (each rejected draw is counted).
    #[serde(default = "default_attempts")]
    pub max_attempts: u32,
    /// Draws of a manipulation before a cut is given up as infeasible.
    #[serde(default = "default_cut_attempts")]
    pub max_cut_attempts: u32,
}

impl From<GenerateConfigRepr> for GenerateConfig {
    fn from(r: GenerateConfigRepr) -> Self {
        let GenerateConfigRepr {
            name,
            seed,
            samples,
            shard_size,
            kitchen,
            camera,
            knife,
            physics,
            tessellation,
            manipulation_ranges,
            ingredients,
            earlier_cuts,
            episodes,
            settle_seconds,
            max_attempts,
            max_cut_attempts,
        } = r;
        let world = WorldSettings { kitchen, camera, knife, physics, tessellation, manipulation_ranges };
        Self {
            name,
            seed,
            samples,
            shard_size,
            world,
            ingredients,
            earlier_cuts,
            episodes,
            settle_seconds,
            max_attempts,
            max_cut_attempts,
        }
    }
}

impl From<GenerateConfig> for GenerateConfigRepr {
    fn from(c: GenerateConfig) -> Self {
        let GenerateConfig {
            name,
            seed,
            samples,
            shard_size,
            world,
            ingredients,
            earlier_cuts,
            episodes,
            settle_seconds,
            max_attempts,
            max_cut_attempts,
        } = c;
        let WorldSettings { kitchen, camera, knife, physics, tessellation, manipulation_ranges } = world;
        Self {
            name,
            seed,
            samples,
            shard_size,
            kitchen,
            camera,
            knife,
            physics,
            tessellation,
            manipulation_ranges,
            ingredients,
            earlier_cuts,
            episodes,
            settle_seconds,
            max_attempts,
            max_cut_attempts,
        }
    }
}

/// Most samples in one data set.
pub const MAX_SAMPLES: u64 = 100_000_000;
/// Most shard files in one data set (the manifest lists each).
pub const MAX_SHARDS: u64 = 100_000;
/// Most memory one shard may take while it is assembled, bytes.
const MAX_SHARD_BYTES: f64 = 2e9;
/// Most earlier cuts before the recorded one.
pub const MAX_EARLIER_CUTS: u32 = 16;

fn default_shard_size() -> u64 {
    256
}
fn default_settle() -> f64 {
    2.0
}
fn default_attempts() -> u32 {
    10
}
fn default_cut_attempts() -> u32 {
    40
}

/// A config that cannot be used: the same errors as a scene file's
/// (`path:line:col` for syntax and types, `path: field: ...` for values).
pub type ConfigError = crate::core::scene::SceneError;

impl GenerateConfig {
    /// Ids per episode: `max - min + 1` of `earlier_cuts` with
    /// [`GenerateConfig::episodes`], else 1 (every sample its own world).
    pub fn episode_len(&self) -> u64 {
        if self.episodes { u64::from(self.earlier_cuts.1.saturating_sub(self.earlier_cuts.0)) + 1 } else { 1 }
    }

    /// The first id of the episode that holds sample `id` (`id` itself
    /// without episodes). An episode's draws are seeded by it
    /// ([`super::draw_seed`]), and its samples take its split.
    pub fn episode_first(&self, id: u64) -> u64 {
        id - id % self.episode_len().max(1)
    }

    /// Reads and validates a config file.
    pub fn load(path: impl AsRef<Path>) -> Result<(Self, String), ConfigError> {
        let path = path.as_ref();
        let text = crate::core::scene::read_text(path)?;
        let cfg = Self::parse(&text, path)?;
        Ok((cfg, text))
    }

    /// Parses and validates config text; `path` is only used in messages.
    pub fn parse(text: &str, path: impl AsRef<Path>) -> Result<Self, ConfigError> {
        let path = path.as_ref().to_path_buf();
        let cfg: GenerateConfig = crate::core::scene::parse_ron(text, &path)?;
        cfg.validate().map_err(|(field, message)| ConfigError::Invalid { path, field, message })?;
        Ok(cfg)
    }

    /// The config with the command line's `--samples` and `--seed` applied,
    /// validated again (`path` names the config in messages).
    pub fn with_overrides(
        mut self,
        samples: Option<u64>,
        seed: Option<u64>,
        path: impl AsRef<Path>,
    ) -> Result<Self, ConfigError> {
        if let Some(n) = samples {
            self.samples = n;
        }
        if let Some(s) = seed {
            self.seed = s;
        }
        let path = path.as_ref().to_path_buf();
        self.validate().map_err(|(field, message)| {
            let field = match field.as_str() {
                "samples" if samples.is_some() => "--samples".to_string(),
                _ => field,
            };
            ConfigError::Invalid { path, field, message }
        })?;
        Ok(self)
    }

    fn validate(&self) -> Result<(), (String, String)> {
        self.validate_shards()?;
        self.validate_ingredients()?;
        self.validate_draws()?;
        self.validate_world()?;
        Ok(())
    }

    /// The samples and their shards: counts, and memory while a shard is made.
    fn validate_shards(&self) -> Result<(), (String, String)> {
        let bad = |f: &str, m: String| Err((f.to_string(), m));
        if self.samples == 0 || self.samples > MAX_SAMPLES {
            return bad(
                "samples",
                format!(
                    "{} samples asked for; give 1 to {MAX_SAMPLES} (make larger sets as several data sets)",
                    self.samples
                ),
            );
        }
        if self.shard_size == 0 {
            return bad("shard_size", "must be at least 1 sample per shard".into());
        }
        let shards = self.samples.div_ceil(self.shard_size);
        if shards > MAX_SHARDS {
            return bad(
                "shard_size",
                format!(
                    "{} samples in shards of {} make {shards} shard files, over the limit of {MAX_SHARDS}; raise shard_size",
                    self.samples, self.shard_size
                ),
            );
        }
        let r = self.world.camera.resolution;
        // A shard is assembled in memory: RGB (3 + 3 bytes) and f32 depth
        // (4 + 4) per pixel, pre and post.
        let shard_bytes =
            self.shard_size.min(self.samples) as f64 * f64::from(r.height) * f64::from(r.width) * 14.0;
        if shard_bytes > MAX_SHARD_BYTES {
            return bad(
                "shard_size",
                format!(
                    "{} samples of {}x{} a shard need {:.1} GB of memory while the shard is made; at most {:.0} GB: lower shard_size",
                    self.shard_size,
                    r.height,
                    r.width,
                    shard_bytes / 1e9,
                    MAX_SHARD_BYTES / 1e9
                ),
            );
        }
        Ok(())
    }

    /// The ingredients: kinds, and ranges that are not empty and within bounds.
    fn validate_ingredients(&self) -> Result<(), (String, String)> {
        let bad = |f: &str, m: String| Err((f.to_string(), m));
        if self.ingredients.kinds.is_empty() {
            return bad("ingredients.kinds", "no ingredient kind to draw from; list at least one of Cuboid, Cylinder, Cucumber, Carrot, Potato".into());
        }
        let i = &self.ingredients;
        for (name, r) in [
            ("ingredients.length", i.length),
            ("ingredients.radius", i.radius),
            ("ingredients.tip_fraction", i.tip_fraction),
            ("ingredients.cross_fraction", i.cross_fraction),
            ("ingredients.x", i.x),
            ("ingredients.y", i.y),
            ("ingredients.yaw", i.yaw),
        ] {
            if !(r.0.is_finite() && r.1.is_finite() && r.0 <= r.1) {
                return bad(
                    name,
                    format!(
                        "range ({}, {}) is empty or not finite; give (min, max) with min <= max",
                        r.0, r.1
                    ),
                );
            }
        }
        if i.length.0 <= 0.0
            || i.radius.0 <= 0.0
            || i.cross_fraction.0 <= 0.0
            || i.tip_fraction.0 <= 0.0
            || i.tip_fraction.1 >= 1.0
        {
            return bad("ingredients", "sizes must be positive and tip_fraction below 1".into());
        }
        for (name, r, limit) in [
            ("ingredients.length", i.length, 1.0),
            ("ingredients.radius", i.radius, 0.5),
            ("ingredients.x", i.x, 2.0),
            ("ingredients.y", i.y, 2.0),
            ("ingredients.yaw", i.yaw, std::f64::consts::TAU),
            ("ingredients.cross_fraction", i.cross_fraction, 10.0),
        ] {
            if r.0 < -limit || r.1 > limit {
                return bad(
                    name,
                    format!("range ({}, {}) reaches past +-{limit}; keep it within it", r.0, r.1),
                );
            }
        }
        Ok(())
    }

    /// The draws: earlier cuts, episodes, settles and attempts.
    fn validate_draws(&self) -> Result<(), (String, String)> {
        let bad = |f: &str, m: String| Err((f.to_string(), m));
        if self.earlier_cuts.1 > MAX_EARLIER_CUTS {
            return bad(
                "earlier_cuts",
                format!("at most {MAX_EARLIER_CUTS} earlier cuts, not {}", self.earlier_cuts.1),
            );
        }
        if self.earlier_cuts.0 > self.earlier_cuts.1 {
            return bad(
                "earlier_cuts",
                format!(
                    "({}, {}) is empty; give (min, max) with min <= max",
                    self.earlier_cuts.0, self.earlier_cuts.1
                ),
            );
        }
        if self.episodes && !self.shard_size.is_multiple_of(self.episode_len()) {
            return bad(
                "shard_size",
                format!(
                    "{} is not a multiple of the episode length {} (earlier_cuts {:?} with episodes: true): an episode must lie in one shard; make shard_size a multiple of {}",
                    self.shard_size,
                    self.episode_len(),
                    self.earlier_cuts,
                    self.episode_len()
                ),
            );
        }
        if !(self.settle_seconds > 0.0 && self.settle_seconds <= 60.0) {
            return bad("settle_seconds", format!("{} must be in (0, 60]", self.settle_seconds));
        }
        if self.max_attempts == 0 || self.max_attempts > 1000 {
            return bad("max_attempts", format!("{} must be in 1..=1000", self.max_attempts));
        }
        if self.max_cut_attempts == 0 || self.max_cut_attempts > 10_000 {
            return bad("max_cut_attempts", format!("{} must be in 1..=10000", self.max_cut_attempts));
        }
        Ok(())
    }

    /// The world, checked as a scene, and the physics steps of one draw.
    fn validate_world(&self) -> Result<(), (String, String)> {
        let bad = |f: &str, m: String| Err((f.to_string(), m));
        self.world
            .manipulation_ranges
            .validate()
            .map_err(|e| ("manipulation_ranges".to_string(), e.to_string()))?;
        // Everything else is checked as a scene (kitchen, camera, knife, physics).
        let probe = crate::core::scene::SceneFile {
            name: self.name.clone(),
            seed: self.seed,
            world: self.world,
            ingredients: vec![crate::core::scene::IngredientSpec {
                name: None,
                shape: crate::core::mesh::Shape::Cuboid { size: glam::DVec3::splat(0.02) },
                skin: Rgb(0.5, 0.5, 0.5),
                flesh: Rgb(0.5, 0.5, 0.5),
                pose: Default::default(),
            }],
            script: vec![],
        };
        crate::core::scene::Scene::from_file(probe).map_err(|e| match e {
            crate::core::scene::SceneError::Invalid { field, message, .. } => (field, message),
            other => ("config".to_string(), other.to_string()),
        })?;
        // One draw: a settle after placing and after each cut, and a stroke per cut.
        let dt = self.world.physics.dt;
        let stroke = crate::core::scene::stroke_seconds(&self.world.knife, &self.world.manipulation_ranges);
        let cuts = f64::from(self.earlier_cuts.1) + 1.0;
        let steps = ((cuts + 1.0) * self.settle_seconds + cuts * stroke) / dt;
        if steps > crate::core::scene::MAX_RUN_STEPS as f64 {
            return bad(
                "settle_seconds",
                format!(
                    "one draw may take {steps:.3e} physics steps ({} settles of {} s and {cuts} strokes at physics.dt = {dt} s), over the limit of {}: raise physics.dt or lower settle_seconds",
                    cuts + 1.0,
                    self.settle_seconds,
                    crate::core::scene::MAX_RUN_STEPS
                ),
            );
        }
        Ok(())
    }
}
