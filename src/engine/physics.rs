//! The rapier3d world as a resource: set-up from the scene, bodies for new
//! fragments, stepping, pose writeback, and a health check that counts
//! failures (NaN, exploding speed, pieces off the board) instead of hiding them.

use crate::core::scene::Kitchen;
use crate::core::scene::PhysicsSpec;
use crate::engine::fragment::{Board, Fragment, Pose, Table, Velocity};
use crate::engine::schedule::{MandolineStartup, MandolineStep, MandolineSystems};
use crate::engine::stage::ActiveScene;
use bevy_app::prelude::*;
use bevy_ecs::prelude::*;
use glam::{DVec3, Quat, Vec3};
use rapier3d::prelude::*;

pub mod face_hull;
pub mod fresh_contacts;
pub mod rolling;

pub use rolling::{Resistance, RollingPass};

/// The physics version: a number that changes whenever the simulation of
/// the same scene and seed changes (a data set records it, and training and
/// evaluation warn about data made with another).
///
/// - 1: rapier with angular damping 1 /s standing in for rolling friction;
/// - 2: rolling and spinning resistance at contacts ([`rolling`]), angular
///   damping 0 by default; hulls whose contact faces span the whole face
///   ([`face_hull`]) and a 10 mm prediction distance (pieces sank into the
///   board: `docs/experiments/sinking.md`).
/// - 3: a step is split into up to [`MAX_SPLIT`] rapier steps while a piece
///   moves more than [`SPLIT_REACH`] per step.
pub const PHYSICS_VERSION: u32 = 3;

/// How far an awake piece may move in one rapier step (its speed plus its
/// spin times its bounding radius, times the step), metres; a faster one
/// has the step split into shorter ones ([`Physics::step`]).
///
/// parry's manifold between a hull and the board holds the points of ONE
/// support face: a vertex elsewhere that the step swings down into the
/// board has no contact, speculative or not, whatever the prediction
/// distance. The blade sets pieces spinning at 5-75 rad/s during its slide
/// (a vertex 20-60 mm out moves 2-25 mm per 1/120 s step), and pieces
/// falling over after a cut turn at 5-10 rad/s: these were 150 of the 178
/// stored samples with a lift-out in 2048 draws of cuts_64x128 (dt 1/120 s).
/// Splitting while a piece moves more than 1 mm per step (up to 4 ways)
/// leaves 38 of 2048 (377 corrections, from 771), at no slowdown
/// measurable in the noise; dt 1/240 for all steps costs ~40 %
/// (docs/experiments/sinking.md). Resting pieces cost
/// nothing: the split only happens while something moves fast.
pub const SPLIT_REACH: f32 = 1e-3;

/// The most rapier steps one step is split into ([`SPLIT_REACH`]).
pub const MAX_SPLIT: usize = 4;

/// The prediction distance in rapier's length units (10 mm at the default
/// 0.05 m length unit): contacts are made this far ahead.
pub const PREDICTION_DISTANCE_LENGTH_UNITS: f32 = 0.2;

/// Wraps rapier3d: adds [`Physics`], [`SimClock`], [`PhysicsHealth`]; creates
/// bodies for new fragments, steps, and writes poses back.
#[derive(Default)]
pub struct PhysicsPlugin;

impl Plugin for PhysicsPlugin {
    fn build(&self, app: &mut App) {
        app.init_resource::<SimClock>()
            .init_resource::<PhysicsHealth>()
            .add_systems(Startup, (setup_physics, setup_kitchen).chain().in_set(MandolineStartup::Physics))
            .add_systems(
                MandolineStep,
                (
                    apply_kinematic_moves.in_set(MandolineSystems::Kinematic),
                    init_fragment_bodies.in_set(MandolineSystems::SyncBodies),
                    step_simulation.in_set(MandolineSystems::Step),
                    (depenetrate_fragments, writeback_fragments, check_health)
                        .chain()
                        .in_set(MandolineSystems::Writeback),
                ),
            );
    }
}

/// The rapier world and the scene's physics settings.
#[derive(Resource)]
pub struct Physics {
    /// rapier's world (bodies, colliders, pipeline).
    pub world: PhysicsWorld,
    /// Settings it was made with.
    pub spec: PhysicsSpec,
    /// Each fragment body's rolling and spinning resistance.
    pub resistances: rolling::Resistances,
    /// What rolling resistance did in the last step.
    pub last_rolling: RollingPass,
    /// How many rapier steps the last step was split into ([`SPLIT_REACH`]).
    pub last_split: usize,
}

