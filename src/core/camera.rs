//! The pinhole camera: pose from the scene (the paper's placement), field of
//! view and resolution, and the ray through each pixel centre.

use crate::core::scene::{CameraSpec, Kitchen};
use glam::{Mat4, Vec3};

/// A pinhole camera in the world frame (z up), metres and radians.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CameraModel {
    /// Centre of projection, world frame.
    pub eye: Vec3,
    /// Unit optical axis (z-depth is measured along it).
    pub forward: Vec3,
    /// Unit image-right direction.
    pub right: Vec3,
    /// Unit image-up direction.
    pub up: Vec3,
    /// Horizontal field of view, radians.
    pub fov_x: f32,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// Near clipping distance, metres.
    pub near: f32,
    /// Far clipping distance, metres.
    pub far: f32,
}

impl CameraModel {
    /// The scene's camera: `distance` in front of the board centre (on its
    /// -y side), `height` above the floor, looking towards +y, tilted down.
    pub fn from_spec(spec: &CameraSpec, kitchen: &Kitchen) -> Self {
        let t = spec.tilt as f32;
        let board = kitchen.board_origin().as_vec3();
        let eye = Vec3::new(board.x, board.y - spec.distance as f32, spec.height as f32);
        let forward = Vec3::new(0.0, t.cos(), -t.sin());
        let right = Vec3::X;
        let up = right.cross(forward);
        Self {
            eye,
            forward,
            right,
            up,
            fov_x: spec.fov.horizontal() as f32,
            height: spec.resolution.height,
            width: spec.resolution.width,
            near: spec.near as f32,
            far: spec.far as f32,
        }
    }

    /// The same camera at another resolution.
    pub fn with_resolution(mut self, height: u32, width: u32) -> Self {
        self.height = height;
        self.width = width;
        self
    }

    /// tan of half the horizontal and vertical fields of view.
    pub fn tan_half(&self) -> (f32, f32) {
        let tx = (0.5 * self.fov_x).tan();
        (tx, tx * self.height as f32 / self.width as f32)
    }

    /// Vertical field of view, radians.
    pub fn fov_y(&self) -> f32 {
        2.0 * self.tan_half().1.atan()
    }

    /// Direction through the centre of pixel (row `i`, column `j`), scaled
    /// so that its component along `forward` is 1 (so z-depth = ray parameter).
    pub fn pixel_ray(&self, i: u32, j: u32) -> Vec3 {
        let (tx, ty) = self.tan_half();
        let u = ((j as f32 + 0.5) / self.width as f32) * 2.0 - 1.0;
        let v = 1.0 - ((i as f32 + 0.5) / self.height as f32) * 2.0;
        self.forward + self.right * (u * tx) + self.up * (v * ty)
    }

    /// The pixel (row, column) a world point projects to, if it is in view.
    pub fn project(&self, p: Vec3) -> Option<(f32, f32, f32)> {
        let d = p - self.eye;
        let z = d.dot(self.forward);
        if z <= 0.0 {
            return None;
        }
        let (tx, ty) = self.tan_half();
        let u = d.dot(self.right) / (z * tx);
        let v = d.dot(self.up) / (z * ty);
        let j = (u + 1.0) * 0.5 * self.width as f32;
        let i = (1.0 - v) * 0.5 * self.height as f32;
        (u.abs() <= 1.0 && v.abs() <= 1.0).then_some((i, j, z))
    }

    /// World-to-clip matrix for wgpu (right-handed, depth in [0, 1]).
    pub fn view_projection(&self) -> Mat4 {
        let aspect = self.width as f32 / self.height as f32;
        // wgpu's NDC: y up, depth in [0, 1] (the Direct3D convention).
        let proj = glam::camera::rh::proj::directx::perspective(self.fov_y(), aspect, self.near, self.far);
        proj * glam::camera::rh::view::look_to_mat4(self.eye, self.forward, self.up)
    }
}
