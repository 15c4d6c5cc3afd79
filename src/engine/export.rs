//! Writing the fragments, with their materials, as binary glTF (`.glb`),
//! which any 3D viewer opens. Each fragment is a node with one mesh of two
//! primitives: skin faces and flesh (cut) faces, flat-shaded. The board and
//! table are included for context. World z-up is turned into glTF's y-up.
//! Files are written atomically (temporary file, then rename).

use crate::core::exit::ExitKind;
use crate::core::files::{FileError, write_atomic};
use crate::core::mesh::{FaceTag, Mesh};
use crate::core::scene::Rgb;
use crate::core::shared::Shared;
use crate::engine::fragment::{Fragment, Material, Pose};
use crate::engine::schedule::{MandolineStep, MandolineSystems};
use crate::engine::stage::{ActiveScene, kitchen_items};
use bevy_app::prelude::*;
use bevy_ecs::prelude::*;
use glam::{Quat, Vec3};
use gltf_json as json;
use json::validation::Checked::Valid;
use json::validation::USize64;
use std::path::PathBuf;

/// Writes `.glb` files on [`RequestExport`] into [`ExportSettings::out_dir`].
#[derive(Default)]
pub struct ExportPlugin;

impl Plugin for ExportPlugin {
    fn build(&self, app: &mut App) {
        app.add_message::<RequestExport>()
            .add_message::<ExportFailed>()
            .init_resource::<ExportSettings>()
            .init_resource::<ExportLog>()
            .add_systems(MandolineStep, write_exports.in_set(MandolineSystems::Export));
    }
}

/// Asks for the current fragments to be written as `<name>.glb`.
#[derive(Message, Clone, Debug)]
pub struct RequestExport {
    /// File stem.
    pub name: String,
    /// Script step that asked (for messages).
    pub step: usize,
}

/// An export could not be written.
#[derive(Message, Clone, Debug)]
pub struct ExportFailed {
    /// Script step that asked.
    pub step: usize,
    /// What went wrong.
    pub cause: Shared<ExportError>,
}

/// Where exports go.
#[derive(Resource, Clone, Debug)]
pub struct ExportSettings {
    /// Output folder (created on first write).
    pub out_dir: PathBuf,
}

impl Default for ExportSettings {
    fn default() -> Self {
        Self { out_dir: PathBuf::from("out") }
    }
}

/// Files written and failures, in order.
#[derive(Resource, Clone, Debug, Default)]
pub struct ExportLog {
    /// Paths written.
    pub written: Vec<PathBuf>,
    /// `(script step, why)` of each failure.
    pub failed: Vec<(usize, Shared<ExportError>)>,
}

/// Why a file could not be written.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ExportError {
    /// A file could not be written.
    #[error(transparent)]
    File(#[from] FileError),
    /// The glTF JSON could not be serialised.
    #[error("cannot encode glTF: {0}")]
    Json(#[from] serde_json::Error),
}

impl ExportError {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            Self::File(_) | Self::Json(_) => ExitKind::Script,
        }
    }
}

/// One object to export: a mesh in its body frame placed by a pose.
#[derive(Clone, Copy, Debug)]
pub struct ExportItem<'a> {
    /// Node name.
    pub name: &'a str,
    /// Mesh, body frame, metres.
    pub mesh: &'a Mesh,
    /// World pose.
    pub pose: Pose,
    /// Skin and flesh colours.
    pub material: Material,
}