impl Physics {
    /// A world stepping at `spec.dt` with gravity along -z.
    pub fn new(spec: PhysicsSpec) -> Self {
        let mut world = PhysicsWorld::new();
        world.gravity = Vec3::new(0.0, 0.0, -spec.gravity as f32);
        world.integration_parameters.dt = spec.dt as f32;
        world.integration_parameters.length_unit = spec.length_unit as f32;
        world.integration_parameters.num_solver_iterations = spec.solver_iterations as usize;
        // rapier reuses a pair's contact points while the pair has moved less
        // than 0.05 length units since its last full contact update: 2.5 mm at
        // our 0.05 m length unit, more than a blade's thickness and several
        // steps of a sliding piece. With those stale contacts a slice the
        // blade pushes was driven 10-20 mm into the board (issue 12). Every
        // contact is recomputed each step instead.
        world.integration_parameters.contact_recycling = false;
        // parry makes contacts only within the prediction distance (0.02
        // length units by default: 1 mm here), so a piece falling or
        // turning faster than that per step (0.12 m/s at 120 Hz) got no
        // contact in advance and landed inside the board
        // (docs/experiments/sinking.md).
        world.integration_parameters.normalized_prediction_distance = PREDICTION_DISTANCE_LENGTH_UNITS;
        probe::with(|t| {
            if let Some(f) = t.configure {
                f(&mut world);
            }
        });
        Self {
            world,
            spec,
            resistances: Default::default(),
            last_rolling: RollingPass::default(),
            last_split: 1,
        }
    }

    /// One physics step of `dt`: rapier's, with the blade's contact hook,
    /// then rolling and spinning resistance ([`rolling`]); split into up to
    /// [`MAX_SPLIT`] shorter rapier steps while a piece moves fast
    /// ([`SPLIT_REACH`]).
    pub fn step(&mut self) {
        let dt = self.world.integration_parameters.dt;
        let n = self.substeps();
        self.last_split = n;
        if n == 1 {
            self.rapier_step(dt);
            return;
        }
        // Kinematic bodies (the blade) go to their next pose over the whole
        // step: each substep takes its share of the way.
        let moves: Vec<(RigidBodyHandle, Pose3, Pose3)> = self
            .world
            .bodies
            .iter()
            .filter(|(_, b)| b.is_kinematic() && b.position() != b.next_position())
            .map(|(h, b)| (h, *b.position(), *b.next_position()))
            .collect();
        self.world.integration_parameters.dt = dt / n as f32;
        for k in 1..=n {
            let t = k as f32 / n as f32;
            for (h, from, to) in &moves {
                if let Some(b) = self.world.bodies.get_mut(*h) {
                    b.set_next_kinematic_position(Pose3::from_parts(
                        from.translation.lerp(to.translation, t),
                        from.rotation.slerp(to.rotation, t),
                    ));
                }
            }
            self.rapier_step(dt / n as f32);
        }
        self.world.integration_parameters.dt = dt;
    }

    /// How many rapier steps this step is split into: enough that no awake
    /// piece moves more than [`SPLIT_REACH`] per rapier step (its speed
    /// plus its spin times its bounding radius), at most [`MAX_SPLIT`].
    fn substeps(&self) -> usize {
        let (at, most) = probe::with(|t| (t.split_at, t.max_split));
        let (at, most) = (at.unwrap_or(SPLIT_REACH), most.unwrap_or(MAX_SPLIT));
        if at <= 0.0 || most <= 1 {
            return 1;
        }
        let dt = self.world.integration_parameters.dt;
        let mut reach = 0.0f32;
        for (_, b) in self.world.bodies.iter() {
            if !b.is_dynamic() || b.is_sleeping() {
                continue;
            }
            let r = b
                .colliders()
                .iter()
                .filter_map(|c| self.world.colliders.get(*c))
                .map(|c| c.shape().compute_local_bounding_sphere().radius)
                .fold(0.0f32, f32::max);
            reach = reach.max((b.linvel().length() + b.angvel().length() * r) * dt);
        }
        if !reach.is_finite() {
            return 1;
        }
        ((reach / at).ceil() as usize).clamp(1, most)
    }

    fn rapier_step(&mut self, dt: f32) {
        if probe::with(|t| t.no_blade_hook) {
            self.world.step_with_events(&(), &());
        } else {
            self.world.step_with_events(&BladePushesSideways, &());
        }
        self.last_rolling =
            rolling::apply_rolling_resistance(&mut self.world, &self.resistances, BLADE_USER_DATA, dt);
    }

    /// Whether every dynamic body is asleep.
    pub fn all_asleep(&self) -> bool {
        self.world.bodies.iter().filter(|(_, b)| b.is_dynamic()).all(|(_, b)| b.is_sleeping())
    }

    /// Removes a body and its colliders.
    pub fn remove(&mut self, handle: &BodyHandle) {
        self.world.remove_body(handle.body);
        self.resistances.remove(&handle.body);
    }

