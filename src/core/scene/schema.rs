//! The scene file's schema: what a user writes, in RON. All lengths are
//! metres, angles radians, times seconds, colours sRGB in [0, 1].

use crate::core::manipulation::{KnifeSpec, Manipulation, Ranges};
use crate::core::mesh::{Shape, Tessellation};
use crate::core::planner_kind::PlannerKind;
use glam::DVec3;
use serde::{Deserialize, Serialize};

/// A scene: its name and seed, the world it is made in, what lies on the
/// board and what happens. Written flat in a `.ron` file (each world
/// section is a top-level field, see [`SceneFileRepr`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(from = "SceneFileRepr", into = "SceneFileRepr")]
pub struct SceneFile {
    /// Name; the default output folder is `out/<name>/`.
    pub name: String,
    /// Seed of every random choice the scene makes.
    pub seed: u64,
    /// Kitchen, camera, knife, physics, tessellation and ranges.
    pub world: WorldSettings,
    /// What lies on the board at the start.
    pub ingredients: Vec<IngredientSpec>,
    /// What happens, in order.
    pub script: Vec<Step>,
}

/// The world a scene is made in, and a data set's samples are: one struct,
/// nested in both [`SceneFile`] and `dataset::GenerateConfig`. In files
/// its sections are written as top-level fields (`kitchen: (...)`,
/// `camera: (...)`, ...), each optional.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct WorldSettings {
    /// Table and cutting board.
    pub kitchen: Kitchen,
    /// The RGB-D camera.
    pub camera: CameraSpec,
    /// The knife.
    pub knife: KnifeSpec,
    /// Simulation settings.
    pub physics: PhysicsSpec,
    /// How finely round ingredients are tessellated.
    pub tessellation: Tessellation,
    /// The declared range of each manipulation parameter.
    pub manipulation_ranges: Ranges,
}

/// A scene as written in a `.ron` file: [`SceneFile`] with the world's
/// sections flat. (serde cannot combine `#[serde(flatten)]` with
/// `deny_unknown_fields` or keep `line:col` through it, so the file's shape
/// is its own struct, converted on load.)
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename = "Scene", deny_unknown_fields)]
pub struct SceneFileRepr {
    /// Name; the default output folder is `out/<name>/`.
    pub name: String,
    /// Seed of every random choice the scene makes.
    #[serde(default)]
    pub seed: u64,
    /// Table and cutting board.
    #[serde(default)]
    pub kitchen: Kitchen,
    /// The RGB-D camera.
    #[serde(default)]
    pub camera: CameraSpec,
    /// The knife.
    #[serde(default)]
    pub knife: KnifeSpec,
    /// Simulation settings.
    #[serde(default)]
    pub physics: PhysicsSpec,
    /// How finely round ingredients are tessellated.
    #[serde(default)]
    pub tessellation: Tessellation,
    /// The declared range of each manipulation parameter.
    #[serde(default)]
    pub manipulation_ranges: Ranges,
    /// What lies on the board at the start.
    pub ingredients: Vec<IngredientSpec>,
    /// What happens, in order.
    #[serde(default)]
    pub script: Vec<Step>,
}

impl From<SceneFileRepr> for SceneFile {
    fn from(r: SceneFileRepr) -> Self {
        let SceneFileRepr {
            name,
            seed,
            kitchen,
            camera,
            knife,
            physics,
            tessellation,
            manipulation_ranges,
            ingredients,
            script,
        } = r;
        let world = WorldSettings { kitchen, camera, knife, physics, tessellation, manipulation_ranges };
        Self { name, seed, world, ingredients, script }
    }
}

impl From<SceneFile> for SceneFileRepr {
    fn from(f: SceneFile) -> Self {
        let SceneFile { name, seed, world, ingredients, script } = f;
        let WorldSettings { kitchen, camera, knife, physics, tessellation, manipulation_ranges } = world;
        Self {
            name,
            seed,
            kitchen,
            camera,
            knife,
            physics,
            tessellation,
            manipulation_ranges,
            ingredients,
            script,
        }
    }
}

