//! How good exported geometry is: distances between point sets (Chamfer, against a known
//! surface) and the agreement of a point cloud with a view it was not made from.

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nerf_pose::nalgebra::Point3;
use nerf_pose::{CameraToWorld, Intrinsics};
use rayon::prelude::*;

use crate::Mesh;

/// For every point of `from`, the distance to the nearest point of `to` (infinity when `to` is
/// empty).
pub fn nearest_distances(from: &[[f32; 3]], to: &[[f32; 3]]) -> Vec<f32> {
    if to.is_empty() {
        return vec![f32::INFINITY; from.len()];
    }
    let tree: ImmutableKdTree<f32, 3> = ImmutableKdTree::new_from_slice(to);
    from.par_iter()
        .map(|q| tree.nearest_one::<SquaredEuclidean>(q).distance.sqrt())
        .collect()
}

/// The mean, 95th percentile and largest of a set of distances.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Summary {
    /// Mean.
    pub mean: f64,
    /// 95th percentile (nearest rank).
    pub p95: f64,
    /// Largest.
    pub max: f64,
}

impl Summary {
    /// The summary of `values` (NaN everywhere when there are none).
    pub fn of(values: &[f32]) -> Self {
        if values.is_empty() {
            return Self {
                mean: f64::NAN,
                p95: f64::NAN,
                max: f64::NAN,
            };
        }
        let mut sorted: Vec<f32> = values.to_vec();
        sorted.sort_unstable_by(f32::total_cmp);
        let rank = ((0.95 * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
        Self {
            mean: values.iter().map(|&v| f64::from(v)).sum::<f64>() / values.len() as f64,
            p95: f64::from(sorted[rank - 1]),
            max: f64::from(sorted[sorted.len() - 1]),
        }
    }

    /// Every figure divided by `unit` (e.g. the scene box's diagonal).
    pub fn relative_to(&self, unit: f64) -> Self {
        Self {
            mean: self.mean / unit,
            p95: self.p95 / unit,
            max: self.max / unit,
        }
    }
}

/// Distances between a reconstruction and the truth, both ways.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Chamfer {
    /// From each reconstructed point to the true surface (accuracy: floaters and bulges).
    pub to_truth: Summary,
    /// From each true surface point to the reconstruction (completeness: holes).
    pub from_truth: Summary,
}

impl Chamfer {
    /// The distances between `reconstruction` and a known true surface: `to_truth(p)` is the
    /// exact distance from a point to it, `truth` points sampled on it (the part the cameras
    /// see).
    pub fn measure(
        reconstruction: &[[f32; 3]],
        truth: &[[f32; 3]],
        to_truth: impl Fn(&[f32; 3]) -> f64 + Sync,
    ) -> Self {
        let to: Vec<f32> = reconstruction
            .par_iter()
            .map(|p| to_truth(p) as f32)
            .collect();
        Self {
            to_truth: Summary::of(&to),
            from_truth: Summary::of(&nearest_distances(truth, reconstruction)),
        }
    }

    /// The symmetric Chamfer distance: the mean of the two means.
    pub fn mean(&self) -> f64 {
        0.5 * (self.to_truth.mean + self.from_truth.mean)
    }
}

/// How a point cloud agrees with one view it was not made from: each point that projects
/// onto a pixel where the view sees a surface (rendered opacity at least a half) is
/// *consistent* when its depth is within the tolerance of the view's depth, *in front* when
/// nearer (it floats in space the view sees through: a floater or a bad depth), and *behind*
/// when farther (hidden there, not counted against it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Agreement {
    /// Points compared (projecting onto a surface pixel of the view).
    pub points: usize,
    /// Fraction of those within the tolerance.
    pub consistent: f64,
    /// Fraction nearer than the view's surface by more than the tolerance.
    pub in_front: f64,
    /// Median `|point depth - view depth| / view depth` over the points not behind.
    pub depth_error: f64,
    /// PSNR of the consistent points' colours against the view's image, dB.
    pub psnr: f64,
    /// Fraction of the view's surface pixels that some consistent point lands in.
    pub coverage: f64,
}

impl Agreement {
    /// The mean of each measure over `rows` (the number of points summed); `None` for none.
    pub fn mean(rows: &[Agreement]) -> Option<Agreement> {
        if rows.is_empty() {
            return None;
        }
        let mean = |f: fn(&Agreement) -> f64| rows.iter().map(f).sum::<f64>() / rows.len() as f64;
        Some(Agreement {
            points: rows.iter().map(|a| a.points).sum(),
            consistent: mean(|a| a.consistent),
            in_front: mean(|a| a.in_front),
            depth_error: mean(|a| a.depth_error),
            psnr: mean(|a| a.psnr),
            coverage: mean(|a| a.coverage),
        })
    }
}

