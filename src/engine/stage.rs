//! The scene set up in the world: [`ActiveScene`] as a resource, the
//! start-up system that spawns the ingredients as fragments resting on the
//! board ([`ScenePlugin`]), and the kitchen's fixed items (table and board,
//! [`kitchen_items`]) that physics, capture and export all place.

use crate::core::mesh::{Mesh, Shape};
use crate::core::scene::Scene;
use crate::engine::fragment::{Fragment, FragmentIds, Lineage, Material, Pose, Velocity};
use crate::engine::schedule::MandolineStartup;
use bevy_app::prelude::*;
use bevy_ecs::prelude::*;
use glam::{DVec3, Quat, Vec3};
use std::sync::Arc;

/// The validated scene the world was built from.
#[derive(Resource, Clone, Debug)]
pub struct ActiveScene(pub Scene);

/// Inserts the scene and spawns its ingredients. If the host already
/// inserted an [`ActiveScene`], that one is kept (and a warning says so).
pub struct ScenePlugin {
    scene: Scene,
}

impl ScenePlugin {
    /// A plugin for `scene`.
    pub fn new(scene: Scene) -> Self {
        Self { scene }
    }
}

impl Plugin for ScenePlugin {
    fn build(&self, app: &mut App) {
        if app.world().contains_resource::<ActiveScene>() {
            tracing::warn!(
                "an ActiveScene is already present; ScenePlugin keeps it and ignores its own scene"
            );
        } else {
            app.insert_resource(ActiveScene(self.scene.clone()));
        }
        app.init_resource::<FragmentIds>()
            .add_systems(Startup, spawn_ingredients.in_set(MandolineStartup::Ingredients));
    }
}

/// Where a failure to build an ingredient is recorded (validation makes it
/// unreachable for loaded scenes; embedders can still pass bad values).
#[derive(Resource, Clone, Debug, Default)]
pub struct SpawnErrors(pub Vec<String>);

/// Spawns one fragment per ingredient, its mesh centred on its centroid,
/// resting on the board surface.
pub fn spawn_ingredients(mut commands: Commands, scene: Res<ActiveScene>, mut ids: ResMut<FragmentIds>) {
    let scene = &scene.0;
    let origin = scene.file.world.kitchen.board_origin();
    let mut errors = Vec::new();
    for (i, ing) in scene.file.ingredients.iter().enumerate() {
        let mesh = match scene.ingredient_mesh(i) {
            Ok(m) => m,
            Err(e) => {
                errors.push(format!("ingredients[{i}]: {e}"));
                continue;
            }
        };
        let (rot, trans) = scene.ingredient_placement(i, &mesh);
        let centroid = mesh.centroid();
        let body_mesh = mesh.map_positions(|p| p - centroid);
        // A hair above the board so the first contact is clean.
        let lift = DVec3::new(0.0, 0.0, 2e-4);
        let world = origin + trans + rot * centroid + lift;
        let id = ids.allocate();
        commands.spawn((
            Fragment {
                id,
                volume: body_mesh.volume(),
                mesh: Arc::new(body_mesh),
                lineage: Lineage { parent: None, cut: None, ingredient: i },
            },
            Material { skin: ing.skin, flesh: ing.flesh },
            Pose { translation: world.as_vec3(), rotation: rot.as_quat() },
            Velocity::default(),
        ));
    }
    if !errors.is_empty() {
        commands.insert_resource(SpawnErrors(errors));
    }
}

/// The table top's thickness, metres: its collider and its drawn box.
pub const TABLE_THICKNESS: f64 = 0.05;

/// The board and table as boxes, with their world poses.
pub fn kitchen_items(scene: &Scene) -> Vec<(String, Mesh, Pose, Material)> {
    let k = scene.file.world.kitchen;
    let mut out = Vec::new();
    let table_t = TABLE_THICKNESS;
    let boxes = [
        (
            "table",
            DVec3::new(k.table_size.0, k.table_size.1, table_t),
            k.table_top - 0.5 * table_t,
            k.table_colour,
        ),
        ("board", k.board_size, k.table_top + 0.5 * k.board_size.z, k.board_colour),
    ];
    for (name, size, z, colour) in boxes {
        if let Ok(mesh) = (Shape::Cuboid { size }).mesh() {
            let pose = Pose { translation: Vec3::new(0.0, 0.0, z as f32), rotation: Quat::IDENTITY };
            out.push((name.to_string(), mesh, pose, Material { skin: colour, flesh: colour }));
        }
    }
    out
}
