//! Headless RGB-D rendering: the camera model, the triangle list a frame is
//! drawn from, and two renderers behind one [`Renderer`] trait: wgpu
//! offscreen ([`GpuRenderer`], Vulkan or GL; Mesa's lavapipe/llvmpipe on a
//! machine without a GPU) and a CPU ray caster over a parry BVH with rayon
//! ([`RayCaster`]).
//!
//! Both draw the same thing: Lambert plus ambient shading of flat faces,
//! sRGB 8-bit colour, and metric z-depth (metres along the optical axis;
//! 0 where no surface is hit), sampled at pixel centres, back faces culled.

mod gpu;
pub mod images;
mod raycast;

pub use crate::core::camera::CameraModel;
pub use gpu::GpuRenderer;
pub use raycast::RayCaster;

use crate::core::exit::ExitKind;
use glam::Vec3;

/// Lighting shared by both renderers: direction towards the light (world),
/// ambient and diffuse weights.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lighting {
    /// Unit vector towards the light, world frame.
    pub towards_light: Vec3,
    /// Ambient weight.
    pub ambient: f32,
    /// Diffuse (Lambert) weight.
    pub diffuse: f32,
}

impl Default for Lighting {
    /// A light above and in front of the board, on the camera's side.
    fn default() -> Self {
        Self { towards_light: Vec3::new(0.25, -0.45, 1.0).normalize(), ambient: 0.35, diffuse: 0.65 }
    }
}

impl Lighting {
    /// Shaded linear colour of a face with unit normal `n` and linear albedo `c`.
    pub fn shade(&self, n: Vec3, c: [f32; 3]) -> [f32; 3] {
        let k = self.ambient + self.diffuse * n.dot(self.towards_light).max(0.0);
        c.map(|v| (v * k).min(1.0))
    }
}

/// What a frame is drawn from: world-space triangles with a flat normal and
/// a linear albedo each.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RenderScene {
    /// Triangle corners, world frame, metres, counter-clockwise from outside.
    pub triangles: Vec<[Vec3; 3]>,
    /// Unit outward normal of each triangle.
    pub normals: Vec<Vec3>,
    /// Linear albedo of each triangle.
    pub albedo: Vec<[f32; 3]>,
}

impl RenderScene {
    /// Appends a triangle (its normal from its winding).
    pub fn push(&mut self, tri: [Vec3; 3], albedo: [f32; 3]) {
        let n = (tri[1] - tri[0]).cross(tri[2] - tri[0]).normalize_or_zero();
        self.triangles.push(tri);
        self.normals.push(n);
        self.albedo.push(albedo);
    }

    /// Number of triangles.
    pub fn len(&self) -> usize {
        self.triangles.len()
    }

    /// Whether there is nothing to draw.
    pub fn is_empty(&self) -> bool {
        self.triangles.is_empty()
    }
}

/// One RGB-D image.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// sRGB, 8 bits a channel, row-major from the top-left, 3 bytes a pixel.
    pub rgb: Vec<u8>,
    /// Metric z-depth, metres, row-major; 0 where nothing was hit.
    pub depth: Vec<f32>,
}

impl Frame {
    /// An empty (black, no-hit) frame.
    pub fn blank(height: u32, width: u32) -> Self {
        let n = (height * width) as usize;
        Self { height, width, rgb: vec![0; n * 3], depth: vec![0.0; n] }
    }

    /// Depth at row `i`, column `j`, metres.
    pub fn depth_at(&self, i: u32, j: u32) -> f32 {
        self.depth[(i * self.width + j) as usize]
    }
}

/// Which renderer to use.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum RendererChoice {
    /// The GPU path when an adapter exists, else the ray caster (the log says which and why).
    #[default]
    Auto,
    /// wgpu offscreen; an error if no adapter exists.
    Gpu,
    /// The CPU ray caster.
    Cpu,
}

impl std::str::FromStr for RendererChoice {
    type Err = RenderError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "auto" => Ok(Self::Auto),
            "gpu" => Ok(Self::Gpu),
            "cpu" => Ok(Self::Cpu),
            other => Err(RenderError::BadChoice(other.to_string())),
        }
    }
}

