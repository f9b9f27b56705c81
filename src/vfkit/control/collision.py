"""Distances to triangle meshes through ``coal`` (Pinocchio's collision library), for
:class:`vfkit.fixtures.constraints.ForbiddenMesh`.

coal gives the distance from a point (a tiny sphere) or a segment (a thin capsule) to the
mesh's surface and the witness points, but not on which side the point lies: a point deep
inside a closed mesh is as far from its surface as one outside. The sign comes from the mesh
faces at the witness point: their angle-weighted normals (Bærentzen & Aanæs, "Signed distance
computation using the angle weighted pseudonormal", IEEE TVCG 11(3), 2005) point outwards,
so (p − witness) · normal < 0 inside. Meshes load from STL, PLY or OBJ files with ``trimesh``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vfkit.fixtures._constraint_kernels import mesh_signed, pseudonormal, segment_frame
from vfkit.fixtures.constraints import ETA, MARGIN, ForbiddenMesh

#: Radius (m) of the sphere and capsule that stand for a point and a segment in coal's queries.
PROBE = 1e-6
#: Triangles of a mesh at most (coal's BVH handles more; the tick's budget does not).
MAX_FACES = 200_000
#: The mesh file formats read (through trimesh).
MESH_SUFFIXES = (".stl", ".ply", ".obj")
#: A mesh file larger than this (bytes) is refused unread: 200,000 triangles take 10 MB as
#: binary STL, about 50 MB as ASCII STL.
MAX_MESH_BYTES = 64_000_000
#: Largest vertex coordinate (m) of a mesh file, as of any scene coordinate.
COORD_MAX = 100.0


def load_mesh(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) and faces (F, 3) of the closed mesh in ``path`` (STL, PLY or OBJ, in
    metres). Raises ValueError naming the file and what is wrong."""
    import trimesh

    p = Path(path)
    if not p.is_file():
        raise ValueError(f"mesh file {str(p)!r} does not exist")
    if p.suffix.lower() not in MESH_SUFFIXES:
        raise ValueError(
            f"mesh file {str(p)!r}: a forbidden mesh is read from {', '.join(MESH_SUFFIXES)}"
        )
    size = p.stat().st_size
    if size > MAX_MESH_BYTES:  # refused before it is read: parsing it would hold the process
        raise ValueError(
            f"mesh file {str(p)!r} is {size / 1e6:.0f} MB, more than {MAX_MESH_BYTES / 1e6:.0f} "
            f"MB (a mesh of at most {MAX_FACES} triangles is far smaller)"
        )
    _check_stl_count(p)
    try:
        m = trimesh.load(p, force="mesh", process=True)
    except Exception as e:  # noqa: BLE001 - any reader's error becomes a message
        raise ValueError(f"mesh file {str(p)!r} could not be read: {e}") from e
    if len(m.faces) == 0:
        raise ValueError(f"mesh file {str(p)!r} has no triangles")
    if len(m.faces) > MAX_FACES:
        raise ValueError(
            f"mesh file {str(p)!r} has {len(m.faces)} triangles, more than {MAX_FACES}"
        )
    V = np.asarray(m.vertices, dtype=float)
    if not np.all(np.isfinite(V)) or np.abs(V).max() > COORD_MAX:
        raise ValueError(
            f"mesh file {str(p)!r} has vertices beyond {COORD_MAX:g} m or not finite (vfkit "
            "reads a mesh in metres: one in millimetres is 1000 times too large)"
        )
    if not m.is_watertight:
        raise ValueError(
            f"mesh file {str(p)!r} is not closed (watertight): a forbidden mesh needs an inside"
        )
    if not m.is_winding_consistent or m.volume <= 0.0:
        raise ValueError(
            f"mesh file {str(p)!r} has its faces wound inwards (its normals point into it, or "
            "disagree): flip them so that they point out of the forbidden region"
        )
    return V, np.asarray(m.faces, dtype=np.int64)


def _check_stl_count(p: Path) -> None:
    """A binary STL names its triangle count in its header (bytes 80–84): refuse one over
    MAX_FACES before it is parsed."""
    if p.suffix.lower() != ".stl":
        return
    with open(p, "rb") as f:
        head = f.read(84)
    if len(head) == 84 and not head[:5].lower().startswith(b"solid"):
        count = int.from_bytes(head[80:84], "little")
        if count > MAX_FACES:
            raise ValueError(f"mesh file {str(p)!r} has {count} triangles, more than {MAX_FACES}")


