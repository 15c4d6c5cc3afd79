//! The CutSystem: splits every fragment the blade crossed along the blade's
//! plane. The parent is despawned; each connected piece becomes a child with
//! a closed mesh, flesh-tagged caps, the parent's lineage and velocity, parted
//! from its neighbours by the blade's thickness. Cuts that would leave a
//! sliver or a crumb are refused for that fragment, with the reason, and
//! counted.

use crate::core::mesh::{Mesh, Pieces, Plane, SplitError, SplitKind, SplitOptions, split_into_pieces};
use crate::engine::fragment::{Fragment, FragmentId, FragmentIds, Lineage, Material, Pose, Velocity};
use crate::engine::knife::KnifeCrossed;
use crate::engine::schedule::{MandolineStep, MandolineSystems};
use crate::engine::stage::ActiveScene;
use bevy_app::prelude::*;
use bevy_ecs::prelude::*;
use bevy_ecs::system::SystemParam;
use glam::DVec3;
use std::collections::BTreeMap;
use std::sync::Arc;

/// Adds the CutSystem and its messages.
#[derive(Default)]
pub struct CutPlugin;

impl Plugin for CutPlugin {
    fn build(&self, app: &mut App) {
        app.add_message::<CutPerformed>()
            .add_message::<CutRefused>()
            .init_resource::<CutStats>()
            .add_systems(MandolineStep, cut_fragments.in_set(MandolineSystems::Cut));
    }
}

/// A fragment was split.
#[derive(Message, Clone, Debug)]
pub struct CutPerformed {
    /// The fragment that was cut (now despawned).
    pub parent: FragmentId,
    /// The new pieces, negative side first.
    pub children: Vec<FragmentId>,
    /// Index of the cut.
    pub cut: u32,
}

/// A crossed fragment was left whole, and why.
#[derive(Message, Clone, Debug)]
pub struct CutRefused {
    /// The fragment.
    pub fragment: FragmentId,
    /// Index of the cut.
    pub cut: u32,
    /// Why: a too-thin or too-small piece, or a section that could not be capped.
    pub reason: SplitError,
}

/// Counts of what the CutSystem did.
#[derive(Resource, Clone, Debug, Default, PartialEq)]
pub struct CutStats {
    /// Fragments split.
    pub splits: u32,
    /// Pieces spawned.
    pub pieces: u32,
    /// Refusals by reason (`too thin`, `too small`, `capping`, `missed`, ...).
    pub refused: BTreeMap<RefusalKind, u32>,
    /// Pieces that would have started more than [`SPAWN_DEPTH`] inside the
    /// board and were raised onto its surface.
    pub raised: u32,
}

/// Why a crossed fragment was left whole, for counting
/// ([`CutStats::refused`]). It shows and serialises as a stable phrase
/// (`gone`, `missed`, or the split's own: `too thin`, `capping`, ...), and
/// maps keyed by it iterate in the order of the phrases.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum RefusalKind {
    /// The fragment was gone by the time the cut reached it.
    Gone,
    /// The blade's plane no longer crossed the fragment.
    Missed,
    /// The split refused it ([`crate::core::mesh::SplitError`]).
    Split(SplitKind),
}

impl RefusalKind {
    /// The stable phrase.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Gone => "gone",
            Self::Missed => "missed",
            Self::Split(k) => k.as_str(),
        }
    }
}

crate::core::kind::phrase_traits!(RefusalKind);

/// How far a new piece may start inside the board before it is raised onto
/// its surface, metres: resting pieces sit 0.04-0.3 mm in.
pub const SPAWN_DEPTH: f64 = 0.5e-3;

/// A child piece ready to spawn.
struct Child {
    mesh: Mesh,
    /// Its centroid in the parent's body frame.
    centroid: DVec3,
    /// +1 on the plane normal's side, -1 opposite.
    side: f64,
}

/// What a cut reports.
#[derive(SystemParam)]
struct Outcomes<'w> {
    performed: MessageWriter<'w, CutPerformed>,
    refused: MessageWriter<'w, CutRefused>,
}