/// The table and the cutting board fixed on it (the paper's Sec. VI-A).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Kitchen {
    /// Height of the table top above the floor, metres.
    pub table_top: f64,
    /// Table top extent (x, y), metres.
    pub table_size: (f64, f64),
    /// Board extent (x along the long side, y across, z thickness), metres.
    pub board_size: DVec3,
    /// Table colour, sRGB.
    pub table_colour: Rgb,
    /// Board colour, sRGB.
    pub board_colour: Rgb,
    /// Floor colour, sRGB (the floor fills the view behind the table).
    pub floor_colour: Rgb,
}

impl Default for Kitchen {
    fn default() -> Self {
        Self {
            table_top: 0.774,
            table_size: (1.2, 0.8),
            board_size: DVec3::new(0.382, 0.24, 0.001),
            table_colour: Rgb(0.55, 0.42, 0.30),
            board_colour: Rgb(0.86, 0.78, 0.62),
            floor_colour: Rgb(0.42, 0.42, 0.45),
        }
    }
}

impl Kitchen {
    /// World position of the board frame's origin (centre of the board's
    /// top surface), metres; world z is up from the floor.
    pub fn board_origin(&self) -> DVec3 {
        DVec3::new(0.0, 0.0, self.table_top + self.board_size.z)
    }
}

/// An sRGB colour, each channel in [0, 1].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Rgb(pub f32, pub f32, pub f32);

impl Rgb {
    /// The channels as an array.
    pub fn to_array(self) -> [f32; 3] {
        [self.0, self.1, self.2]
    }

    /// Linear-light channels (for glTF base colours and shading).
    pub fn to_linear(self) -> [f32; 3] {
        self.to_array().map(|c| if c <= 0.04045 { c / 12.92 } else { ((c + 0.055) / 1.055).powf(2.4) })
    }
}

/// The camera's field of view.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum FieldOfView {
    /// Horizontal field of view, radians.
    Horizontal(f64),
    /// Gazebo's default camera: 1.047 rad horizontal.
    Gazebo,
}

impl FieldOfView {
    /// Horizontal field of view, radians.
    pub fn horizontal(&self) -> f64 {
        match *self {
            FieldOfView::Horizontal(v) => v,
            FieldOfView::Gazebo => 1.047,
        }
    }
}

/// Image size in pixels.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Resolution {
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
}

/// The RGB-D camera, placed as in the paper: in front of the board (on its
/// -y side), `distance` from the board centre horizontally, `height` above
/// the floor, looking towards +y and tilted down by `tilt`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraSpec {
    /// Horizontal distance from the board centre, metres.
    pub distance: f64,
    /// Height above the floor, metres.
    pub height: f64,
    /// Downward tilt, radians.
    pub tilt: f64,
    /// Field of view.
    pub fov: FieldOfView,
    /// Image size.
    pub resolution: Resolution,
    /// Near clipping distance, metres.
    pub near: f64,
    /// Far clipping distance, metres.
    pub far: f64,
}

impl Default for CameraSpec {
    /// The paper's pose, a 0.45 rad horizontal view framing the board, 128x256.
    fn default() -> Self {
        Self {
            distance: 1.15,
            height: 1.15,
            tilt: 0.27,
            fov: FieldOfView::Horizontal(0.45),
            resolution: Resolution { height: 128, width: 256 },
            near: 0.05,
            far: 10.0,
        }
    }
}