    /// Creates the knife's blade, a kinematic (position-driven) box body at
    /// `at`: a sensor until a [`KinematicMoves`] makes it solid, its
    /// contacts shaped by the blade's solver hook. Drive it with
    /// [`KinematicMoves`].
    pub fn add_blade(&mut self, blade: BladeShape, at: Vec3) -> BodyHandle {
        let collider =
            ColliderBuilder::cuboid(blade.half_extents.x, blade.half_extents.y, blade.half_extents.z)
                .translation(blade.centre)
                .sensor(true)
                .user_data(BLADE_USER_DATA)
                .active_hooks(rapier3d::prelude::ActiveHooks::MODIFY_SOLVER_CONTACTS)
                .friction(self.spec.friction as f32);
        let (body, collider) =
            self.world.insert(RigidBodyBuilder::kinematic_position_based().translation(at), collider);
        BodyHandle { body, collider }
    }

    /// Creates a dynamic body with a convex-hull collider for a fragment,
    /// resisting rolling and spinning by `resistance`. Returns `None` if the
    /// fragment's vertices span no volume.
    pub fn add_fragment(
        &mut self,
        fragment: &Fragment,
        pose: &Pose,
        velocity: &Velocity,
        resistance: Resistance,
    ) -> Option<BodyHandle> {
        let mut points: Vec<Vec3> = fragment.mesh.positions.iter().map(|p| p.as_vec3()).collect();
        if let Some(f) = probe::with(|t| t.hull_points) {
            points = f(&points);
        }
        // parry's own hull clips a face's first four vertices and trusts
        // sliver faces whose planes cut the hull ([`face_hull`]).
        let hull = face_hull::FaceHull::from_points(&points)?;
        let mut collider = ColliderBuilder::new(SharedShape::new(hull))
            .density(self.spec.density as f32)
            .friction(self.spec.friction as f32)
            .restitution(self.spec.restitution as f32)
            .user_data(fragment.id.0 as u128)
            .build();
        if let Some(f) = probe::with(|t| t.collider) {
            f(&mut collider);
        }
        let mut body = RigidBodyBuilder::dynamic()
            .pose(Pose3::from_parts(pose.translation, pose.rotation))
            .linvel(velocity.linear)
            .angvel(velocity.angular)
            .linear_damping(self.spec.linear_damping as f32)
            .angular_damping(self.spec.angular_damping as f32)
            .user_data(fragment.id.0 as u128)
            .build();
        body.activation_mut().time_until_sleep = self.spec.sleep_time as f32;
        if let Some(f) = probe::with(|t| t.body) {
            f(&mut body);
        }
        let (body, collider) = self.world.insert(body, collider);
        if resistance != Resistance::default() {
            self.resistances.insert(body, resistance);
        }
        Some(BodyHandle { body, collider })
    }
}

/// A copy of the rapier world's state: every set a step reads and writes
/// (bodies, colliders, joints, islands, broad and narrow phase with their
/// contact caches). The pipelines and the CCD solver are workspace, not
/// state, so a world restored from it steps exactly as the original would
/// have (rapier's snapshot contract; a test checks it through whole cuts).
#[derive(Clone)]
pub struct PhysicsSnapshot {
    islands: IslandManager,
    broad_phase: BroadPhaseBvh,
    narrow_phase: NarrowPhase,
    bodies: RigidBodySet,
    colliders: ColliderSet,
    impulse_joints: ImpulseJointSet,
    multibody_joints: MultibodyJointSet,
    gravity: Vec3,
    integration_parameters: IntegrationParameters,
    resistances: rolling::Resistances,
}

impl Physics {
    /// A copy of the simulated state ([`Physics::restore`] puts it back).
    pub fn snapshot(&self) -> PhysicsSnapshot {
        let w = &self.world;
        PhysicsSnapshot {
            islands: w.islands.clone(),
            broad_phase: w.broad_phase.clone(),
            narrow_phase: w.narrow_phase.clone(),
            bodies: w.bodies.clone(),
            colliders: w.colliders.clone(),
            impulse_joints: w.impulse_joints.clone(),
            multibody_joints: w.multibody_joints.clone(),
            gravity: w.gravity,
            integration_parameters: w.integration_parameters,
            resistances: self.resistances.clone(),
        }
    }

    /// Puts back the state `snapshot` copied; handles taken since are
    /// invalid again, those of the snapshot valid.
    pub fn restore(&mut self, snapshot: &PhysicsSnapshot) {
        let w = &mut self.world;
        w.islands.clone_from(&snapshot.islands);
        w.broad_phase.clone_from(&snapshot.broad_phase);
        w.narrow_phase.clone_from(&snapshot.narrow_phase);
        w.bodies.clone_from(&snapshot.bodies);
        w.colliders.clone_from(&snapshot.colliders);
        w.impulse_joints.clone_from(&snapshot.impulse_joints);
        w.multibody_joints.clone_from(&snapshot.multibody_joints);
        w.gravity = snapshot.gravity;
        w.integration_parameters = snapshot.integration_parameters;
        self.resistances.clone_from(&snapshot.resistances);
    }
}