/// Why a frame could not be rendered.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RenderError {
    /// No wgpu adapter (GPU, or Mesa's CPU Vulkan/GL driver) was found.
    #[error(
        "no GPU adapter found (tried Vulkan and GL: {0}); install Mesa's drivers (apt-get install -y libvulkan1 mesa-vulkan-drivers) or use --renderer cpu"
    )]
    NoAdapter(wgpu::RequestAdapterError),
    /// The device could not be opened.
    #[error("cannot open the GPU device on {adapter}: {cause}")]
    Device {
        /// Adapter name.
        adapter: String,
        /// Why.
        cause: wgpu::RequestDeviceError,
    },
    /// Rendering or readback failed on the GPU (what went wrong, for the user).
    #[error("GPU rendering failed: {0}")]
    Gpu(String),
    /// Rendering or readback failed on the GPU, by wgpu's word.
    #[error("GPU rendering failed: {0}")]
    Wgpu(WgpuError),
    /// The resolution is unusable.
    #[error(
        "camera.resolution {height}x{width} (H x W) is unusable: {why}; use 8..=4096 on each side (the paper uses 128x256)"
    )]
    Resolution {
        /// Rows.
        height: u32,
        /// Columns.
        width: u32,
        /// Why.
        why: String,
    },
    /// The triangles cannot be drawn (a degenerate scene).
    #[error("cannot draw the scene: {0}")]
    Scene(String),
    /// An unknown `--renderer` value.
    #[error("unknown renderer {0:?}; use auto, gpu or cpu")]
    BadChoice(String),
}

/// What wgpu reported when a render or its readback failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum WgpuError {
    /// Waiting for the GPU failed.
    #[error("{0}")]
    Poll(wgpu::PollError),
    /// The readback's callback was dropped unanswered.
    #[error("{0}")]
    Unanswered(std::sync::mpsc::RecvError),
    /// A readback buffer could not be mapped.
    #[error("readback: {0}")]
    Readback(wgpu::BufferAsyncError),
    /// A mapped buffer's range could not be viewed.
    #[error("{0}")]
    Range(wgpu::MapRangeError),
}

impl WgpuError {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            Self::Poll(_) | Self::Unanswered(_) | Self::Readback(_) | Self::Range(_) => ExitKind::BadInput,
        }
    }
}

impl RenderError {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            Self::NoAdapter(_)
            | Self::Device { .. }
            | Self::Gpu(_)
            | Self::Wgpu(_)
            | Self::Resolution { .. }
            | Self::Scene(_)
            | Self::BadChoice(_) => ExitKind::BadInput,
        }
    }
}

/// Runs `job` on each of `items` on one thread per renderer, the items
/// dealt out in turn (item k to renderer k mod n), each call lent its
/// thread's renderer. Results come back in item order; `None` where the
/// thread that had the item panicked. With one renderer it runs here.
pub fn on_renderers<T: Sync, R: Send>(
    items: &[T],
    renderers: Vec<&mut Option<Box<dyn Renderer>>>,
    job: impl Fn(&T, &mut Option<Box<dyn Renderer>>) -> R + Sync,
) -> Vec<Option<R>> {
    let n = renderers.len().max(1);
    let mut slots: Vec<Option<R>> = (0..items.len()).map(|_| None).collect();
    if n == 1 {
        if let Some(renderer) = renderers.into_iter().next() {
            for (slot, item) in slots.iter_mut().zip(items) {
                *slot = Some(job(item, renderer));
            }
        }
        return slots;
    }
    let job = &job;
    std::thread::scope(|scope| {
        let handles: Vec<_> = renderers
            .into_iter()
            .enumerate()
            .map(|(t, renderer)| {
                scope.spawn(move || {
                    (t..items.len()).step_by(n).map(|k| (k, job(&items[k], renderer))).collect::<Vec<_>>()
                })
            })
            .collect();
        // A thread that panicked leaves its slots empty.
        for done in handles.into_iter().filter_map(|h| h.join().ok()) {
            for (k, r) in done {
                slots[k] = Some(r);
            }
        }
    });
    slots
}