class MeshDistance:
    """Signed distances of points and segments to a closed mesh (see the module docstring)."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        import coal

        V = np.ascontiguousarray(vertices, dtype=float)
        F = np.ascontiguousarray(faces, dtype=np.int64)
        if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3 or len(F) < 4:
            raise ValueError("a mesh needs vertices (V, 3) and at least 4 faces (F, 3)")
        if F.min() < 0 or F.max() >= len(V):
            raise ValueError("mesh faces index vertices beyond those given")
        self._coal = coal
        self.bvh = coal.BVHModelOBBRSS()
        self.bvh.beginModel(len(F), len(V))
        self.bvh.addVertices(V)
        self.bvh.addTriangles(F)
        self.bvh.endModel()
        self.V, self.F = V, F
        tri = V[F]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        self.face_normal = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
        # angle-weighted vertex pseudonormals (edges: the mean of their two faces' normals)
        vn = np.zeros_like(V)
        for k in range(3):
            a, b, c = tri[:, k], tri[:, (k + 1) % 3], tri[:, (k + 2) % 3]
            u, w = b - a, c - a
            cosang = np.einsum("ij,ij->i", u, w) / np.maximum(
                np.linalg.norm(u, axis=1) * np.linalg.norm(w, axis=1), 1e-300
            )
            np.add.at(
                vn, F[:, k], np.arccos(np.clip(cosang, -1.0, 1.0))[:, None] * self.face_normal
            )
        self.vertex_normal = vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-300)
        # edge pseudonormals: the mean of the two faces' normals; face_edge[f, k] is the edge
        # from vertex k to vertex k + 1 of face f
        pairs = np.sort(np.stack([F, np.roll(F, -1, axis=1)], axis=2).reshape(-1, 2), axis=1)
        _, inv = np.unique(pairs, axis=0, return_inverse=True)
        inv = inv.ravel()
        en = np.zeros((inv.max() + 1, 3))
        np.add.at(en, inv, np.repeat(self.face_normal, 3, axis=0))
        self.edge_normal = en / np.maximum(np.linalg.norm(en, axis=1, keepdims=True), 1e-300)
        self.face_edge = inv.reshape(-1, 3)
        self._memo: tuple | None = None
        self._tf = coal.Transform3s()  # the probe's pose, set before each query
        self._tfc = coal.Transform3s()  # the shaft capsule's
        self._Rc, self._cc = np.eye(3), np.zeros(3)
        self._probe = coal.Sphere(PROBE)
        self._req = coal.DistanceRequest()
        self._res = coal.DistanceResult()
        self._I = coal.Transform3s()

    def _normal_at(self, w: np.ndarray, f: int) -> np.ndarray:
        """The outward pseudonormal at ``w`` (3,) on face ``f``: the face's normal inside
        it, the edge's or the vertex's where ``w`` lies on one."""
        out = np.empty(3)
        pseudonormal(
            w, f, self.V, self.F, self.face_normal, self.vertex_normal, self.edge_normal,
            self.face_edge, out,
        )  # fmt: skip
        return out

    def point(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """Signed distance (m, negative inside) of ``x`` (3,) to the mesh and its gradient."""
        coal = self._coal
        xa = np.asarray(x, dtype=float)
        memo = self._memo
        if memo is not None and memo[0] == xa.tobytes():  # the shaft's point, just queried
            return memo[1]
        self._res.clear()
        self._tf.setTranslation(xa)
        d = float(coal.distance(self.bvh, self._I, self._probe, self._tf, self._req, self._res))
        d += PROBE
        w = np.array(self._res.getNearestPoint1(), dtype=float)
        return self._signed(xa, w, d, int(self._res.b1))

    def segment(self, a: np.ndarray, b: np.ndarray) -> float:
        """The parameter s in [0, 1] of the segment a → b's point nearest the mesh."""
        coal = self._coal
        a = np.asarray(a, dtype=float)
        ab = np.asarray(b, dtype=float) - a
        L = segment_frame(a, np.asarray(b, dtype=float), self._Rc, self._cc)
        if L < 1e-9:
            return 1.0
        self._tfc.setRotation(self._Rc)
        self._tfc.setTranslation(self._cc)
        cap = coal.Capsule(PROBE, L)  # along its z axis, centred at its origin
        self._res.clear()
        coal.distance(self.bvh, self._I, cap, self._tfc, self._req, self._res)
        p1 = np.array(self._res.getNearestPoint2(), dtype=float)
        t = min(1.0, max(0.0, float((p1 - a) @ ab) / (L * L)))
        # the point's signed distance from the same query, for the point() call that follows
        x = a + t * ab
        d = float(self._res.min_distance) + PROBE
        w = np.array(self._res.getNearestPoint1(), dtype=float)
        self._memo = (x.tobytes(), self._signed(x, w, d, int(self._res.b1)))
        return t

    def _signed(self, x: np.ndarray, w: np.ndarray, d: float, f: int):
        """(signed distance, gradient) of ``x`` whose nearest surface point ``w`` on face
        ``f`` lies ``d`` m away (compiled: :func:`mesh_signed`)."""
        g = np.empty(3)
        sd = mesh_signed(
            x, w, d, f, self.V, self.F, self.face_normal, self.vertex_normal,
            self.edge_normal, self.face_edge, g,
        )  # fmt: skip
        return sd, g


def forbidden_mesh(
    vertices: np.ndarray,
    faces: np.ndarray,
    margin: float = MARGIN,
    eta: float = ETA,
    source: str | None = None,
) -> ForbiddenMesh:
    """A :class:`ForbiddenMesh` of a closed mesh (vertices (V, 3) m, faces (F, 3)) with its
    coal distances."""
    md = MeshDistance(vertices, faces)
    c = ForbiddenMesh(md.V, md.F, md.point, md.segment, margin=margin, eta=eta, source=source)
    c.mesh = md
    return c