/// Handles of an entity's rapier body and collider (added by the engine).
/// Physics owns the body's lifetime: when the component goes (the entity
/// is despawned, or the component removed) the body and its collider leave
/// the rapier world.
#[derive(Component, Clone, Copy, Debug, PartialEq, Eq)]
#[component(on_remove = remove_body)]
pub struct BodyHandle {
    /// The rigid body.
    pub body: RigidBodyHandle,
    /// Its collider.
    pub collider: ColliderHandle,
}

/// What a kinematic body is to do, declared by the system that drives it
/// (the knife) and carried out by physics in
/// [`MandolineSystems::Kinematic`], in the order declared.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum KinematicMove {
    /// Put the body here now (world frame: translation, metres; rotation),
    /// and wake what it touches.
    Teleport(Vec3, Quat),
    /// Move it here over the next step.
    MoveTo(Vec3, Quat),
    /// Make its collider solid (`true`), or a sensor that pushes nothing.
    Solid(bool),
}

/// The moves declared for an entity's kinematic body since the last step;
/// physics applies and clears them. The entity's [`BodyHandle`] names the
/// body.
#[derive(Component, Clone, Debug, Default, PartialEq)]
pub struct KinematicMoves(pub Vec<KinematicMove>);

fn apply_kinematic_moves(mut physics: ResMut<Physics>, mut q: Query<(&BodyHandle, &mut KinematicMoves)>) {
    for (handle, mut moves) in &mut q {
        if moves.0.is_empty() {
            continue;
        }
        for m in moves.0.drain(..) {
            match m {
                KinematicMove::Teleport(t, r) => {
                    if let Some(body) = physics.world.bodies.get_mut(handle.body) {
                        body.set_position(Pose3::from_parts(t, r), true);
                    }
                }
                KinematicMove::MoveTo(t, r) => {
                    if let Some(body) = physics.world.bodies.get_mut(handle.body) {
                        body.set_next_kinematic_position(Pose3::from_parts(t, r));
                    }
                }
                KinematicMove::Solid(solid) => {
                    if let Some(collider) = physics.world.colliders.get_mut(handle.collider)
                        && collider.is_sensor() == solid
                    {
                        collider.set_sensor(!solid);
                    }
                }
            }
        }
    }
}

/// [`BodyHandle`]'s on-remove hook: takes the body out of the rapier world
/// (nothing if the world is already gone).
fn remove_body(mut world: bevy_ecs::world::DeferredWorld<'_>, ctx: bevy_ecs::lifecycle::HookContext) {
    let Some(handle) = world.get::<BodyHandle>(ctx.entity).copied() else { return };
    if let Some(mut physics) = world.get_resource_mut::<Physics>() {
        physics.remove(&handle);
    }
}

/// Simulated time.
#[derive(Resource, Clone, Copy, Debug, Default, PartialEq)]
pub struct SimClock {
    /// Seconds simulated.
    pub time: f64,
    /// Physics steps taken.
    pub steps: u64,
}

/// Physics failures seen, counted by kind (never hidden).
#[derive(Resource, Clone, Debug, Default, PartialEq)]
pub struct PhysicsHealth {
    /// Fragments whose pose or velocity became NaN or infinite.
    pub non_finite: u32,
    /// Fragments faster than `physics.max_speed`.
    pub too_fast: u32,
    /// Fragments found off the board (their centroid beyond its edges).
    pub off_board: u32,
    /// Fragments found partly inside the board: their lowest point more
    /// than [`BOARD_PENETRATION_TOLERANCE`] below its top surface.
    pub below_board: u32,
    /// Fragments that got no collider (degenerate hull).
    pub no_collider: u32,
    /// Human-readable notes, one per event.
    pub notes: Vec<String>,
    /// Times a piece reached more than [`DEPENETRATE_AT`] into the board
    /// (or table) after a step and was lifted back onto it. Not a failure:
    /// the correction of a solver error, counted so it is never silent.
    pub depenetrations: u32,
    /// The deepest such reach before its correction, metres.
    pub deepest_penetration: f64,
}

impl PhysicsHealth {
    /// Whether anything went wrong.
    pub fn is_ok(&self) -> bool {
        self.non_finite + self.too_fast + self.off_board + self.below_board + self.no_collider == 0
    }
}

fn setup_physics(mut commands: Commands, scene: Res<ActiveScene>) {
    commands.insert_resource(Physics::new(scene.0.file.world.physics));
}

/// How far the board's collider reaches below its top surface, metres
/// (the board itself is `kitchen.board_size.z` thick). A thin slice cannot
/// tunnel through it, and a piece pushed into it is always pushed back out
/// of the top: it would have to be this deep before the bottom is nearer.
pub const BOARD_COLLIDER_DEPTH: f64 = 0.1;