/// Projects `cloud` (world units) into the view `c2w`, `k` (pinhole, distortion ignored) and
/// compares it with what the view shows there: `rendered` (its depth and opacity) and `image`
/// (`H x W x 3` in `[0, 1]`, its photograph); depths agree within `tolerance` (relative).
pub fn reprojection_agreement(
    cloud: &Mesh,
    c2w: &CameraToWorld,
    k: &Intrinsics,
    rendered: &nerf_model::Rendered,
    image: &ndarray::Array3<f32>,
    tolerance: f64,
) -> Agreement {
    let (h, w) = rendered.depth.dim();
    let w2c = c2w.inverse();
    let (mut points, mut consistent, mut in_front, mut sq) = (0usize, 0usize, 0usize, 0.0f64);
    let mut errors = Vec::new();
    let mut hit = vec![false; w * h];
    for (p, c) in cloud.positions.iter().zip(&cloud.colours) {
        let q = w2c.world_to_camera(&Point3::new(
            f64::from(p[0]),
            f64::from(p[1]),
            f64::from(p[2]),
        ));
        // OpenGL camera: forward is -z.
        let t = -q.z;
        if t <= 0.0 {
            continue;
        }
        let (x, y) = (k.fx * q.x / t + k.cx, -k.fy * q.y / t + k.cy);
        if !(x >= 0.0 && y >= 0.0 && x < w as f64 && y < h as f64) {
            continue;
        }
        let (x, y) = (x as usize, y as usize);
        let d = f64::from(rendered.depth[[y, x]]);
        if rendered.opacity[[y, x]] < 0.5 || d <= 0.0 {
            continue;
        }
        points += 1;
        let e = (t - d) / d;
        if e > tolerance {
            continue;
        }
        errors.push(e.abs() as f32);
        if e < -tolerance {
            in_front += 1;
            continue;
        }
        consistent += 1;
        hit[y * w + x] = true;
        for ch in 0..3 {
            let diff = f64::from(c[ch]) / 255.0 - f64::from(image[[y, x, ch]]);
            sq += diff * diff;
        }
    }
    let surface = rendered
        .opacity
        .iter()
        .zip(rendered.depth.iter())
        .filter(|&(&a, &d)| a >= 0.5 && d > 0.0)
        .count();
    errors.sort_unstable_by(f32::total_cmp);
    let fraction = |n: usize| n as f64 / points.max(1) as f64;
    Agreement {
        points,
        consistent: fraction(consistent),
        in_front: fraction(in_front),
        depth_error: errors
            .get(errors.len() / 2)
            .map_or(f64::NAN, |&e| f64::from(e)),
        psnr: if consistent == 0 {
            f64::NAN
        } else {
            -10.0 * (sq / (3 * consistent) as f64).log10()
        },
        coverage: hit.iter().filter(|&&b| b).count() as f64 / surface.max(1) as f64,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_distances_match_brute_force() {
        let grid: Vec<[f32; 3]> = (0..1000)
            .map(|i| [(i % 10) as f32, ((i / 10) % 10) as f32, (i / 100) as f32])
            .collect();
        let queries = [
            [0.5, 0.0, 0.0],
            [-3.0, 4.0, 0.0],
            [4.2, 4.2, 4.2],
            [20.0, 0.0, 0.0],
        ];
        let d = nearest_distances(&queries, &grid);
        for (q, got) in queries.iter().zip(&d) {
            let brute = grid
                .iter()
                .map(|p| (0..3).map(|a| (p[a] - q[a]).powi(2)).sum::<f32>().sqrt())
                .fold(f32::INFINITY, f32::min);
            assert!((got - brute).abs() < 1e-5, "{q:?}: {got} vs {brute}");
        }
        assert!(nearest_distances(&queries, &[])[0].is_infinite());
    }

    #[test]
    fn summary_is_mean_rank_95_and_max() {
        let v: Vec<f32> = (1..=100).map(|i| i as f32).collect();
        let s = Summary::of(&v);
        assert!((s.mean - 50.5).abs() < 1e-9);
        assert_eq!((s.p95, s.max), (95.0, 100.0));
        assert!(Summary::of(&[]).mean.is_nan());
    }
}
