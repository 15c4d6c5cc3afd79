//! Scene files: the RON schema (what a user writes), loading with
//! `path:line:col` errors, and validation into a [`Scene`] whose values are
//! all known to be usable.
//!
//! All lengths are metres, angles radians, times seconds, colours sRGB in
//! [0, 1]. Positions on the board are board coordinates (see
//! [`crate::core::manipulation`]).

use crate::core::exit::ExitKind;
use crate::core::mesh::Mesh;
use glam::{DQuat, DVec3};
use std::path::{Path, PathBuf};

mod schema;
mod validate;

pub use schema::*;
use validate::validate;
pub use validate::{
    MAX_INGREDIENT_HEIGHT, MAX_RUN_STEPS, MAX_TESSELLATION, MIN_DT, step_budget, stroke_seconds,
};

/// A scene file that could not be used.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SceneError {
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The text is not valid RON for the schema (syntax, a wrong type, an
    /// unknown or missing field).
    #[error("{path}:{line}:{col}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// 1-based column.
        col: usize,
        /// What is wrong.
        message: String,
    },
    /// A value is out of range or inconsistent.
    #[error("{path}: {field}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The field, as a path (`ingredients[0].shape.radius`).
        field: String,
        /// What is wrong and how to fix it.
        message: String,
    },
}

impl SceneError {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            Self::Read { .. } | Self::Parse { .. } | Self::Invalid { .. } => ExitKind::BadInput,
        }
    }
}

/// A validated scene.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    /// Where it was read from (`<string>` when parsed from memory).
    pub path: PathBuf,
    /// The validated content.
    pub file: SceneFile,
}

impl Scene {
    /// Reads and validates a scene file.
    pub fn load(path: impl AsRef<Path>) -> Result<Scene, SceneError> {
        let path = path.as_ref();
        Scene::parse(&read_text(path)?, path)
    }

    /// Parses and validates scene text; `path` is only used in messages.
    pub fn parse(text: &str, path: impl AsRef<Path>) -> Result<Scene, SceneError> {
        let path = path.as_ref().to_path_buf();
        let file: SceneFile = parse_ron(text, &path)?;
        validate(&file).map_err(|(field, message)| SceneError::Invalid {
            path: path.clone(),
            field,
            message,
        })?;
        Ok(Scene { path, file })
    }

    /// Builds a scene from values (for embedding apps), validating them.
    pub fn from_file(file: SceneFile) -> Result<Scene, SceneError> {
        let path = PathBuf::from("<scene>");
        validate(&file).map_err(|(field, message)| SceneError::Invalid {
            path: path.clone(),
            field,
            message,
        })?;
        Ok(Scene { path, file })
    }

    /// Ingredient `i`'s mesh in its body frame (bounding-box centred).
    pub fn ingredient_mesh(&self, i: usize) -> Result<Mesh, crate::core::mesh::ShapeError> {
        self.file.ingredients[i].shape.mesh_with(self.file.world.tessellation)
    }

    /// The board-frame pose of ingredient `i`'s mesh: rotation about z by its
    /// yaw, translated so that its lowest point touches the board (z = 0).
    pub fn ingredient_placement(&self, i: usize, mesh: &Mesh) -> (DQuat, DVec3) {
        let pose = self.file.ingredients[i].pose;
        let rot = DQuat::from_rotation_z(pose.yaw);
        let lowest = mesh.positions.iter().map(|p| (rot * *p).z).fold(f64::INFINITY, f64::min);
        (rot, DVec3::new(pose.x, pose.y, -lowest))
    }
}

/// Reads a RON input file (a scene or a generation config).
pub(crate) fn read_text(path: &Path) -> Result<String, SceneError> {
    std::fs::read_to_string(path).map_err(|source| SceneError::Read { path: path.to_path_buf(), source })
}

/// Parses RON text, reporting errors as `path:line:col: message`.
/// A UTF-8 byte-order mark at the start (some editors write one) is skipped.
pub(crate) fn parse_ron<T: serde::de::DeserializeOwned>(text: &str, path: &Path) -> Result<T, SceneError> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    ron::Options::default().from_str(text).map_err(|e| SceneError::Parse {
        path: path.to_path_buf(),
        line: e.span.start.line,
        col: e.span.start.col,
        message: e.code.to_string(),
    })
}
