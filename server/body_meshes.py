"""Triangle meshes of the forearm, the hand and the exoskeleton's parts for the 3D view
(server.viewer), made from the model's geometry: no mesh files.

Every mesh is ``(vertices (n, 3) float64 m, faces (m, 3) int32)``, closed, its faces wound
counter-clockwise seen from outside (outward normals). Frames are those of the TAWE tree
(tawe_engine.kinematics.tawe_chain) at rest, the world being the forearm IMU A1: the forearm
runs along −y from the wrist centre W1, the hand along the line from W1 to the hand's centre of
mass (``hand_com``), which also sets the hand's size; the palm's width lies across that line in
the hand frame's x-y plane.

- :func:`tube`: an elliptic tube along +y, its half-axes (x, z) interpolated from one end to the
  other, capped — forearm, palm, fingers.
- :func:`box`: a box centred on the origin — servos, cuffs.
- :func:`forearm`, :func:`hand`: the body from the tree's rest poses.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["Mesh", "box", "forearm", "hand", "merge", "placed", "tube"]

Mesh = tuple[NDArray[np.float64], NDArray[np.int32]]
FOREARM_LENGTH_M = 0.24
# the forearm's half-width (x) and half-thickness (z) at the wrist and at the elbow end (m)
FOREARM_WRIST_M = (0.030, 0.019)
FOREARM_ELBOW_M = (0.040, 0.032)


def tube(length: float, r0: tuple[float, float], r1: tuple[float, float], segments: int = 24) -> Mesh:
    """An elliptic tube from y = 0 (half-axes ``r0`` = (x, z)) to y = ``length`` (``r1``), both
    ends capped: 2·segments + 2 vertices, 4·segments faces."""
    a = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    ring = np.column_stack([np.cos(a), np.sin(a)])  # (segments, 2): x, z on the unit circle
    v0 = np.column_stack([r0[0] * ring[:, 0], np.zeros(segments), r0[1] * ring[:, 1]])
    v1 = np.column_stack([r1[0] * ring[:, 0], np.full(segments, length), r1[1] * ring[:, 1]])
    verts = np.vstack([v0, v1, [[0.0, 0.0, 0.0]], [[0.0, length, 0.0]]])
    k = np.arange(segments)
    nxt = (k + 1) % segments
    c0, c1 = 2 * segments, 2 * segments + 1
    # wound so that every normal points outwards (the side's radially, the caps' along ∓y)
    side = np.vstack([np.column_stack([k, segments + k, nxt]), np.column_stack([nxt, segments + k, segments + nxt])])
    cap0 = np.column_stack([np.full(segments, c0), k, nxt])  # faces −y
    cap1 = np.column_stack([np.full(segments, c1), segments + nxt, segments + k])  # faces +y
    return verts, np.vstack([side, cap0, cap1]).astype(np.int32)


def box(dx: float, dy: float, dz: float) -> Mesh:
    """A box of these edge lengths (m), centred on the origin: 8 vertices, 12 faces."""
    s = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
    verts = s * np.array([dx, dy, dz])
    # index = 4·(x>0) + 2·(y>0) + (z>0); two triangles per side, outward
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    faces = [f for a, b, c, d in quads for f in ((a, b, c), (a, c, d))]
    return verts.astype(np.float64), np.array(faces, dtype=np.int32)


def placed(mesh: Mesh, R: NDArray[np.float64], t: NDArray[np.float64] | tuple[float, float, float]) -> Mesh:
    """The mesh rotated by R (3, 3) and then moved by t (3,)."""
    v, f = mesh
    return v @ np.asarray(R, dtype=float).T + np.asarray(t, dtype=float), f


def merge(*meshes: Mesh) -> Mesh:
    """One mesh of several (their faces re-indexed)."""
    vs, fs, n = [], [], 0
    for v, f in meshes:
        vs.append(v)
        fs.append(f + n)
        n += v.shape[0]
    return np.vstack(vs), np.vstack(fs).astype(np.int32)


def _frame(y_axis: NDArray[np.float64], x_hint: NDArray[np.float64]) -> NDArray[np.float64]:
    """A rotation whose y column is ``y_axis`` and whose x column is ``x_hint`` made orthogonal
    to it (right-handed)."""
    y = y_axis / np.linalg.norm(y_axis)
    x = x_hint - (x_hint @ y) * y
    x /= np.linalg.norm(x)
    return np.column_stack([x, y, np.cross(x, y)])


def forearm(wrist: NDArray[np.float64]) -> Mesh:
    """The forearm in the world (A1) frame: a tapered elliptic tube from the wrist centre W1
    (``wrist`` (3,), m) back along −y for FOREARM_LENGTH_M, wider at the elbow."""
    R = np.diag([-1.0, -1.0, 1.0])  # +y of the tube along −y of the world; x flipped to stay right-handed
    return placed(tube(FOREARM_LENGTH_M, FOREARM_WRIST_M, FOREARM_ELBOW_M), R, wrist)


def hand(com_local: NDArray[np.float64]) -> Mesh:
    """The hand in the hand frame (origin at the wrist centre): palm, four fingers and the thumb,
    along the line to the hand's centre of mass ``com_local`` (3,) (m, in that frame), scaled by
    its distance d: palm 1.2·d long, 0.95·d wide, 0.32·d thick; fingers 0.9·d."""
    d = float(np.linalg.norm(com_local))
    R = _frame(np.asarray(com_local, dtype=float), np.array([1.0, 0.0, 0.0]))
    palm_len, half_w, half_t = 1.2 * d, 0.475 * d, 0.16 * d
    parts = [tube(palm_len, (0.8 * half_w, 0.85 * half_t), (half_w, half_t))]
    r_f = 0.105 * d
    for frac, scale in zip((-0.72, -0.24, 0.24, 0.72), (0.85, 1.0, 0.95, 0.78), strict=True):
        finger = tube(0.9 * d * scale, (r_f, r_f * 0.9), (0.8 * r_f, 0.7 * r_f), 12)
        parts.append(placed(finger, np.eye(3), (frac * half_w, palm_len - 0.3 * r_f, 0.0)))
    # the thumb: from the palm's side near the wrist, out and forward at 40°
    c, s = np.cos(np.radians(40.0)), np.sin(np.radians(40.0))
    thumb_R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])  # +y turned 40° towards −x
    thumb = tube(0.75 * d, (1.15 * r_f, r_f), (0.85 * r_f, 0.75 * r_f), 12)
    parts.append(placed(thumb, thumb_R, (-0.85 * half_w, 0.3 * d, -0.2 * half_t)))
    return placed(merge(*parts), R, (0.0, 0.0, 0.0))
