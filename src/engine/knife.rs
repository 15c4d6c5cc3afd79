//! The knife: a kinematic blade that turns a [`Manipulation`] into a stroke
//! (approach above the contact point, lower through the ingredient to the
//! board, slide by (a, b), lift), and reports which fragments it crossed.
//!
//! The blade is a sensor while it moves in and out, so it never shoves the
//! fragments it is about to cut; it is solid while it slides, so the slide
//! pushes the pieces apart.

use crate::core::manipulation::{CutPlan, FragmentView, Infeasible, KnifeSpec, Manipulation, plan_cut};
use crate::core::mesh::Plane;
use crate::engine::fragment::{Fragment, Pose};
use crate::engine::physics::{BladeShape, BodyHandle, KinematicMove, KinematicMoves, Physics};
use crate::engine::schedule::{MandolineStartup, MandolineStep, MandolineSystems};
use crate::engine::stage::ActiveScene;
use bevy_app::prelude::*;
use bevy_ecs::prelude::*;
use glam::{DQuat, DVec3, Vec3};

/// Adds the knife entity, its motion, and the cut messages.
#[derive(Default)]
pub struct KnifePlugin;

impl Plugin for KnifePlugin {
    fn build(&self, app: &mut App) {
        app.add_message::<RequestCut>()
            .add_message::<CutRejected>()
            .add_message::<KnifeCrossed>()
            .add_message::<StrokeFinished>()
            .init_resource::<KnifeMotion>()
            .add_systems(Startup, spawn_knife.in_set(MandolineStartup::Knife))
            .add_systems(MandolineStep, (start_strokes, move_knife).chain().in_set(MandolineSystems::Knife));
    }
}

/// Asks the knife to make a cut. `cut` numbers cuts within a run.
#[derive(Message, Clone, Debug)]
pub struct RequestCut {
    /// The cut, board coordinates.
    pub manipulation: Manipulation,
    /// Index of the cut in the run (lineage of its pieces).
    pub cut: u32,
}

/// A requested cut was rejected before any simulation.
#[derive(Message, Clone, Debug)]
pub struct CutRejected {
    /// Index of the cut.
    pub cut: u32,
    /// Why.
    pub reason: Infeasible,
}

/// The blade passed through a fragment: split it along `plane`.
#[derive(Message, Clone, Debug)]
pub struct KnifeCrossed {
    /// The fragment entity.
    pub fragment: Entity,
    /// The blade's plane, world frame.
    pub plane: Plane,
    /// Index of the cut.
    pub cut: u32,
}

/// The knife finished a stroke (lifted clear) and is idle again.
#[derive(Message, Clone, Debug)]
pub struct StrokeFinished {
    /// Index of the cut.
    pub cut: u32,
}

/// Marks the knife entity; holds its body.
#[derive(Component, Clone, Copy, Debug)]
pub struct Knife {
    /// The kinematic body and the blade collider.
    pub handle: BodyHandle,
}

/// One straight move of the knife's contact point.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Segment {
    /// Target position of the contact point, world frame.
    to: DVec3,
    /// Duration, seconds.
    duration: f64,
    /// Whether the blade is solid during the move.
    solid: bool,
    /// Whether the cut happens when the move ends.
    cuts_at_end: bool,
}

/// What the knife is doing.
#[derive(Resource, Clone, Debug, Default)]
pub struct KnifeMotion {
    stroke: Option<Stroke>,
    /// The most recent rejection: the cut's index and why.
    pub last_rejected: Option<(u32, Infeasible)>,
    /// Strokes finished so far.
    pub strokes_finished: u32,
}

impl KnifeMotion {
    /// Whether the knife is between strokes.
    pub fn is_idle(&self) -> bool {
        self.stroke.is_none()
    }
}

#[derive(Clone, Debug)]
struct Stroke {
    cut: u32,
    plan: CutPlan,
    rotation: DQuat,
    from: DVec3,
    segments: Vec<Segment>,
    current: usize,
    elapsed: f64,
}

/// Where the knife waits between strokes, world frame, metres.
const PARK: Vec3 = Vec3::new(0.0, 0.0, 3.0);

/// The blade in the knife's frame (origin: the contact point on the edge;
/// local y along the blade to the tip, local z up the blade).
fn blade_shape(k: &KnifeSpec) -> BladeShape {
    let centre_along = k.contact_from_tip - 0.5 * k.blade_length;
    BladeShape {
        half_extents: Vec3::new(
            0.5 * k.thickness as f32,
            0.5 * k.blade_length as f32,
            0.5 * k.blade_height as f32,
        ),
        centre: Vec3::new(0.0, centre_along as f32, 0.5 * k.blade_height as f32),
    }
}

fn spawn_knife(mut commands: Commands, scene: Res<ActiveScene>, mut physics: ResMut<Physics>) {
    let spec = scene.0.file.world.knife;
    let handle = physics.add_blade(blade_shape(&spec), PARK);
    commands.spawn((Knife { handle }, handle, KinematicMoves::default()));
}

