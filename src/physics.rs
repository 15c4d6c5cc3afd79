//! The rapier3d world as a resource: set-up from the scene, bodies for new
//! fragments, stepping, pose writeback, and a health check that counts
//! failures (NaN, exploding speed, pieces off the board) instead of hiding them.

use crate::fragment::{Board, Fragment, Pose, Table, Velocity};
use crate::kitchen::ActiveScene;
use crate::plugin::{MandolineStartup, MandolineSystems};
use crate::scene::PhysicsSpec;
use bevy_app::prelude::*;
use bevy_ecs::intern::Interned;
use bevy_ecs::prelude::*;
use bevy_ecs::schedule::ScheduleLabel;
use glam::Vec3;
use rapier3d::prelude::*;

/// Wraps rapier3d: adds [`Physics`], [`SimClock`], [`PhysicsHealth`]; creates
/// bodies for new fragments, steps, and writes poses back.
pub struct PhysicsPlugin {
    schedule: Interned<dyn ScheduleLabel>,
}

impl Default for PhysicsPlugin {
    fn default() -> Self {
        Self { schedule: Update.intern() }
    }
}

impl PhysicsPlugin {
    /// Runs the physics systems in `schedule` (one step per run) instead of `Update`.
    pub fn in_schedule(schedule: impl ScheduleLabel) -> Self {
        Self { schedule: schedule.intern() }
    }
}