fn cut_fragments(
    mut commands: Commands,
    mut crossed: MessageReader<KnifeCrossed>,
    mut outcomes: Outcomes,
    mut stats: ResMut<CutStats>,
    mut ids: ResMut<FragmentIds>,
    scene: Res<ActiveScene>,
    fragments: Query<(&Fragment, &Pose, &Velocity, &Material)>,
) {
    let file = &scene.0.file;
    let opts = SplitOptions {
        epsilon: 1e-9,
        min_thickness: file.world.physics.min_piece.thickness,
        min_volume: file.world.physics.min_piece.volume,
    };
    let kerf = file.world.knife.thickness + 2e-4;
    let board_top = file.world.kitchen.board_origin().z;
    for msg in crossed.read() {
        let _phase = crate::phase!("split");
        let Ok((fragment, pose, velocity, material)) = fragments.get(msg.fragment) else {
            tracing::warn!(cut = msg.cut, "a crossed fragment no longer exists; skipped");
            *stats.refused.entry(RefusalKind::Gone).or_default() += 1;
            continue;
        };
        // The plane in the fragment's body frame.
        let rot = pose.rotation_f64();
        let inv = rot.inverse();
        let t = pose.translation.as_dvec3();
        let point = msg.plane.normal * msg.plane.offset;
        let local = Plane::from_point_normal(inv * (point - t), inv * msg.plane.normal);
        let pieces = match split_into_pieces(&fragment.mesh, &local, &opts) {
            Ok(Some(p)) => p,
            Ok(None) => {
                tracing::warn!(fragment = %fragment.id, cut = msg.cut, "the blade's plane no longer crosses the fragment; left whole");
                *stats.refused.entry(RefusalKind::Missed).or_default() += 1;
                continue;
            }
            Err(reason) => {
                tracing::warn!(fragment = %fragment.id, cut = msg.cut, "cut refused: {reason}");
                *stats.refused.entry(RefusalKind::Split(reason.kind())).or_default() += 1;
                outcomes.refused.write(CutRefused { fragment: fragment.id, cut: msg.cut, reason });
                continue;
            }
        };
        let children = children_of(pieces);

        // Despawning it takes its body out of the physics world
        // (`BodyHandle`'s on-remove hook).
        commands.entity(msg.fragment).despawn();
        stats.splits += 1;

        let parent = Parent { fragment, pose, velocity, material };
        let child_ids =
            spawn_pieces(&mut commands, &mut ids, &mut stats, &parent, msg, children, [kerf, board_top]);
        tracing::debug!(parent = %fragment.id, children = ?child_ids, cut = msg.cut, "fragment cut");
        outcomes.performed.write(CutPerformed { parent: fragment.id, children: child_ids, cut: msg.cut });
    }
}

/// The fragment a cut parts, as it was when cut.
struct Parent<'a> {
    fragment: &'a Fragment,
    pose: &'a Pose,
    velocity: &'a Velocity,
    material: &'a Material,
}

/// The pieces of a split, each centred on its centroid, negative side first.
fn children_of(pieces: Pieces) -> Vec<Child> {
    pieces
        .negative
        .into_iter()
        .map(|m| (m, -1.0))
        .chain(pieces.positive.into_iter().map(|m| (m, 1.0)))
        .map(|(m, side)| {
            let centroid = m.centroid();
            Child { mesh: m.map_positions(|p| p - centroid), centroid, side }
        })
        .collect()
}

/// Spawns `children`, the pieces of `parent` cut by `msg`, where they lay
/// in it, moving with it; `[kerf, board_top]`: the blade's parting and the
/// board's surface. Counts them in `stats`; their ids.
fn spawn_pieces(
    commands: &mut Commands,
    ids: &mut FragmentIds,
    stats: &mut CutStats,
    parent: &Parent<'_>,
    msg: &KnifeCrossed,
    children: Vec<Child>,
    [kerf, board_top]: [f64; 2],
) -> Vec<FragmentId> {
    let rot = parent.pose.rotation_f64();
    let t = parent.pose.translation.as_dvec3();
    let mut child_ids = Vec::with_capacity(children.len());
    for child in children {
        let id = ids.allocate();
        child_ids.push(id);
        // Part the pieces by the blade's thickness, never into the board:
        // a piece whose lowest point would start inside it is raised to
        // its surface (a resting parent sits a fraction of a millimetre in).
        let mut shift = msg.plane.normal * (0.5 * kerf * child.side);
        shift.z = shift.z.max(0.0);
        let offset = rot * child.centroid;
        let mut translation = t + offset + shift;
        let lowest = child.mesh.positions.iter().map(|p| (rot * *p).z).fold(f64::INFINITY, f64::min)
            + translation.z
            - board_top;
        if lowest < -SPAWN_DEPTH {
            translation.z -= lowest;
            stats.raised += 1;
        }
        let linear = parent.velocity.linear.as_dvec3() + parent.velocity.angular.as_dvec3().cross(offset);
        commands.spawn((
            Fragment {
                id,
                volume: child.mesh.volume(),
                mesh: Arc::new(child.mesh),
                lineage: Lineage {
                    parent: Some(parent.fragment.id),
                    cut: Some(msg.cut),
                    ingredient: parent.fragment.lineage.ingredient,
                },
            },
            *parent.material,
            Pose { translation: translation.as_vec3(), rotation: parent.pose.rotation },
            Velocity { linear: linear.as_vec3(), angular: parent.velocity.angular },
        ));
        stats.pieces += 1;
    }
    child_ids
}
