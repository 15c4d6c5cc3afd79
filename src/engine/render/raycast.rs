//! The CPU renderer: one parry `TriMesh` (with its BVH) per frame, a ray per
//! pixel centre, back faces culled, rows in parallel with rayon.

use super::{CameraModel, Frame, Lighting, RenderError, RenderScene, Renderer, linear_to_srgb8};
use rapier3d::parry::query::{Ray, RayCullingMode};
use rapier3d::parry::shape::TriMesh;
use rayon::prelude::*;

/// The ray-cast renderer.
#[derive(Clone, Debug)]
pub struct RayCaster {
    lighting: Lighting,
}

impl RayCaster {
    /// A ray caster with `lighting`.
    pub fn new(lighting: Lighting) -> Self {
        Self { lighting }
    }
}

impl Renderer for RayCaster {
    fn render(&mut self, camera: &CameraModel, scene: &RenderScene) -> Result<Frame, RenderError> {
        let (h, w) = (camera.height, camera.width);
        if h == 0 || w == 0 {
            return Err(RenderError::Resolution { height: h, width: w, why: "a side is zero".into() });
        }
        let mut frame = Frame::blank(h, w);
        if scene.is_empty() {
            return Ok(frame);
        }
        let vertices: Vec<_> = scene.triangles.iter().flatten().copied().collect();
        let indices: Vec<[u32; 3]> = (0..scene.len() as u32).map(|i| [3 * i, 3 * i + 1, 3 * i + 2]).collect();
        let mesh = TriMesh::new(vertices, indices)
            .map_err(|e| RenderError::Scene(format!("the ray caster cannot index the triangles: {e:?}")))?;
        let lighting = self.lighting;
        frame
            .rgb
            .par_chunks_mut(3 * w as usize)
            .zip(frame.depth.par_chunks_mut(w as usize))
            .enumerate()
            .for_each(|(i, (rgb_row, depth_row))| {
                for j in 0..w {
                    let dir = camera.pixel_ray(i as u32, j);
                    let ray = Ray::new(camera.eye, dir);
                    // The ray's parameter is z-depth (dir . forward = 1).
                    let Some(hit) =
                        mesh.cast_local_ray_with_culling(&ray, camera.far, RayCullingMode::IgnoreBackfaces)
                    else {
                        continue;
                    };
                    if hit.time_of_impact < camera.near {
                        continue;
                    }
                    let t = hit.subshape as usize;
                    let c = lighting.shade(scene.normals[t], scene.albedo[t]);
                    let k = 3 * j as usize;
                    rgb_row[k..k + 3].copy_from_slice(&c.map(linear_to_srgb8));
                    depth_row[j as usize] = hit.time_of_impact;
                }
            });
        Ok(frame)
    }

    fn describe(&self) -> String {
        format!("CPU ray caster (parry BVH, rayon, {} threads)", rayon::current_num_threads())
    }
}