/// Simulation settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PhysicsSpec {
    /// Time step, seconds.
    pub dt: f64,
    /// Gravity, metres per second squared (pointing down).
    pub gravity: f64,
    /// rapier's length unit, metres: its contact tolerances scale with it.
    pub length_unit: f64,
    /// Solver iterations per step.
    pub solver_iterations: u32,
    /// Friction coefficient of ingredients, board and knife.
    pub friction: f64,
    /// Restitution of ingredients.
    pub restitution: f64,
    /// Ingredient density, kg per cubic metre.
    pub density: f64,
    /// Thinnest and smallest piece a cut may leave.
    pub min_piece: MinPiece,
    /// Linear speed above which a fragment is taken to have exploded, m/s.
    pub max_speed: f64,
    /// How long a body must stay still before it sleeps, seconds.
    pub sleep_time: f64,
    /// Linear damping of fragments, 1/s (air and contact losses).
    pub linear_damping: f64,
    /// Angular damping of fragments, 1/s: air only (rolling is resisted by
    /// `rolling_resistance`, which acts at contacts and not in flight).
    pub angular_damping: f64,
    /// Rolling resistance of each ingredient kind (dimensionless): at each
    /// contact, a torque of at most `mu_r * R * N` opposes the relative
    /// rotation, `R` being the piece's distance from its centre of mass to
    /// the centre of pressure and `N` the normal force (Box2D v3.1's model;
    /// see `docs/physics.md` for the values and their sources).
    pub rolling_resistance: PerKind,
    /// Spinning (torsional) resistance of each ingredient kind
    /// (dimensionless): the same limit about the contact normal.
    pub spinning_resistance: PerKind,
}

/// A material coefficient for each kind of ingredient, with a default for
/// the kinds not named (`rolling_resistance: (default: 0.024, cylinder:
/// Some(0.05))`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PerKind {
    /// For every kind not named below.
    pub default: f64,
    /// Boxes.
    #[serde(default)]
    pub cuboid: Option<f64>,
    /// Flat-ended cylinders.
    #[serde(default)]
    pub cylinder: Option<f64>,
    /// Cucumbers.
    #[serde(default)]
    pub cucumber: Option<f64>,
    /// Carrots.
    #[serde(default)]
    pub carrot: Option<f64>,
    /// Potatoes.
    #[serde(default)]
    pub potato: Option<f64>,
}

impl PerKind {
    /// The same value for every kind.
    pub const fn all(value: f64) -> Self {
        Self { default: value, cuboid: None, cylinder: None, cucumber: None, carrot: None, potato: None }
    }

    /// The value for ingredients of `shape`'s kind.
    pub fn of(&self, shape: &Shape) -> f64 {
        let named = match shape {
            Shape::Cuboid { .. } => self.cuboid,
            Shape::Cylinder { .. } => self.cylinder,
            Shape::Cucumber { .. } => self.cucumber,
            Shape::Carrot { .. } => self.carrot,
            Shape::Potato { .. } => self.potato,
        };
        named.unwrap_or(self.default)
    }

    /// Every value with its field name (`default`, `cuboid`, ...).
    pub fn values(&self) -> impl Iterator<Item = (&'static str, f64)> {
        [
            ("default", Some(self.default)),
            ("cuboid", self.cuboid),
            ("cylinder", self.cylinder),
            ("cucumber", self.cucumber),
            ("carrot", self.carrot),
            ("potato", self.potato),
        ]
        .into_iter()
        .filter_map(|(k, v)| v.map(|v| (k, v)))
    }
}

/// The default rolling and spinning resistance (dimensionless): the DEM
/// calibration of potato tuber on tuber (0.024; potato on rubber is 0.0062),
/// the nearest food value published (`docs/physics.md`).
pub const DEFAULT_ROLLING_RESISTANCE: f64 = 0.024;

impl Default for PhysicsSpec {
    fn default() -> Self {
        Self {
            dt: 1.0 / 240.0,
            gravity: 9.81,
            length_unit: 0.05,
            solver_iterations: 4,
            friction: 0.6,
            restitution: 0.0,
            density: 950.0,
            min_piece: MinPiece::default(),
            max_speed: 5.0,
            sleep_time: 0.25,
            linear_damping: 0.2,
            angular_damping: 0.0,
            rolling_resistance: PerKind::all(DEFAULT_ROLLING_RESISTANCE),
            spinning_resistance: PerKind::all(DEFAULT_ROLLING_RESISTANCE),
        }
    }
}