/// Encodes `items` as a binary glTF document.
pub fn encode_glb(items: &[ExportItem<'_>]) -> Result<Vec<u8>, ExportError> {
    let mut root = json::Root::default();
    let mut bin: Vec<u8> = Vec::new();
    let mut children = Vec::new();
    for item in items {
        let mut primitives = Vec::new();
        for (tag, colour) in [(FaceTag::Skin, item.material.skin), (FaceTag::Flesh, item.material.flesh)] {
            let tris: Vec<usize> =
                (0..item.mesh.triangles.len()).filter(|&i| item.mesh.tags[i] == tag).collect();
            if tris.is_empty() {
                continue;
            }
            let material = root.push(material(&format!("{} {tag:?}", item.name), colour));
            primitives.push(primitive(&mut root, &mut bin, item.mesh, &tris, material));
        }
        let mesh = root.push(json::Mesh {
            extensions: None,
            extras: Default::default(),
            name: Some(item.name.to_string()),
            primitives,
            weights: None,
        });
        let node = root.push(json::Node {
            mesh: Some(mesh),
            name: Some(item.name.to_string()),
            translation: Some(item.pose.translation.to_array()),
            rotation: Some(json::scene::UnitQuaternion(item.pose.rotation.to_array())),
            ..Default::default()
        });
        children.push(node);
    }
    // z-up world to glTF's y-up: -90 degrees about x.
    let up = Quat::from_rotation_x(-std::f32::consts::FRAC_PI_2);
    let world = root.push(json::Node {
        name: Some("world (z up)".into()),
        rotation: Some(json::scene::UnitQuaternion(up.to_array())),
        children: Some(children),
        ..Default::default()
    });
    let scene = root.push(json::Scene {
        extensions: None,
        extras: Default::default(),
        name: Some("mandoline".into()),
        nodes: vec![world],
    });
    root.scene = Some(scene);
    root.asset.generator = Some(format!("mandoline {}", env!("CARGO_PKG_VERSION")));
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    root.push(json::Buffer {
        byte_length: USize64::from(bin.len()),
        extensions: None,
        extras: Default::default(),
        name: None,
        uri: None,
    });
    let mut text = json::serialize::to_vec(&root)?;
    while !text.len().is_multiple_of(4) {
        text.push(b' ');
    }
    let total = 12 + 8 + text.len() + 8 + bin.len();
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(text.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&text);
    out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(&bin);
    Ok(out)
}

fn material(name: &str, colour: Rgb) -> json::Material {
    let [r, g, b] = colour.to_linear();
    json::Material {
        name: Some(name.to_string()),
        pbr_metallic_roughness: json::material::PbrMetallicRoughness {
            base_color_factor: json::material::PbrBaseColorFactor([r, g, b, 1.0]),
            metallic_factor: json::material::StrengthFactor(0.0),
            roughness_factor: json::material::StrengthFactor(0.8),
            ..Default::default()
        },
        ..Default::default()
    }
}

/// Appends flat-shaded positions and normals of triangles `tris` to `bin`
/// and returns the primitive that reads them.
fn primitive(
    root: &mut json::Root,
    bin: &mut Vec<u8>,
    mesh: &Mesh,
    tris: &[usize],
    material: json::Index<json::Material>,
) -> json::mesh::Primitive {
    let mut positions: Vec<Vec3> = Vec::with_capacity(tris.len() * 3);
    let mut normals: Vec<Vec3> = Vec::with_capacity(tris.len() * 3);
    for &i in tris {
        let [a, b, c] = mesh.corners(i);
        let n = (b - a).cross(c - a).normalize_or_zero().as_vec3();
        for p in [a, b, c] {
            positions.push(p.as_vec3());
            normals.push(n);
        }
    }
    let (lo, hi) =
        positions.iter().fold((Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)), |(l, h), p| {
            (l.min(*p), h.max(*p))
        });
    let pos = accessor(root, bin, &positions, Some((lo, hi)));
    let nor = accessor(root, bin, &normals, None);
    let mut attributes = std::collections::BTreeMap::new();
    attributes.insert(Valid(json::mesh::Semantic::Positions), pos);
    attributes.insert(Valid(json::mesh::Semantic::Normals), nor);
    json::mesh::Primitive {
        attributes,
        extensions: None,
        extras: Default::default(),
        indices: None,
        material: Some(material),
        mode: Valid(json::mesh::Mode::Triangles),
        targets: None,
    }
}

fn accessor(
    root: &mut json::Root,
    bin: &mut Vec<u8>,
    data: &[Vec3],
    bounds: Option<(Vec3, Vec3)>,
) -> json::Index<json::Accessor> {
    let offset = bin.len();
    for v in data {
        for c in v.to_array() {
            bin.extend_from_slice(&c.to_le_bytes());
        }
    }
    let view = root.push(json::buffer::View {
        buffer: json::Index::new(0),
        byte_length: USize64::from(data.len() * 12),
        byte_offset: Some(USize64::from(offset)),
        byte_stride: None,
        extensions: None,
        extras: Default::default(),
        name: None,
        target: Some(Valid(json::buffer::Target::ArrayBuffer)),
    });
    root.push(json::Accessor {
        buffer_view: Some(view),
        byte_offset: None,
        count: USize64::from(data.len()),
        component_type: Valid(json::accessor::GenericComponentType(json::accessor::ComponentType::F32)),
        extensions: None,
        extras: Default::default(),
        type_: Valid(json::accessor::Type::Vec3),
        min: bounds.map(|(l, _)| json::Value::from(l.to_array().to_vec())),
        max: bounds.map(|(_, h)| json::Value::from(h.to_array().to_vec())),
        name: None,
        normalized: false,
        sparse: None,
    })
}

/// Encodes the kitchen and `fragments` (sorted here by id) as `.glb` bytes.
pub fn encode_scene(
    scene: &crate::core::scene::Scene,
    fragments: &[(&Fragment, &Pose, &Material)],
) -> Result<Vec<u8>, ExportError> {
    let kitchen = kitchen_items(scene);
    let mut list = fragments.to_vec();
    list.sort_by_key(|(f, _, _)| f.id);
    let names: Vec<String> = list.iter().map(|(f, _, _)| format!("fragment {}", f.id.0)).collect();
    let mut items: Vec<ExportItem<'_>> = kitchen
        .iter()
        .map(|(n, m, p, mat)| ExportItem { name: n, mesh: m, pose: *p, material: *mat })
        .collect();
    items.extend(list.iter().zip(&names).map(|((f, p, m), n)| ExportItem {
        name: n,
        mesh: &f.mesh,
        pose: **p,
        material: **m,
    }));
    encode_glb(&items)
}

fn write_exports(
    mut requests: MessageReader<RequestExport>,
    mut failed: MessageWriter<ExportFailed>,
    settings: Res<ExportSettings>,
    mut log: ResMut<ExportLog>,
    scene: Res<ActiveScene>,
    fragments: Query<(&Fragment, &Pose, &Material)>,
) {
    for req in requests.read() {
        let path = settings.out_dir.join(format!("{}.glb", req.name));
        let list: Vec<_> = fragments.iter().collect();
        match encode_scene(&scene.0, &list)
            .and_then(|bytes| write_atomic(&path, &bytes).map_err(ExportError::from))
        {
            Ok(()) => {
                tracing::info!(path = %path.display(), fragments = list.len(), "exported");
                log.written.push(path);
            }
            Err(e) => {
                tracing::error!("{e}");
                let cause = Shared::new(e);
                log.failed.push((req.step, cause.clone()));
                failed.write(ExportFailed { step: req.step, cause });
            }
        }
    }
}