/// Like [`on_renderers`], but each thread gets its share of `items` at
/// once (item k to renderer k mod n, in order), so that it can set up
/// once for all of them: `job` returns one result per item it was given.
/// Results come back in item order; `None` where a thread panicked or
/// returned too few.
pub fn on_renderers_batched<T: Sync + Clone, R: Send>(
    items: &[T],
    renderers: Vec<&mut Option<Box<dyn Renderer>>>,
    job: impl Fn(&[T], &mut Option<Box<dyn Renderer>>) -> Vec<R> + Sync,
) -> Vec<Option<R>> {
    let n = renderers.len().max(1);
    let dealt: Vec<Vec<T>> = (0..n).map(|t| items.iter().skip(t).step_by(n).cloned().collect()).collect();
    let mut per_thread: Vec<std::vec::IntoIter<R>> = on_renderers(&dealt, renderers, |mine, r| job(mine, r))
        .into_iter()
        .map(|slot| slot.unwrap_or_default().into_iter())
        .collect();
    (0..items.len()).map(|k| per_thread.get_mut(k % n).and_then(Iterator::next)).collect()
}

/// Draws RGB-D frames of a [`RenderScene`] from a [`CameraModel`].
pub trait Renderer: Send + Sync {
    /// Renders one frame. Buffers are (re)filled from `scene` every call.
    fn render(&mut self, camera: &CameraModel, scene: &RenderScene) -> Result<Frame, RenderError>;
    /// A short description ("wgpu Vulkan llvmpipe ...", "CPU ray caster, 2 threads").
    fn describe(&self) -> String;
}

/// Makes the renderer `choice` asks for. `Auto` takes the GPU path when an
/// adapter exists, else the ray caster, and logs which one and why.
pub fn create_renderer(choice: RendererChoice, lighting: Lighting) -> Result<Box<dyn Renderer>, RenderError> {
    match choice {
        RendererChoice::Cpu => {
            let r = RayCaster::new(lighting);
            tracing::info!(renderer = %r.describe(), "renderer: cpu (asked for)");
            Ok(Box::new(r))
        }
        RendererChoice::Gpu => {
            let r = GpuRenderer::new(lighting)?;
            tracing::info!(renderer = %r.describe(), "renderer: gpu (asked for)");
            Ok(Box::new(r))
        }
        RendererChoice::Auto => match GpuRenderer::new(lighting) {
            Ok(r) => {
                tracing::info!(renderer = %r.describe(), "renderer: gpu (auto: an adapter exists)");
                Ok(Box::new(r))
            }
            Err(e) => {
                let r = RayCaster::new(lighting);
                tracing::info!(renderer = %r.describe(), "renderer: cpu (auto: {e})");
                Ok(Box::new(r))
            }
        },
    }
}

/// Linear to sRGB, one channel, rounded to 8 bits.
pub fn linear_to_srgb8(c: f32) -> u8 {
    let c = c.clamp(0.0, 1.0);
    let s = if c <= 0.003_130_8 { 12.92 * c } else { 1.055 * c.powf(1.0 / 2.4) - 0.055 };
    (s * 255.0 + 0.5) as u8
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn on_renderers_keeps_item_order_on_any_thread_count() {
        let items: Vec<u32> = (0..10).collect();
        for n in [1, 3] {
            let mut renderers: Vec<Option<Box<dyn Renderer>>> = (0..n).map(|_| None).collect();
            let out = on_renderers(&items, renderers.iter_mut().collect(), |i, _| i * 2);
            assert_eq!(out, (0..10).map(|i| Some(i * 2)).collect::<Vec<_>>(), "{n} threads");
        }
    }

    #[test]
    fn batched_items_come_back_in_item_order_and_short_batches_leave_gaps() {
        let items: Vec<u32> = (0..10).collect();
        for n in [1, 3, 12] {
            let mut renderers: Vec<Option<Box<dyn Renderer>>> = (0..n).map(|_| None).collect();
            let out = on_renderers_batched(&items, renderers.iter_mut().collect(), |mine, _| {
                mine.iter().map(|i| i * 2).collect()
            });
            assert_eq!(out, (0..10).map(|i| Some(i * 2)).collect::<Vec<_>>(), "{n} threads");
        }
        // A thread that returns one result too few leaves its last item empty.
        let mut renderers: Vec<Option<Box<dyn Renderer>>> = (0..3).map(|_| None).collect();
        let out = on_renderers_batched(&items, renderers.iter_mut().collect(), |mine, _| {
            mine.iter().take(mine.len().saturating_sub(usize::from(mine[0] == 0))).copied().collect()
        });
        assert_eq!(out.iter().filter(|o| o.is_none()).count(), 1);
        assert_eq!(out[9], None, "thread 0 had 0, 3, 6, 9");
    }
}
