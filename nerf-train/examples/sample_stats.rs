//! Scratch diagnostic: where a trained model's inference samples go on one held-out view.
use nerf_render::{camera_rays, render_rays};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let run = std::path::Path::new(&args[1]);
    let lr = nerf_train::TrainedRun::open(run).unwrap();
    let data_path = lr.data_path(None).unwrap();
    let ds = lr.downscale(None);
    let data = nerf_colmap::load(
        &data_path,
        &nerf_colmap::LoadOptions {
            downscale: ds,
            background: [1.0; 3],
            progress: None,
            cameras_only: true,
        },
    )
    .unwrap();
    let test = data.train_test_split().test;
    let v = &data.views[test[0]];
    let m = &lr.model;
    let rays: Vec<_> = camera_rays(&m.to_model(&v.c2w), &v.intrinsics, 0.5)
        .into_iter()
        .flatten()
        .collect();
    let cfg = m.render_config();
    let field = m.field(m.coarse());
    let marcher = m.marcher().unwrap();
    let out = render_rays(&field, None, &rays, &cfg, 0).unwrap();
    let mut planned = 0usize;
    let mut planned_fg = 0usize;
    let mut evaluated = 0usize;
    let mut evaluated_fg = 0usize;
    let mut terminated = 0usize;
    let mut hist = [0usize; 8];
    for (ray, r) in rays.iter().zip(&out) {
        let (t, _) = marcher.samples(ray, cfg.near, cfg.far, None);
        planned += t.len();
        let fg = |ti: &f32| {
            let q = marcher.field_point(ray.at(*ti));
            q.iter().all(|c| c.abs() <= 1.0)
        };
        planned_fg += t.iter().filter(|x| fg(x)).count();
        let n = r.coarse.weights.len();
        evaluated += n;
        evaluated_fg += t[..n.min(t.len())].iter().filter(|x| fg(x)).count();
        if n < t.len() {
            terminated += 1;
        }
        hist[(n / 32).min(7)] += 1;
    }
    let nr = rays.len() as f64;
    println!(
        "rays {} planned/ray {:.1} (fg {:.1}) evaluated/ray {:.1} (fg {:.1}) terminated early {:.1}%",
        rays.len(),
        planned as f64 / nr,
        planned_fg as f64 / nr,
        evaluated as f64 / nr,
        evaluated_fg as f64 / nr,
        100.0 * terminated as f64 / nr
    );
    println!("histogram of evaluated samples (32 per bin): {hist:?}");
    println!(
        "occupied cells {:.1}%",
        100.0 * marcher.grid().occupied().iter().filter(|&&o| o).count() as f64
            / marcher.grid().occupied().len() as f64
    );
}
