"""Writes the E57 test files with pye57 (libE57Format), an implementation independent of
grindvis and of the Rust `e57` crate, next to a PLY of the same points in millimetres.

    python -m venv v && v/bin/pip install pye57==0.4.19 numpy && v/bin/python make_e57.py

The capture: a 64 x 48 pinhole grid looking at a plane 0.4 m away with a 10 mm step on it,
some pixels invalid (no return), an intensity per pixel, and the scan's pose in the file.
E57 coordinates are metres.
"""
import numpy as np
import pye57

W, H = 64, 48
rng = np.random.default_rng(7)
cols, rows = np.meshgrid(np.arange(W), np.arange(H))
# Rays of a pinhole camera 2.5 mrad apart: 1 mm at 0.4 m.
u = (cols - W / 2 + 0.5) * 0.0025
v = (rows - H / 2 + 0.5) * 0.0025
depth = 0.400 + 0.05 * u - 0.02 * v
depth = np.where(u > 0.02, depth - 0.010, depth)  # a 10 mm step towards the camera
x, y, z = u * depth, v * depth, depth
valid = rng.random((H, W)) > 0.05
valid[10:14, 20:26] = False  # a specular patch with no returns
intensity = np.clip(0.2 + 0.6 * rng.random((H, W)), 0, 1)

flat = lambda a: a.reshape(-1)
data = {
    "cartesianX": flat(np.where(valid, x, 0.0)),
    "cartesianY": flat(np.where(valid, y, 0.0)),
    "cartesianZ": flat(np.where(valid, z, 0.0)),
    "cartesianInvalidState": flat(np.where(valid, 0, 2)).astype(np.int8),
    "intensity": flat(intensity),
    "rowIndex": flat(rows).astype(np.int32),
    "columnIndex": flat(cols).astype(np.int32),
}
e = pye57.E57("organized.e57", mode="w")
e.write_scan_raw(data, name="capture", rotation=np.array([0.9238795, 0.0, 0.3826834, 0.0]),
                 translation=np.array([0.1, -0.2, 0.3]))
e.close()

with open("organized.ply", "w") as f:
    keep = flat(valid)
    pts = np.stack([flat(x), flat(y), flat(z)], axis=1)[keep] * 1000.0
    f.write("ply\nformat ascii 1.0\nelement vertex %d\nproperty float x\nproperty float y\n"
            "property float z\nend_header\n" % len(pts))
    for p in pts:
        f.write("%.4f %.4f %.4f\n" % tuple(p))

# Two scans in one file: the first 1500 valid points and the rest, named.
keep = np.flatnonzero(flat(valid))
e = pye57.E57("two_scans.e57", mode="w")
for name, idx in [("front", keep[:1500]), ("back", keep[1500:])]:
    e.write_scan_raw({k: data[k][idx] for k in ("cartesianX", "cartesianY", "cartesianZ")}, name=name)
e.close()
