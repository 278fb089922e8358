"""Pose errors of camera files (transforms.json) against the ground truth, after a similarity
(Umeyama) alignment of the camera centres fitted on the first file given (the unrefined poses).

Usage: python3 scripts/pose_errors.py GT.json GIVEN.json [REFINED.json ...]
(the README's pose-refinement table: GT = lego_colmap/gt_transforms_train.json, GIVEN = a run's
refined_cameras.json at pose_learning_rate=1e-30, REFINED = the refined runs').
"""
import json, sys, os
import numpy as np

def load(p):
    d = json.load(open(p))
    out = {}
    for f in d['frames']:
        name = os.path.splitext(os.path.basename(f['file_path']))[0]
        out[name] = np.array(f['transform_matrix'], dtype=float)
    return out

def umeyama(src, dst):
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / len(src)
    u, s, vt = np.linalg.svd(cov)
    d = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        d[-1] = -1
    r = u @ np.diag(d) @ vt
    var = (xs ** 2).sum() / len(src)
    c = (s * d).sum() / var
    t = mu_d - c * r @ mu_s
    return c, r, t

gt = load(sys.argv[1]); ref = load(sys.argv[2])
names = sorted(set(gt) & set(ref))
c, r, t = umeyama(np.array([ref[n][:3, 3] for n in names]), np.array([gt[n][:3, 3] for n in names]))
for path in sys.argv[2:]:
    cams = load(path)
    rot, pos = [], []
    for n in names:
        m = cams[n]
        ra = r @ m[:3, :3]
        pa = c * r @ m[:3, 3] + t
        dr = gt[n][:3, :3].T @ ra
        rot.append(np.degrees(np.arccos(np.clip((np.trace(dr) - 1) / 2, -1, 1))))
        pos.append(np.linalg.norm(pa - gt[n][:3, 3]))
    rot, pos = np.array(rot), np.array(pos)
    print(f"{path}: {len(names)} cameras, rotation error median {np.median(rot):.4f} mean {rot.mean():.4f} deg; centre error median {np.median(pos):.4f} mean {pos.mean():.4f} (GT units)")