/// The thinnest and smallest piece a cut may leave; a cut that would leave
/// less is refused for that fragment, with the reason.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MinPiece {
    /// Metres, along the cut plane's normal.
    pub thickness: f64,
    /// Cubic metres.
    pub volume: f64,
}

impl Default for MinPiece {
    fn default() -> Self {
        Self { thickness: 0.002, volume: 2e-8 }
    }
}

/// One ingredient on the board at the start.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IngredientSpec {
    /// A name for reports; defaults to the shape's kind.
    #[serde(default)]
    pub name: Option<String>,
    /// Shape and size.
    pub shape: Shape,
    /// Outer colour, sRGB.
    pub skin: Rgb,
    /// Inner colour shown by cuts, sRGB.
    pub flesh: Rgb,
    /// Where it lies on the board.
    #[serde(default)]
    pub pose: BoardPose,
}

/// A position and heading on the board, board coordinates. The ingredient
/// rests on the board surface (its lowest point at z = 0).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BoardPose {
    /// Metres along the board's long side.
    pub x: f64,
    /// Metres across the board.
    pub y: f64,
    /// Heading about z, radians (0: long axis along x).
    pub yaw: f64,
}

/// One step of a scene's script.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Step {
    /// Make one cut: knife in, split, slide, lift.
    Cut(Manipulation),
    /// Simulate for at most this many seconds, ending early when every
    /// fragment is asleep.
    Settle(f64),
    /// Write the fragments as `<name>.glb` into the output folder.
    Export(String),
    /// Capture an RGB-D frame from the scene's camera as `<name>.png`,
    /// `<name>_depth.png` (16-bit, millimetres) and `<name>_preview.png`.
    Capture(String),
    /// Generate a data set from a generation config (a path relative to this
    /// scene file), into `<output folder>/<config name>/`.
    Generate(String),
    /// Plan a cut toward a goal and make it: the goal is what `goal_cut`
    /// leaves, simulated from the current state in a second world made the
    /// same way; the plan starts from a live capture of the current state
    /// and is made through the knife like any cut. Writes
    /// `<name>_initial`, `<name>_goal` and `<name>_result` captures, the
    /// figure `<name>.png` (initial | goal | predicted | executed) and the
    /// report `<name>.json`.
    PlanCut(PlanCutSpec),
}

/// A [`Step::PlanCut`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanCutSpec {
    /// Names the step's captures, figure and report.
    pub name: String,
    /// The cut whose outcome is the goal, board coordinates.
    pub goal_cut: Manipulation,
    /// The planner (default: `SimCem`, the simulator in the loop, which
    /// needs no model). `Backprop` and `Cem` plan through `model`;
    /// `Random` and `TruthShift(<um>)` are the baseline and the ceiling.
    #[serde(default = "sim_cem")]
    pub planner: PlannerKind,
    /// A trained model's folder (relative to this scene file), for
    /// `Backprop` and `Cem`. The scene's camera and manipulation ranges
    /// must be those it was trained with.
    #[serde(default)]
    pub model: Option<String>,
    /// Parameters held at `goal_cut`'s values (names as in
    /// `manipulation_ranges`).
    #[serde(default)]
    pub fix: Vec<String>,
    /// Settling after the executed cut (and the goal's), seconds.
    #[serde(default = "default_plan_settle")]
    pub settle_seconds: f64,
    /// Seed of the planner's draws.
    #[serde(default)]
    pub seed: u64,
}

fn default_plan_settle() -> f64 {
    2.0
}

/// A PlanCut's default planner.
fn sim_cem() -> PlannerKind {
    PlannerKind::SimCem
}