/// Plans each requested cut; starts the stroke or rejects it with a reason.
fn start_strokes(
    mut requests: MessageReader<RequestCut>,
    mut rejected: MessageWriter<CutRejected>,
    mut motion: ResMut<KnifeMotion>,
    scene: Res<ActiveScene>,
    mut knife: Query<&mut KinematicMoves, With<Knife>>,
    fragments: Query<(&Fragment, &Pose)>,
) {
    for req in requests.read() {
        if let Some(busy) = &motion.stroke {
            let reason = Infeasible::KnifeBusy { busy_with: busy.cut };
            tracing::warn!(cut = req.cut, "cut rejected: {reason}");
            motion.last_rejected = Some((req.cut, reason.clone()));
            rejected.write(CutRejected { cut: req.cut, reason });
            continue;
        }
        let file = &scene.0.file;
        let origin = file.world.kitchen.board_origin();
        // Fragments in board coordinates, in id order (deterministic).
        let mut list: Vec<(&Fragment, &Pose)> = fragments.iter().collect();
        list.sort_by_key(|(f, _)| f.id);
        let meshes: Vec<_> =
            list.iter().map(|(f, pose)| f.mesh.map_positions(|p| pose.transform_point(p) - origin)).collect();
        let views: Vec<FragmentView<'_>> =
            list.iter().zip(&meshes).map(|((f, _), mesh)| FragmentView { id: f.id.0 as u64, mesh }).collect();
        let plan = match plan_cut(
            &req.manipulation,
            &file.world.manipulation_ranges,
            &file.world.knife,
            &views,
            file.world.physics.min_piece.thickness,
        ) {
            Ok(plan) => plan,
            Err(reason) => {
                tracing::warn!(cut = req.cut, "cut rejected: {reason}");
                motion.last_rejected = Some((req.cut, reason.clone()));
                rejected.write(CutRejected { cut: req.cut, reason });
                continue;
            }
        };
        let k = file.world.knife;
        let start = plan.start + origin;
        let bottom = plan.bottom + origin;
        let slid = bottom + plan.slide;
        let lift = slid + (start - bottom);
        let mut segments = vec![Segment {
            to: bottom,
            duration: (bottom - start).length() / k.lower_speed,
            solid: false,
            cuts_at_end: true,
        }];
        if plan.slide.length() > 0.0 {
            segments.push(Segment {
                to: slid,
                duration: plan.slide.length() / k.slide_speed,
                solid: true,
                cuts_at_end: false,
            });
        }
        segments.push(Segment {
            to: lift,
            duration: (lift - slid).length() / k.lift_speed,
            solid: false,
            cuts_at_end: false,
        });
        if let Ok(mut moves) = knife.single_mut() {
            moves.0.push(KinematicMove::Teleport(start.as_vec3(), plan.rotation.as_quat()));
        }
        tracing::debug!(cut = req.cut, severs = ?plan.severs, "stroke planned");
        motion.stroke = Some(Stroke {
            cut: req.cut,
            rotation: plan.rotation,
            plan,
            from: start,
            segments,
            current: 0,
            elapsed: 0.0,
        });
    }
}

/// Advances the stroke by one step; emits the crossings at the bottom of the
/// stroke and the end of the stroke when the knife has lifted clear.
fn move_knife(
    mut motion: ResMut<KnifeMotion>,
    physics: Res<Physics>,
    mut crossed: MessageWriter<KnifeCrossed>,
    mut finished: MessageWriter<StrokeFinished>,
    scene: Res<ActiveScene>,
    mut knife: Query<&mut KinematicMoves, With<Knife>>,
    fragments: Query<(Entity, &Fragment)>,
) {
    let Some(stroke) = motion.stroke.as_mut() else {
        return;
    };
    let Ok(mut knife) = knife.single_mut() else { return };
    let dt = physics.spec.dt;
    let seg = stroke.segments[stroke.current];
    stroke.elapsed += dt;
    let t = if seg.duration > 0.0 { (stroke.elapsed / seg.duration).min(1.0) } else { 1.0 };
    let position = stroke.from.lerp(seg.to, t);
    let rotation = stroke.rotation.as_quat();
    knife.0.push(KinematicMove::MoveTo(position.as_vec3(), rotation));
    knife.0.push(KinematicMove::Solid(seg.solid));
    if t < 1.0 {
        return;
    }
    if seg.cuts_at_end {
        let origin = scene.0.file.world.kitchen.board_origin();
        let plane =
            Plane::from_point_normal(stroke.plan.manipulation.contact() + origin, stroke.plan.plane.normal);
        let mut targets: Vec<(Entity, u64)> = fragments
            .iter()
            .filter(|(_, f)| stroke.plan.severs.contains(&(f.id.0 as u64)))
            .map(|(e, f)| (e, f.id.0 as u64))
            .collect();
        targets.sort_by_key(|(_, id)| *id);
        for (entity, _) in targets {
            crossed.write(KnifeCrossed { fragment: entity, plane, cut: stroke.cut });
        }
    }
    stroke.from = seg.to;
    stroke.elapsed = 0.0;
    stroke.current += 1;
    if stroke.current == stroke.segments.len() {
        let cut = stroke.cut;
        motion.stroke = None;
        motion.strokes_finished += 1;
        knife.0.push(KinematicMove::Teleport(PARK, glam::Quat::IDENTITY));
        knife.0.push(KinematicMove::Solid(false));
        finished.write(StrokeFinished { cut });
    }
}
