//! Frames as pictures: PNG encoding of colour and 16-bit depth, the
//! colourised preview, contact sheets, the Turbo colour map, and reading a
//! capture back. Used by captures, data-set previews, evaluation figures
//! and the planner's figures alike.

use super::Frame;
use crate::core::exit::ExitKind;
use image::{ImageBuffer, ImageEncoder, Luma, Rgb, RgbImage};
use std::path::PathBuf;

/// Why a frame could not be encoded.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PictureError {
    /// The frame's buffers do not hold `height` x `width` pixels.
    #[error("frame size mismatch")]
    FrameSize,
    /// The PNG encoder failed.
    #[error(transparent)]
    Png(#[from] image::ImageError),
}

impl PictureError {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            Self::FrameSize | Self::Png(_) => ExitKind::Failed,
        }
    }
}

/// The frame's colour as an RGB PNG.
pub fn rgb_png(frame: &Frame) -> Result<Vec<u8>, PictureError> {
    let img: RgbImage =
        ImageBuffer::from_raw(frame.width, frame.height, frame.rgb.clone()).ok_or(PictureError::FrameSize)?;
    encode_png(&img)
}

/// The frame's depth as a 16-bit grayscale PNG in millimetres (0: no return;
/// 65535: 65.535 m or farther).
pub fn depth_png(frame: &Frame) -> Result<Vec<u8>, PictureError> {
    let mm: Vec<u16> = frame.depth.iter().map(|d| (d * 1000.0).round().clamp(0.0, 65535.0) as u16).collect();
    let img: ImageBuffer<Luma<u16>, Vec<u16>> =
        ImageBuffer::from_raw(frame.width, frame.height, mm).ok_or(PictureError::FrameSize)?;
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out).write_image(
        bytemuck::cast_slice(img.as_raw()),
        frame.width,
        frame.height,
        image::ExtendedColorType::L16,
    )?;
    Ok(out)
}

/// Encodes an RGB image as PNG.
pub fn encode_png(img: &RgbImage) -> Result<Vec<u8>, PictureError> {
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out).write_image(
        img.as_raw(),
        img.width(),
        img.height(),
        image::ExtendedColorType::Rgb8,
    )?;
    Ok(out)
}

/// RGB beside colourised depth: the colours span [`PREVIEW_DEPTH_SPAN`]
/// from the nearest surface (near: red, far: blue; farther: the far colour;
/// no return: black), so the board and what lies on it use the whole map.
pub fn preview(frame: &Frame) -> RgbImage {
    let (w, h) = (frame.width, frame.height);
    let lo = frame.depth.iter().copied().filter(|d| *d > 0.0).fold(f32::INFINITY, f32::min);
    let span = PREVIEW_DEPTH_SPAN;
    let mut img = RgbImage::new(2 * w, h);
    for i in 0..h {
        for j in 0..w {
            let k = (i * w + j) as usize;
            img.put_pixel(j, i, Rgb([frame.rgb[3 * k], frame.rgb[3 * k + 1], frame.rgb[3 * k + 2]]));
            let d = frame.depth[k];
            let c = if d > 0.0 { turbo(1.0 - (d - lo) / span) } else { [0, 0, 0] };
            img.put_pixel(w + j, i, Rgb(c));
        }
    }
    img
}

/// Depth range of the preview's colour map, metres.
pub const PREVIEW_DEPTH_SPAN: f32 = 0.5;

/// Every preview of a run in one image, in capture order, four to a row.
pub fn contact_sheet(frames: &[&Frame]) -> Option<RgbImage> {
    let first = frames.first()?;
    let (cw, ch) = (2 * first.width, first.height);
    let cols = frames.len().min(4) as u32;
    let rows = (frames.len() as u32).div_ceil(cols);
    let pad = 4;
    let mut sheet =
        RgbImage::from_pixel(cols * (cw + pad) + pad, rows * (ch + pad) + pad, Rgb([255, 255, 255]));
    for (n, f) in frames.iter().enumerate() {
        let p = preview(f);
        let (x0, y0) = (pad + (n as u32 % cols) * (cw + pad), pad + (n as u32 / cols) * (ch + pad));
        image::imageops::overlay(&mut sheet, &p, x0 as i64, y0 as i64);
    }
    Some(sheet)
}

/// Google's Turbo colour map (polynomial approximation), `t` in [0, 1].
pub fn turbo(t: f32) -> [u8; 3] {
    let t = t.clamp(0.0, 1.0);
    let r = 0.135_721_38
        + t * (4.615_392_6 + t * (-42.660_324 + t * (132.131_08 + t * (-152.942_4 + t * 59.286_38))));
    let g = 0.091_402_61
        + t * (2.194_188_4 + t * (4.842_966_6 + t * (-14.185_033 + t * (4.277_298_6 + t * 2.829_566))));
    let b = 0.106_673_3
        + t * (12.641_946 + t * (-60.582_05 + t * (110.362_77 + t * (-89.903_11 + t * 27.348_25))));
    [r, g, b].map(|v| (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8)
}

/// A capture that could not be read back.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ReadCaptureError {
    /// A file is missing or is not an image of the expected kind.
    #[error("{path}: {message}")]
    File {
        /// The file.
        path: PathBuf,
        /// What is wrong and how to fix it.
        message: String,
    },
    /// A file does not open as an image.
    #[error("{path}: {cause} (a capture is <name>.png with <name>_depth.png beside it)")]
    Image {
        /// The file.
        path: PathBuf,
        /// Why.
        cause: image::ImageError,
    },
}

impl ReadCaptureError {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            Self::File { .. } | Self::Image { .. } => ExitKind::BadInput,
        }
    }
}

/// Reads a capture back as a [`Frame`]: `<stem>.png` (RGB) and
/// `<stem>_depth.png` (16-bit millimetres, 0 = no return), as a capture
/// writes them. `path` is the stem or either file.
pub fn read_capture(path: &std::path::Path) -> Result<Frame, ReadCaptureError> {
    let text = path.to_string_lossy();
    let stem =
        text.strip_suffix("_depth.png").or_else(|| text.strip_suffix(".png")).unwrap_or(&text).to_string();
    let (rgb_path, depth_path) =
        (PathBuf::from(format!("{stem}.png")), PathBuf::from(format!("{stem}_depth.png")));
    let open =
        |p: &PathBuf| image::open(p).map_err(|cause| ReadCaptureError::Image { path: p.clone(), cause });
    let rgb = open(&rgb_path)?;
    let depth = open(&depth_path)?;
    let image::DynamicImage::ImageLuma16(depth) = depth else {
        return Err(ReadCaptureError::File {
            path: depth_path,
            message: "not a 16-bit grayscale PNG of millimetres, as a capture writes it".into(),
        });
    };
    let rgb = rgb.to_rgb8();
    if rgb.dimensions() != depth.dimensions() {
        return Err(ReadCaptureError::File {
            path: depth_path,
            message: format!(
                "{:?} pixels, but {} has {:?}",
                depth.dimensions(),
                rgb_path.display(),
                rgb.dimensions()
            ),
        });
    }
    let (width, height) = rgb.dimensions();
    Ok(Frame {
        height,
        width,
        rgb: rgb.into_raw(),
        depth: depth.into_raw().into_iter().map(|mm| f32::from(mm) / 1000.0).collect(),
    })
}
