//! Pictures made from a render for people to look at: depth as colour, and a render beside
//! its ground truth and their error.

use ndarray::{Array2, Array3, s};

/// Depth as a turbo colour map, `H x W x 3` in `[0, 1]`: `near` red, `far` dark blue, clamped
/// between; a pixel whose depth is not positive (nothing hit) is white.
pub fn depth_colours(depth: &Array2<f32>, near: f32, far: f32) -> Array3<f32> {
    let span = (far - near).max(f32::MIN_POSITIVE);
    Array3::from_shape_fn((depth.nrows(), depth.ncols(), 3), |(y, x, c)| {
        let d = depth[[y, x]];
        if d.is_nan() || d <= 0.0 {
            return 1.0;
        }
        let t = 1.0 - f64::from(((d - near) / span).clamp(0.0, 1.0));
        let rgb = colorous::TURBO.eval_continuous(t);
        f32::from([rgb.r, rgb.g, rgb.b][c]) / 255.0
    })
}

/// `render | truth | 4 x |render - truth|` side by side (the error clamped to 1); `None`
/// when the two differ in shape.
pub fn side_by_side(render: &Array3<f32>, truth: &Array3<f32>) -> Option<Array3<f32>> {
    if render.dim() != truth.dim() {
        return None;
    }
    let (h, w, c) = render.dim();
    let mut out = Array3::<f32>::zeros((h, 3 * w, c));
    out.slice_mut(s![.., ..w, ..]).assign(render);
    out.slice_mut(s![.., w..2 * w, ..]).assign(truth);
    let err = (render - truth).mapv(|v| (4.0 * v.abs()).min(1.0));
    out.slice_mut(s![.., 2 * w.., ..]).assign(&err);
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_maps_near_to_red_far_to_blue_and_misses_to_white() {
        let depth = Array2::from_shape_vec((1, 4), vec![2.0, 6.0, 0.0, f32::NAN]).unwrap();
        let c = depth_colours(&depth, 2.0, 6.0);
        let px = |x: usize| [c[[0, x, 0]], c[[0, x, 1]], c[[0, x, 2]]];
        assert!(px(0)[0] > px(0)[2], "near is red: {:?}", px(0));
        assert!(px(1)[0] < 0.5 * px(0)[0], "far is dark: {:?}", px(1));
        assert_eq!(px(2), [1.0; 3]);
        assert_eq!(px(3), [1.0; 3]);
        // A degenerate range does not divide by zero.
        assert!(
            depth_colours(&depth, 3.0, 3.0)
                .iter()
                .all(|v| v.is_finite())
        );
    }

    #[test]
    fn side_by_side_holds_both_images_and_the_scaled_error() {
        let a = Array3::from_elem((2, 3, 3), 0.5_f32);
        let b = Array3::from_elem((2, 3, 3), 0.4_f32);
        assert!(side_by_side(&a, &Array3::zeros((2, 2, 3))).is_none());
        let out = side_by_side(&a, &b).unwrap();
        assert_eq!(out.dim(), (2, 9, 3));
        assert_eq!(out[[1, 2, 0]], 0.5);
        assert_eq!(out[[1, 3, 0]], 0.4);
        assert!((out[[1, 8, 2]] - 0.4).abs() < 1e-6);
    }
}