impl Plugin for PhysicsPlugin {
    fn build(&self, app: &mut App) {
        app.init_resource::<SimClock>()
            .init_resource::<PhysicsHealth>()
            .add_systems(Startup, (setup_physics, setup_kitchen).chain().in_set(MandolineStartup::Physics))
            .add_systems(
                self.schedule,
                (
                    init_fragment_bodies.in_set(MandolineSystems::SyncBodies),
                    step_simulation.in_set(MandolineSystems::Step),
                    (writeback_fragments, check_health).chain().in_set(MandolineSystems::Writeback),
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
}

impl Physics {
    /// A world stepping at `spec.dt` with gravity along -z.
    pub fn new(spec: PhysicsSpec) -> Self {
        let mut world = PhysicsWorld::new();
        world.gravity = Vec3::new(0.0, 0.0, -spec.gravity as f32);
        world.integration_parameters.dt = spec.dt as f32;
        world.integration_parameters.length_unit = spec.length_unit as f32;
        world.integration_parameters.num_solver_iterations = spec.solver_iterations as usize;
        Self { world, spec }
    }

    /// Whether every dynamic body is asleep.
    pub fn all_asleep(&self) -> bool {
        self.world.bodies.iter().filter(|(_, b)| b.is_dynamic()).all(|(_, b)| b.is_sleeping())
    }

    /// Removes a body and its colliders.
    pub fn remove(&mut self, handle: &BodyHandle) {
        self.world.remove_body(handle.body);
    }

    /// Creates a dynamic body with a convex-hull collider for a fragment.
    /// Returns `None` if the fragment's vertices span no volume.
    pub fn add_fragment(
        &mut self,
        fragment: &Fragment,
        pose: &Pose,
        velocity: &Velocity,
    ) -> Option<BodyHandle> {
        let points: Vec<Vec3> = fragment.mesh.positions.iter().map(|p| p.as_vec3()).collect();
        let collider = ColliderBuilder::convex_hull(&points)?
            .density(self.spec.density as f32)
            .friction(self.spec.friction as f32)
            .restitution(self.spec.restitution as f32)
            .user_data(fragment.id.0 as u128)
            .build();
        let mut body = RigidBodyBuilder::dynamic()
            .pose(Pose3::from_parts(pose.translation, pose.rotation))
            .linvel(velocity.linear)
            .angvel(velocity.angular)
            .linear_damping(self.spec.linear_damping as f32)
            .angular_damping(self.spec.angular_damping as f32)
            .user_data(fragment.id.0 as u128)
            .build();
        body.activation_mut().time_until_sleep = self.spec.sleep_time as f32;
        let (body, collider) = self.world.insert(body, collider);
        Some(BodyHandle { body, collider })
    }
}

/// Handles of an entity's rapier body and collider (added by the engine).
#[derive(Component, Clone, Copy, Debug, PartialEq, Eq)]
pub struct BodyHandle {
    /// The rigid body.
    pub body: RigidBodyHandle,
    /// Its collider.
    pub collider: ColliderHandle,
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
    /// Fragments found off the board (below its surface or beyond its edges).
    pub off_board: u32,
    /// Fragments that got no collider (degenerate hull).
    pub no_collider: u32,
    /// Human-readable notes, one per event.
    pub notes: Vec<String>,
}

impl PhysicsHealth {
    /// Whether anything went wrong.
    pub fn is_ok(&self) -> bool {
        self.non_finite + self.too_fast + self.off_board + self.no_collider == 0
    }
}

fn setup_physics(mut commands: Commands, scene: Res<ActiveScene>) {
    commands.insert_resource(Physics::new(scene.0.file.physics));
}

/// Fixed colliders for the table and the board; the board's collider is
/// thickened downward into the table (same top surface) so thin slices
/// cannot tunnel through a 1 mm plate.
fn setup_kitchen(mut commands: Commands, scene: Res<ActiveScene>, mut physics: ResMut<Physics>) {
    let k = scene.0.file.kitchen;
    let friction = physics.spec.friction as f32;
    let table_thickness = 0.05f32;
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
    let extra = 0.02f32;
    let top = (k.table_top + k.board_size.z) as f32;
    let h = k.board_size.z as f32 + extra;
    let board = physics.world.insert(
        RigidBodyBuilder::fixed().translation(Vec3::new(0.0, 0.0, top - 0.5 * h)),
        ColliderBuilder::cuboid(0.5 * k.board_size.x as f32, 0.5 * k.board_size.y as f32, 0.5 * h)
            .friction(friction),
    );
    commands.spawn((Board, BodyHandle { body: board.0, collider: board.1 }));
}

fn init_fragment_bodies(
    mut commands: Commands,
    mut physics: ResMut<Physics>,
    mut health: ResMut<PhysicsHealth>,
    new: Query<(Entity, &Fragment, &Pose, Option<&Velocity>), Without<BodyHandle>>,
) {
    for (entity, fragment, pose, velocity) in &new {
        let velocity = velocity.copied().unwrap_or_default();
        match physics.add_fragment(fragment, pose, &velocity) {
            Some(handle) => {
                commands.entity(entity).insert((handle, velocity));
            }
            None => {
                health.no_collider += 1;
                health.notes.push(format!(
                    "fragment {} has no convex hull (degenerate); it does not move",
                    fragment.id
                ));
                tracing::error!(fragment = %fragment.id, "fragment has a degenerate hull; no collider");
            }
        }
    }
}

fn step_simulation(mut physics: ResMut<Physics>, mut clock: ResMut<SimClock>) {
    physics.world.step();
    clock.steps += 1;
    clock.time = clock.steps as f64 * physics.spec.dt;
}

fn writeback_fragments(
    physics: Res<Physics>,
    mut q: Query<(&BodyHandle, &mut Pose, &mut Velocity), With<Fragment>>,
) {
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

/// Counts each fragment's first failure of each kind.
fn check_health(
    scene: Res<ActiveScene>,
    physics: Res<Physics>,
    mut health: ResMut<PhysicsHealth>,
    mut flagged: Local<std::collections::HashSet<(u32, u8)>>,
    q: Query<(&Fragment, &Pose, &Velocity)>,
) {
    let k = scene.0.file.kitchen;
    let top = (k.table_top + k.board_size.z) as f32;
    let (hx, hy) = (0.5 * k.board_size.x as f32, 0.5 * k.board_size.y as f32);
    for (f, pose, vel) in &q {
        let finite = pose.translation.is_finite() && pose.rotation.is_finite() && vel.linear.is_finite();
        let t = pose.translation;
        let checks = [
            (0u8, !finite, "its pose or velocity is not finite"),
            (
                1,
                finite && vel.linear.length() > physics.spec.max_speed as f32,
                "it moves faster than physics.max_speed",
            ),
            (2, finite && (t.z < top - 0.005 || t.x.abs() > hx || t.y.abs() > hy), "it left the board"),
        ];
        for (kind, failed, what) in checks {
            if failed && flagged.insert((f.id.0, kind)) {
                match kind {
                    0 => health.non_finite += 1,
                    1 => health.too_fast += 1,
                    _ => health.off_board += 1,
                }
                health.notes.push(format!("fragment {} at {:?}: {what}", f.id, t));
                tracing::warn!(fragment = %f.id, position = ?t, "physics fault: {what}");
            }
        }
    }
}
