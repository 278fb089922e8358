//! Meshes and point clouds of a `fast` run on the procedural scene, measured against its
//! analytic surface, and the files read back.
#![allow(clippy::unwrap_used, clippy::print_stderr)]

use nerf_export::{
    Chamfer, Mesh, MeshOptions, PointOptions, extract_mesh, point_cloud, reprojection_agreement,
    write_obj, write_ply,
};
use nerf_pose::nalgebra::Point3;
use nerf_scene::SceneConfig;
use nerf_train::{Preset, Trainer};

fn scene() -> SceneConfig {
    SceneConfig {
        width: 48,
        height: 48,
        train_views: 40,
        test_views: 4,
        supersample: 2,
        ..SceneConfig::default()
    }
}

fn trained(steps: u64) -> Trainer {
    let scene = scene();
    // Half the preset's rays per step and 300 steps (4096 and 400 until CI ran over its
    // time): at 48x48 the points come within 1.8% of the diagonal of the surface, the mesh
    // within 2.2% (mean), in under half the time.
    let config = Preset::Fast.config().set("rays_per_step=2048").unwrap();
    let mut trainer = Trainer::new(config, nerf_scene::dataset(&scene), "procedural").unwrap();
    for _ in 0..steps {
        trainer.step().unwrap();
    }
    trainer
}

fn chamfer(mesh: &Mesh, scene: &SceneConfig) -> (Chamfer, f64) {
    let truth: Vec<[f32; 3]> = scene
        .visible_surface(2)
        .iter()
        .map(|p| [p.x as f32, p.y as f32, p.z as f32])
        .collect();
    let c = Chamfer::measure(&mesh.positions, &truth, |p| {
        scene.surface_distance(&Point3::new(
            f64::from(p[0]),
            f64::from(p[1]),
            f64::from(p[2]),
        ))
    });
    // The objects' box: radius 1 around the origin.
    let diagonal = 2.0 * 3f64.sqrt() * nerf_scene::SCENE_RADIUS * scene.scale;
    (c, diagonal)
}

#[test]
fn a_short_fast_run_meshes_close_to_the_true_surface_and_its_points_agree() {
    let trainer = trained(300);
    let model = trainer.model();
    let data = trainer.data();
    let views: Vec<_> = trainer.split().train[..8]
        .iter()
        .map(|&i| (data.views[i].c2w, data.views[i].intrinsics))
        .collect();
    let options = MeshOptions {
        resolution: 128,
        views: views.clone(),
        ..MeshOptions::default()
    };
    let (mesh, report) = extract_mesh(model, &options, &|_, _| {}).unwrap();
    let (c, diagonal) = chamfer(&mesh, &scene());
    let (to, from) = (
        c.to_truth.relative_to(diagonal),
        c.from_truth.relative_to(diagonal),
    );
    eprintln!(
        "{} vertices, {} triangles, threshold {:.1}, {} pieces kept, {} removed; mesh->truth mean {:.4} p95 {:.4}, truth->mesh mean {:.4} p95 {:.4} (of the diagonal)",
        mesh.positions.len(),
        mesh.triangles.len(),
        report.threshold,
        report.components,
        report.removed_components,
        to.mean,
        to.p95,
        from.mean,
        from.p95
    );
    assert!(mesh.triangles.len() > 1000);
    // A short run at 48x48 (a pixel is 2% of the diagonal there): within 3% above the
    // surface, 1.5% of holes (the README's figures are of longer runs). An untrained field
    // or a wrong frame is far from both.
    assert!(to.mean < 0.03 && from.mean < 0.015, "{to:?} {from:?}");
    // Grey where the field is: vertex colours come from the field, not a constant.
    let distinct: std::collections::BTreeSet<[u8; 3]> = mesh.colours.iter().copied().collect();
    assert!(distinct.len() > 50, "{}", distinct.len());

    // Points from the training views, scored on a held-out view.
    let options = PointOptions {
        max_points: 20_000,
        ..PointOptions::default()
    };
    let cloud = point_cloud(model, &views, 1, &options, &|_, _| {}).unwrap();
    assert!(cloud.positions.len() > 2_000 && cloud.positions.len() <= 20_000);
    let (points_to_truth, _) = chamfer(&cloud, &scene());
    eprintln!(
        "{} points, to the truth {:.4} of the diagonal on average",
        cloud.positions.len(),
        points_to_truth.to_truth.mean / diagonal
    );
    assert!(
        points_to_truth.to_truth.mean / diagonal < 0.02,
        "{points_to_truth:?}"
    );
    let held = trainer.split().test[0];
    let v = &data.views[held];
    let r = model.render_view(&v.c2w, &v.intrinsics, 1).unwrap();
    let a = reprojection_agreement(&cloud, &v.c2w, &v.intrinsics, &r, &data.images[held], 0.01);
    eprintln!("held-out view {held}: {a:?}");
    // Most points are hidden in a view from elsewhere; of those it sees, few float in front.
    // Colours agree loosely at 48x48: a pixel of misregistration crosses a stripe.
    assert!(
        a.depth_error < 0.02 && a.in_front < 0.25 && a.consistent > 0.05 && a.psnr > 12.0,
        "{a:?}"
    );
}

#[test]
fn written_files_are_consistent() {
    let mesh = Mesh {
        positions: vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        normals: vec![[0.0, 0.0, 1.0]; 4],
        colours: vec![[255, 0, 0], [0, 255, 0], [0, 0, 255], [10, 20, 30]],
        triangles: vec![[0, 1, 2], [0, 3, 1]],
    };
    let dir = tempfile::tempdir().unwrap();
    for ascii in [false, true] {
        let path = dir.path().join(format!("m{ascii}.ply"));
        write_ply(&path, &mesh, ascii).unwrap();
        // Our own reader gets the mesh back (positions exactly: f32 in, f32 out).
        let back = nerf_export::read_ply(&path).unwrap();
        assert_eq!(back, mesh);
        let bytes = std::fs::read(&path).unwrap();
        let header_end = bytes
            .windows(11)
            .position(|w| w == b"end_header\n")
            .unwrap()
            + 11;
        let header = std::str::from_utf8(&bytes[..header_end]).unwrap();
        assert!(
            header.contains("element vertex 4") && header.contains("element face 2"),
            "{header}"
        );
        if !ascii {
            assert!(header.contains("format binary_little_endian 1.0"));
            // 4 vertices of 6 floats and 3 bytes, 2 faces of a count byte and 3 uints.
            assert_eq!(bytes.len() - header_end, 4 * (24 + 3) + 2 * (1 + 12));
            // The second vertex's x, read independently of the writer: 1.0.
            let x = f32::from_le_bytes(bytes[header_end + 27..header_end + 31].try_into().unwrap());
            assert_eq!(x, 1.0);
        }
    }
    let obj = dir.path().join("m.obj");
    write_obj(&obj, &mesh).unwrap();
    let text = std::fs::read_to_string(&obj).unwrap();
    assert_eq!(text.lines().filter(|l| l.starts_with("v ")).count(), 4);
    assert!(text.contains("f 1//1 4//4 2//2"), "{text}");
    // A face naming a missing vertex is refused and nothing is written.
    let mut bad = mesh.clone();
    bad.triangles.push([0, 1, 9]);
    let path = dir.path().join("bad.ply");
    let e = write_ply(&path, &bad, false).unwrap_err().to_string();
    assert!(
        e.contains("bad.ply") && e.contains("vertex that does not exist"),
        "{e}"
    );
    assert!(!path.exists());
}
