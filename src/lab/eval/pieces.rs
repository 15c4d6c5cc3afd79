//! The pieces a state shows, for a planning loss that the settle does not
//! scramble as much as pixels.
//!
//! A cut 1 mm off the true one already lets the pieces fall and roll
//! differently, so its outcome is 14 % of the way back to the initial state
//! in image MSE (README, "Planning a cut"). What the cut decides, and what
//! executed-plan success judges, is how big the pieces are. Each 4-connected
//! region of pixels that stand more than [`PIECE_HEIGHT_M`] above the board
//! is taken as a piece, and its apparent size is the sum over its pixels of
//! z-depth squared (each pixel's patch perpendicular to the view grows as
//! z²), so a piece that rolls nearer the camera keeps its size. The sizes,
//! as fractions of their sum and largest first, are compared by L1
//! distance.

use crate::core::camera::CameraModel;
use crate::core::scene::Kitchen;
use crate::learn::model::DepthRange;

/// Pixels higher than this above the board's top (metres) belong to a
/// piece; the board is 1 mm thick, so the table and the floor lie below.
pub const PIECE_HEIGHT_M: f32 = 0.004;

/// Regions of fewer pixels than this are edge noise, not pieces.
pub const MIN_PIECE_PIXELS: usize = 3;

/// Finds the pieces in states of one size seen by one camera.
#[derive(Clone, Debug)]
pub struct PieceCounter {
    h: usize,
    w: usize,
    /// Each pixel's ray, scaled to unit component along the optical axis,
    /// board coordinates.
    rays: Vec<[f32; 3]>,
    /// The camera centre in board coordinates, metres.
    eye_m: [f32; 3],
    depth: DepthRange,
}

impl PieceCounter {
    /// For the states `camera` sees over `kitchen` (at the camera's
    /// resolution), depth normalised by `depth`.
    pub fn new(camera: &CameraModel, kitchen: &Kitchen, depth: &DepthRange) -> Self {
        let (h, w) = (camera.height as usize, camera.width as usize);
        let rays = (0..h * w).map(|p| camera.pixel_ray((p / w) as u32, (p % w) as u32).to_array()).collect();
        let eye_m = (camera.eye - kitchen.board_origin().as_vec3()).to_array();
        Self { h, w, rays, eye_m, depth: depth.clone() }
    }

    /// Each pixel's z-depth (metres) where it sees a piece, `None` where it
    /// sees the board, the table, the floor or nothing. `state` is a flat
    /// `[4, h, w]` state (RGB, then normalised depth).
    fn piece_depths(&self, state: &[f32]) -> Vec<Option<f32>> {
        let n = self.h * self.w;
        let (near, far) = (self.depth.near_m as f32, self.depth.far_m as f32);
        state[3 * n..4 * n]
            .iter()
            .zip(&self.rays)
            .map(|(&d, ray)| {
                // A pixel at the far end of the range saw nothing.
                let z = near + d * (far - near);
                let height = self.eye_m[2] + z * ray[2];
                (d < 0.999 && height > PIECE_HEIGHT_M).then_some(z)
            })
            .collect()
    }

    /// The apparent size of each piece in `state`, as fractions of their sum,
    /// largest first (empty when no piece is in view).
    pub fn fractions(&self, state: &[f32]) -> Vec<f64> {
        let (h, w) = (self.h, self.w);
        let depths = self.piece_depths(state);
        let mut seen = vec![false; h * w];
        let mut sizes = Vec::new();
        let mut stack = Vec::new();
        for start in 0..h * w {
            if seen[start] || depths[start].is_none() {
                continue;
            }
            seen[start] = true;
            stack.push(start);
            let (mut size, mut pixels) = (0.0f64, 0usize);
            while let Some(p) = stack.pop() {
                let z = f64::from(depths[p].unwrap_or_default());
                size += z * z;
                pixels += 1;
                let (i, j) = (p / w, p % w);
                let neighbours = [
                    (i > 0).then(|| p - w),
                    (i + 1 < h).then(|| p + w),
                    (j > 0).then(|| p - 1),
                    (j + 1 < w).then(|| p + 1),
                ];
                for q in neighbours.into_iter().flatten() {
                    if !seen[q] && depths[q].is_some() {
                        seen[q] = true;
                        stack.push(q);
                    }
                }
            }
            if pixels >= MIN_PIECE_PIXELS {
                sizes.push(size);
            }
        }
        let total: f64 = sizes.iter().sum();
        sizes.sort_by(|a, b| b.total_cmp(a));
        if total > 0.0 {
            sizes.iter_mut().for_each(|s| *s /= total);
        }
        sizes
    }
}