/// Fixed colliders for the table and the board; the board's collider is
/// thickened downward into the table (same top surface, see
/// [`BOARD_COLLIDER_DEPTH`]).
fn setup_kitchen(mut commands: Commands, scene: Res<ActiveScene>, mut physics: ResMut<Physics>) {
    let k = scene.0.file.world.kitchen;
    let friction = physics.spec.friction as f32;
    let table_thickness = crate::engine::stage::TABLE_THICKNESS as f32;
    let table = physics.world.insert(
        RigidBodyBuilder::fixed().translation(Vec3::new(
            0.0,
            0.0,
            k.table_top as f32 - 0.5 * table_thickness,
        )),
        ColliderBuilder::cuboid(
            0.5 * k.table_size.0 as f32,
            0.5 * k.table_size.1 as f32,
            0.5 * table_thickness,
        )
        .friction(friction),
    );
    commands.spawn((Table, BodyHandle { body: table.0, collider: table.1 }));
    let top = (k.table_top + k.board_size.z) as f32;
    let h = BOARD_COLLIDER_DEPTH.max(k.board_size.z) as f32;
    let board = physics.world.insert(
        RigidBodyBuilder::fixed().translation(Vec3::new(0.0, 0.0, top - 0.5 * h)),
        ColliderBuilder::cuboid(0.5 * k.board_size.x as f32, 0.5 * k.board_size.y as f32, 0.5 * h)
            .friction(friction),
    );
    commands.spawn((Board, BodyHandle { body: board.0, collider: board.1 }));
}

/// Marks a fragment whose hull is degenerate: it got no body, and is not
/// tried again every step (nor counted and logged again).
#[derive(Component)]
pub struct NoCollider;

/// Fragments not yet given a body, nor found to have no hull.
type Bodiless = (Without<BodyHandle>, Without<NoCollider>);

fn init_fragment_bodies(
    mut commands: Commands,
    scene: Res<ActiveScene>,
    mut physics: ResMut<Physics>,
    mut health: ResMut<PhysicsHealth>,
    new: Query<(Entity, &Fragment, &Pose, Option<&Velocity>), Bodiless>,
) {
    for (entity, fragment, pose, velocity) in &new {
        let _phase = crate::phase!("collider build");
        let velocity = velocity.copied().unwrap_or_default();
        let resistance = resistance_of(&scene.0.file, fragment.lineage.ingredient, &physics.spec);
        match physics.add_fragment(fragment, pose, &velocity, resistance) {
            Some(handle) => {
                commands.entity(entity).insert((handle, velocity));
            }
            None => {
                commands.entity(entity).insert(NoCollider);
                health.no_collider += 1;
                health.notes.push(format!(
                    "fragment {} has no convex hull (degenerate); it does not move",
                    fragment.id
                ));
                // Counted in the world's health (a data set redraws such a
                // sample and counts it among its rejected draws): a warning,
                // like the other physics faults, not an error.
                tracing::warn!(fragment = %fragment.id, "fragment has a degenerate hull; no collider");
            }
        }
    }
}

/// The rolling and spinning resistance of pieces of the scene's
/// `ingredient`-th ingredient (the default's where there is no such one).
pub fn resistance_of(
    scene: &crate::core::scene::SceneFile,
    ingredient: usize,
    spec: &PhysicsSpec,
) -> Resistance {
    let (rolling, spinning) = match scene.ingredients.get(ingredient) {
        Some(i) => (spec.rolling_resistance.of(&i.shape), spec.spinning_resistance.of(&i.shape)),
        None => (spec.rolling_resistance.default, spec.spinning_resistance.default),
    };
    Resistance { rolling: rolling as f32, spinning: spinning as f32 }
}

/// The knife's blade as physics builds it ([`Physics::add_blade`]): a box
/// in the knife's frame, metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BladeShape {
    /// Half the thickness, length and height.
    pub half_extents: Vec3,
    /// The box's centre in the knife's frame.
    pub centre: Vec3,
}

/// `user_data` of the knife's blade collider (fragments carry their id).
pub const BLADE_USER_DATA: u128 = u128::MAX;

/// The blade pushes pieces in the board plane only. A kinematic blade has
/// infinite mass: where its face is tilted (an oblique or pitched cut) a
/// contact normal with a downward part squeezes the piece between the blade
/// and the fixed board, and the solver, unable to satisfy both, drives the
/// piece into the board (seen: 31 mm). With the normal made horizontal the
/// slide still parts the pieces; a contact whose normal is near vertical
/// (the edge riding over a piece) is dropped, so the blade passes over it.
struct BladePushesSideways;

impl PhysicsHooks for BladePushesSideways {
    fn modify_solver_contacts(&self, context: &mut ContactModificationContext) {
        let blade =
            |h: ColliderHandle| context.colliders.get(h).is_some_and(|c| c.user_data == BLADE_USER_DATA);
        if !(blade(context.collider1) || blade(context.collider2)) {
            return;
        }
        let blade_first = blade(context.collider1);
        // Variants measured in docs/experiments/sinking.md (probe only; 0,
        // the engine's, is the hook as it was): none reached fewer samples
        // with a lift-out than splitting fast steps, with or without them.
        let mode = probe::with(|t| t.blade_mode);
        let Some(rigid) = context.rigid_mut() else { return };
        let n = *rigid.normal;
        // The direction the piece is pushed (the normal points from collider 1 to 2).
        let push = if blade_first { n } else { -n };
        let flat = Vec3::new(n.x, n.y, 0.0);
        let drop_below = if mode & 4 != 0 { 0.7 } else { 0.2 };
        if mode & 1 != 0 {
            *rigid.friction = 0.0;
        }
        if mode & 64 != 0 {
            *rigid.friction *= 0.3;
        }
        if flat.length() < drop_below {
            if mode & 8 != 0 && push.z >= 0.0 {
                // keep: it lifts the piece
            } else {
                rigid.solver_contacts.clear();
                return;
            }
        } else if !(mode & 8 != 0 && push.z >= 0.0) {
            *rigid.normal = flat.normalize();
        }
        if mode & 2 != 0 {
            for c in rigid.solver_contacts.iter_mut() {
                c.dist = c.dist.max(0.0);
            }
        }
        if mode & 16 != 0 {
            // scale the separation to the flattened direction
            let f = flat.length().max(0.2);
            for c in rigid.solver_contacts.iter_mut() {
                if c.dist < 0.0 {
                    c.dist *= f;
                }
            }
        }
        if mode & 32 != 0 {
            // The blade never pushes a piece faster than it moves: no
            // positional correction for penetrations deeper than 0.1 mm.
            for c in rigid.solver_contacts.iter_mut() {
                c.dist = c.dist.max(-1e-4);
            }
        }
    }
}

fn step_simulation(mut physics: ResMut<Physics>, mut clock: ResMut<SimClock>) {
    let _phase = crate::phase!("physics step");
    physics.step();
    clock.steps += 1;
    clock.time = clock.steps as f64 * physics.spec.dt;
    if let Some(f) = probe::with(|t| t.after_step) {
        f(&mut physics.world, clock.steps);
    }
}

/// Sink investigation only (examples/sink_probe.rs, branch sink-probe):
/// per-thread hooks into world set-up, hull building and stepping, and a
/// switch that turns the lift-out off. All `None`/`false` by default, so
/// the engine behaves as without them.
pub mod probe {
    use rapier3d::prelude::*;
    use std::cell::RefCell;

    /// Maps a fragment's mesh vertices to the points its hull is built from.
    pub type HullPoints = fn(&[Vec3]) -> Vec<Vec3>;

    /// The hooks of this thread.
    #[derive(Clone, Copy, Default)]
    pub struct Tweaks {
        /// Called on a new world after the engine's settings.
        pub configure: Option<fn(&mut PhysicsWorld)>,
        /// Maps a fragment's mesh vertices to the points its hull is built from.
        pub hull_points: Option<HullPoints>,
        /// Edits a fragment's collider before insertion.
        pub collider: Option<fn(&mut Collider)>,
        /// Edits a fragment's body before insertion.
        pub body: Option<fn(&mut RigidBody)>,
        /// Called after every step, before the lift-out, with the step count.
        pub after_step: Option<fn(&mut PhysicsWorld, u64)>,
        /// Skips `depenetrate_fragments`.
        pub no_lift_out: bool,
        /// Steps without the blade's solver hook.
        pub no_blade_hook: bool,
        /// Variants of the blade's hook (bits; 0: as is).
        pub blade_mode: u32,
        /// Overrides [`super::SPLIT_REACH`] (0: never split).
        pub split_at: Option<f32>,
        /// Overrides [`super::MAX_SPLIT`].
        pub max_split: Option<usize>,
    }

    thread_local! {
        static TWEAKS: RefCell<Tweaks> = RefCell::new(Tweaks::default());
    }

    /// Sets this thread's hooks.
    pub fn set(t: Tweaks) {
        TWEAKS.with(|c| *c.borrow_mut() = t);
    }

    /// Reads this thread's hooks.
    pub fn with<R>(f: impl FnOnce(&Tweaks) -> R) -> R {
        TWEAKS.with(|c| f(&c.borrow()))
    }
}

/// How far a piece may reach into the board after a step before it is
/// lifted back onto it, metres. Resting hulls sit 0.04-0.3 mm in (up to
/// 0.6 mm at the data sets' 120 Hz), and landing pieces briefly ~1 mm:
/// this corrects only what is sinking.
pub const DEPENETRATE_AT: f64 = 1e-3;