/// L1 distance between two lists of fractions, largest first, the shorter
/// padded with zeros: 0 for the same pieces, at most 2.
pub fn fraction_distance(a: &[f64], b: &[f64]) -> f64 {
    (0..a.len().max(b.len()))
        .map(|i| (a.get(i).copied().unwrap_or(0.0) - b.get(i).copied().unwrap_or(0.0)).abs())
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    const H: usize = 32;
    const W: usize = 64;

    /// A state that sees the board everywhere, and `boxes` (row and column
    /// ranges) whose tops stand `height_m` above it.
    /// Rows `(first, end)` and columns `(first, end)` of a box.
    type Rect = ((usize, usize), (usize, usize));

    fn state(counter: &PieceCounter, boxes: &[Rect], height_m: f32) -> Vec<f32> {
        let (near, far) = (counter.depth.near_m as f32, counter.depth.far_m as f32);
        let mut s = vec![0.5f32; 4 * H * W];
        for p in 0..H * W {
            let (i, j) = (p / W, p % W);
            let top =
                boxes.iter().any(|((r0, r1), (c0, c1))| (*r0..*r1).contains(&i) && (*c0..*c1).contains(&j));
            let target = if top { height_m } else { 0.0 };
            let ray = counter.rays[p];
            // Where the ray reaches that height; rays above the horizon see nothing.
            let z = (target - counter.eye_m[2]) / ray[2];
            s[3 * H * W + p] = if z > 0.0 { ((z - near) / (far - near)).clamp(0.0, 1.0) } else { 1.0 };
        }
        s
    }

    fn counter() -> PieceCounter {
        let kitchen = Kitchen::default();
        let camera = CameraModel::from_spec(&crate::core::scene::CameraSpec::default(), &kitchen)
            .with_resolution(H as u32, W as u32);
        PieceCounter::new(&camera, &kitchen, &DepthRange::new())
    }

    #[test]
    fn two_boxes_are_two_pieces_sized_by_their_pixels() {
        let c = counter();
        // 4 x 5 and 4 x 15 pixels side by side in one band of rows: the same
        // depth per column, so the sizes go as the pixel counts, 1:3.
        let s = state(&c, &[((20, 24), (10, 15)), ((20, 24), (30, 45))], 0.02);
        let f = c.fractions(&s);
        assert_eq!(f.len(), 2, "{f:?}");
        assert!((f.iter().sum::<f64>() - 1.0).abs() < 1e-9);
        assert!(f[0] >= f[1]);
        assert!((f[0] - 0.75).abs() < 0.02, "{f:?}");
    }

    #[test]
    fn the_board_alone_has_no_pieces_and_specks_are_not_pieces() {
        let c = counter();
        assert!(c.fractions(&state(&c, &[], 0.02)).is_empty());
        // Two pixels stand up: below MIN_PIECE_PIXELS.
        assert!(c.fractions(&state(&c, &[((20, 21), (10, 12))], 0.02)).is_empty());
        // A piece lower than PIECE_HEIGHT_M is the board.
        assert!(c.fractions(&state(&c, &[((20, 24), (10, 15))], 0.002)).is_empty());
    }

    #[test]
    fn touching_boxes_are_one_piece_and_a_gap_splits_them() {
        let c = counter();
        let one = c.fractions(&state(&c, &[((20, 24), (10, 20)), ((20, 24), (20, 30))], 0.02));
        assert_eq!(one, vec![1.0]);
        let two = c.fractions(&state(&c, &[((20, 24), (10, 20)), ((20, 24), (21, 30))], 0.02));
        assert_eq!(two.len(), 2, "{two:?}");
        assert!((fraction_distance(&one, &two) - 2.0 * two[1]).abs() < 1e-9);
    }

    #[test]
    fn the_sim_loss_names_parse_and_bad_weights_are_refused() {
        use crate::plan::solve::SimLossKind;
        assert_eq!("pieces:0.01".parse::<SimLossKind>(), Ok(SimLossKind::Pieces(0.01)));
        assert_eq!("blur:3".parse::<SimLossKind>(), Ok(SimLossKind::Blur(3.0)));
        assert_eq!("mse".parse::<SimLossKind>(), Ok(SimLossKind::Mse));
        for bad in ["pieces", "pieces:", "pieces:0", "pieces:2", "pieces:x", "blur:0", "blur:17", "piece:1"] {
            let e = bad.parse::<SimLossKind>().unwrap_err();
            assert!(e.contains(&format!("{bad:?}")) && e.contains("pieces:<weight"), "{bad}: {e}");
        }
    }

    #[test]
    fn fraction_distance_pads_and_is_symmetric() {
        assert_eq!(fraction_distance(&[0.5, 0.5], &[0.5, 0.5]), 0.0);
        assert_eq!(fraction_distance(&[1.0], &[0.5, 0.5]), 1.0);
        assert_eq!(fraction_distance(&[0.5, 0.5], &[1.0]), 1.0);
        assert_eq!(fraction_distance(&[], &[]), 0.0);
        assert_eq!(fraction_distance(&[1.0], &[]), 1.0);
    }
}