/// Lifts every awake piece that reaches more than [`DEPENETRATE_AT`] into
/// what supports it back to its surface, and stops it moving down.
///
/// rapier lets a small fraction of resting pieces sink slowly into a fixed
/// box (measured on 1,024 random data-set draws at 240 Hz: 1.7 % of the
/// stored states more than 2 mm in, up to 32 mm, whatever the solver
/// iterations, stabilisation or prediction distance). The board is rigid:
/// its constraint is enforced here, and each correction is counted in
/// [`PhysicsHealth::depenetrations`].
fn depenetrate_fragments(
    scene: Res<ActiveScene>,
    mut physics: ResMut<Physics>,
    mut health: ResMut<PhysicsHealth>,
    q: Query<(&Fragment, &BodyHandle)>,
) {
    let _phase = crate::phase!("depenetrate");
    if probe::with(|t| t.no_lift_out) {
        return;
    }
    let k = scene.0.file.world.kitchen;
    let origin = k.board_origin();
    for (f, h) in &q {
        // Sleeping bodies do not move: only awake ones can have sunk.
        if physics.world.bodies.get(h.body).is_none_or(|b| b.is_sleeping()) {
            continue;
        }
        let Some(lowest) =
            physics.world.colliders.get(h.collider).map(|c| f64::from(c.compute_aabb().mins.z))
        else {
            continue;
        };
        if lowest - origin.z >= -DEPENETRATE_AT {
            continue;
        }
        let Some(body) = physics.world.bodies.get_mut(h.body) else { continue };
        let p = *body.position();
        let pose = Pose { translation: p.translation, rotation: p.rotation };
        let depth =
            support_penetration(&k, f.mesh.positions.iter().map(|v| pose.transform_point(*v) - origin));
        if !(depth > DEPENETRATE_AT && depth.is_finite()) {
            continue;
        }
        body.set_translation(p.translation + Vec3::new(0.0, 0.0, depth as f32), true);
        let v = body.linvel();
        if v.z < 0.0 {
            body.set_linvel(Vec3::new(v.x, v.y, 0.0), true);
        }
        health.depenetrations += 1;
        health.deepest_penetration = health.deepest_penetration.max(depth);
        tracing::debug!(fragment = %f.id, depth_mm = depth * 1e3, "piece lifted out of the board");
    }
}

fn writeback_fragments(
    physics: Res<Physics>,
    mut q: Query<(&BodyHandle, &mut Pose, &mut Velocity), With<Fragment>>,
) {
    let _phase = crate::phase!("writeback");
    for (handle, mut pose, mut vel) in &mut q {
        if let Some(body) = physics.world.bodies.get(handle.body) {
            let p = body.position();
            let new_pose = Pose { translation: p.translation, rotation: p.rotation };
            if *pose != new_pose {
                *pose = new_pose;
            }
            let new_vel = Velocity { linear: body.linvel(), angular: body.angvel() };
            if *vel != new_vel {
                *vel = new_vel;
            }
        }
    }
}

/// How far a piece may reach into the board (or the table beside it) before
/// it is a health failure, metres. Every awake piece deeper than
/// [`DEPENETRATE_AT`] is lifted out after each step, so this guards what the
/// correction cannot reach (a piece whose body or collider is missing) and
/// any regression of it; the tests hold every piece to it at every step.
pub const BOARD_PENETRATION_TOLERANCE: f64 = 0.0015;

/// Where a piece is relative to the board.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BoardContact {
    /// On the board: centroid within its edges, and no point more than
    /// [`BOARD_PENETRATION_TOLERANCE`] inside what supports it.
    On,
    /// Within its edges but partly inside the board (or the table).
    Below,
    /// Its centroid is beyond the board's edges (it fell off).
    Off,
}

/// How deep a piece reaches into what supports it, metres (zero or less:
/// nowhere): below the board's top surface where a point is over the
/// board, below the table top (the board's thickness lower) where it is
/// over the table beside the board. A piece tipping over the board's edge
/// is leaving the board, not inside it. `points` are in board coordinates.
pub fn support_penetration(kitchen: &Kitchen, points: impl IntoIterator<Item = DVec3>) -> f64 {
    let (hx, hy) = (0.5 * kitchen.board_size.x, 0.5 * kitchen.board_size.y);
    let (tx, ty) = (0.5 * kitchen.table_size.0, 0.5 * kitchen.table_size.1);
    let mut depth = f64::NEG_INFINITY;
    for p in points {
        let (x, y) = (p.x.abs(), p.y.abs());
        if x <= hx && y <= hy {
            depth = depth.max(-p.z);
        } else if x <= tx && y <= ty {
            depth = depth.max(-(p.z + kitchen.board_size.z));
        }
    }
    depth
}

/// Classifies a piece by its centroid (board coordinates, metres) and its
/// [`support_penetration`]. The one place that decides "on the board".
pub fn board_contact(board_size: DVec3, centroid: DVec3, penetration: f64) -> BoardContact {
    if !(centroid.x.abs() <= 0.5 * board_size.x && centroid.y.abs() <= 0.5 * board_size.y) {
        BoardContact::Off
    } else if penetration.is_nan() || penetration > BOARD_PENETRATION_TOLERANCE {
        BoardContact::Below
    } else {
        BoardContact::On
    }
}

#[derive(Clone, Copy, PartialEq, Eq, Hash)]
enum Fault {
    NonFinite,
    TooFast,
    Off,
    Below,
}

/// Counts each fragment's first failure of each kind. Every piece is checked
/// against the board's edges; sleeping bodies do not move, so only awake
/// ones are measured for depth.
fn check_health(
    scene: Res<ActiveScene>,
    physics: Res<Physics>,
    mut health: ResMut<PhysicsHealth>,
    mut flagged: Local<std::collections::HashSet<(u32, Fault)>>,
    q: Query<(&Fragment, &Pose, &Velocity, Option<&BodyHandle>)>,
) {
    let _phase = crate::phase!("health check");
    let k = scene.0.file.world.kitchen;
    let origin = k.board_origin();
    for (f, pose, vel, handle) in &q {
        let finite = pose.translation.is_finite() && pose.rotation.is_finite() && vel.linear.is_finite();
        let t = pose.translation;
        let mut faults = Vec::new();
        if !finite {
            faults.push((Fault::NonFinite, "its pose or velocity is not finite".to_string()));
        } else {
            if vel.linear.length() > physics.spec.max_speed as f32 {
                faults.push((Fault::TooFast, "it moves faster than physics.max_speed".to_string()));
            }
            // Every piece's centroid is checked against the board's edges;
            // only awake pieces can have moved into it, so only they are
            // measured for depth (the hull's box gives the lowest point
            // exactly, and only a piece below the board's top is looked at
            // closely).
            let awake = handle
                .filter(|h| physics.world.bodies.get(h.body).is_some_and(|b| !b.is_sleeping()))
                .and_then(|h| physics.world.colliders.get(h.collider));
            let penetration = awake.map_or(0.0, |c| {
                let lowest = f64::from(c.compute_aabb().mins.z) - origin.z;
                if lowest >= -BOARD_PENETRATION_TOLERANCE {
                    lowest.min(0.0).abs()
                } else {
                    support_penetration(
                        &k,
                        f.mesh.positions.iter().map(|p| pose.transform_point(*p) - origin),
                    )
                }
            });
            match board_contact(k.board_size, t.as_dvec3() - origin, penetration) {
                BoardContact::On => {}
                BoardContact::Off => faults.push((Fault::Off, "it left the board".to_string())),
                BoardContact::Below => faults
                    .push((Fault::Below, format!("it reaches {:.2} mm into the board", penetration * 1e3))),
            }
        }
        for (kind, what) in faults {
            if flagged.insert((f.id.0, kind)) {
                match kind {
                    Fault::NonFinite => health.non_finite += 1,
                    Fault::TooFast => health.too_fast += 1,
                    Fault::Off => health.off_board += 1,
                    Fault::Below => health.below_board += 1,
                }
                health.notes.push(format!("fragment {} at {:?}: {what}", f.id, t));
                tracing::warn!(fragment = %f.id, position = ?t, "physics fault: {what}");
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::mesh::{FaceTag, Mesh};
    use crate::engine::fragment::{FragmentId, Lineage};
    use std::sync::Arc;

    /// A fragment whose vertices span no volume has no convex hull. It is
    /// counted and noted once, not again at every step.
    #[test]
    fn a_degenerate_fragment_is_counted_once() {
        let mut world = World::new();
        world.insert_resource(Physics::new(PhysicsSpec::default()));
        world.init_resource::<PhysicsHealth>();
        let scene = crate::core::scene::Scene::parse(
            "Scene(name: \"t\", ingredients: [(shape: Cuboid(size: (0.03, 0.03, 0.03)), skin: (0.5, 0.5, 0.5), flesh: (0.9, 0.9, 0.9))])",
            "<test>",
        )
        .expect("a scene");
        world.insert_resource(ActiveScene(scene));
        // Collinear vertices: parry finds no convex hull (a flat, coplanar
        // set still gets a thin one).
        let flat = Mesh {
            positions: vec![
                DVec3::new(0.0, 0.0, 0.0),
                DVec3::new(0.01, 0.0, 0.0),
                DVec3::new(0.02, 0.0, 0.0),
                DVec3::new(0.03, 0.0, 0.0),
            ],
            triangles: vec![[0, 1, 2], [2, 1, 3], [0, 2, 1], [2, 3, 1]],
            tags: vec![FaceTag::Skin; 4],
        };
        let fragment = Fragment {
            id: FragmentId(7),
            mesh: Arc::new(flat),
            volume: 0.0,
            lineage: Lineage { parent: None, cut: None, ingredient: 0 },
        };
        world.spawn((fragment, Pose::default()));
        let mut schedule = Schedule::default();
        schedule.add_systems(init_fragment_bodies);
        for _ in 0..5 {
            schedule.run(&mut world);
        }
        let health = world.resource::<PhysicsHealth>();
        assert_eq!(health.no_collider, 1, "{:?}", health.notes);
        assert_eq!(health.notes.len(), 1, "{:?}", health.notes);
        assert_eq!(world.query::<&NoCollider>().iter(&world).count(), 1);
    }
}
