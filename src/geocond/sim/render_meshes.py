"""A render-only copy of a MuJoCo model whose large visual meshes are decimated.

Why: on a CPU (Mesa's llvmpipe) a LIBERO-Spatial frame costs what its vertices cost. Task 0's
scene has ~307k mesh faces, 293k of them in visual meshes (the two black bowls alone 85k, the
robot's links and pedestal ~150k), and two 32-px cameras took ~5x a physics-only step, almost
independently of the image size. Drawing each visual mesh with at most ``max_faces`` faces
(``SimConfig.render_max_faces``, default 2,000: ~64k visual faces in all) brings a rendered step
under twice the physics step (docs/benchmarks.md, ``bench/bench_env.py``).

Only the renderer sees the copy: the physics model, its collision geoms, masses and contacts are
untouched, so trajectories are bit-identical with or without decimation. The copy has the same
geoms in the same order, so ``mujoco.Renderer.update_scene`` draws the physics data with it.

Decimation (quadric edge collapse, ``fast_simplification``, a maintained library): a mesh's
corners are welded by position and texture coordinate (seams stay seams), simplified to
``max_faces`` faces, and every kept vertex takes the normal and texture coordinate of an original
corner it absorbed (replayed collapses give that mapping), so shading and textures stay on their
own side of thin shells. Kept seams can leave a mesh above ``max_faces`` (task 0: at most ~5,700,
the robot's pedestal, for 5,000 and for 2,000). Meshes at or under ``max_faces`` are drawn as they
are. The arrays of a decimated mesh are cached on disk (``~/.cache/geocond/render-meshes``), keyed by a hash of the
mesh and ``max_faces``, so a job pays the decimation once per machine.

:class:`ViewCull` hides, per camera, the geoms that lie wholly outside its view (a bounding sphere
outside the view cone): llvmpipe transforms every vertex it is given, also those it then clips.
Those geoms cannot colour a pixel, so the images are identical with or without it; it stands aside
when reflections or shadow-casting lights could bring a geom outside the view into the image.
"""

from __future__ import annotations

import copy
import hashlib

import numpy as np

from geocond.errors import GeocondError
from geocond.files import cache_folder, write_with

CACHE_DIR = cache_folder("render-meshes")


def _mesh_arrays(model, mid: int) -> dict[str, np.ndarray]:
    fa, nf = int(model.mesh_faceadr[mid]), int(model.mesh_facenum[mid])
    va, nv = int(model.mesh_vertadr[mid]), int(model.mesh_vertnum[mid])
    na, nn = int(model.mesh_normaladr[mid]), int(model.mesh_normalnum[mid])
    ta, nt = int(model.mesh_texcoordadr[mid]), int(model.mesh_texcoordnum[mid])
    out = {"vert": model.mesh_vert[va:va + nv], "face": model.mesh_face[fa:fa + nf],
           "normal": model.mesh_normal[na:na + nn], "facenormal": model.mesh_facenormal[fa:fa + nf]}
    if nt > 0:
        out["texcoord"] = model.mesh_texcoord[ta:ta + nt]
        out["facetexcoord"] = model.mesh_facetexcoord[fa:fa + nf]
    return out


def decimate_mesh(mesh: dict[str, np.ndarray], max_faces: int) -> dict[str, np.ndarray] | None:
    """``vert``/``face``/``normal``/``texcoord`` of the simplified mesh (faces index all three), or
    None when simplification would not shrink it."""
    import fast_simplification
    from fast_simplification.replay import replay_simplification

    faces = mesh["face"].astype(np.int64)
    corner_pos = mesh["vert"][faces.reshape(-1)].astype(np.float64)
    corner_normal = mesh["normal"][mesh["facenormal"].reshape(-1)]
    keys = [np.round(corner_pos, 6)]
    corner_uv = None
    if "texcoord" in mesh:
        corner_uv = mesh["texcoord"][mesh["facetexcoord"].reshape(-1)]
        keys.append(np.round(corner_uv, 4))
    _, first, welded = np.unique(np.concatenate(keys, axis=1), axis=0, return_index=True, return_inverse=True)
    tris = welded.reshape(-1, 3)
    tris = tris[(tris[:, 0] != tris[:, 1]) & (tris[:, 1] != tris[:, 2]) & (tris[:, 0] != tris[:, 2])]
    points = corner_pos[first].astype(np.float32)
    _, _, collapses = fast_simplification.simplify(points, tris.astype(np.int32), target_count=max_faces,
                                                   return_collapses=True)
    new_points, new_faces, mapping = replay_simplification(points, tris.astype(np.int32), collapses)
    if len(new_faces) == 0 or len(new_faces) >= len(faces) or len(new_points) > len(mesh["vert"]):
        return None
    representative = np.zeros(len(new_points), dtype=np.int64)
    representative[mapping] = np.arange(len(mapping))  # a welded vertex each new vertex absorbed
    corner = first[representative]
    out = {"vert": np.asarray(new_points, np.float32), "face": np.asarray(new_faces, np.int32),
           "normal": corner_normal[corner].astype(np.float32)}
    if corner_uv is not None:
        out["texcoord"] = corner_uv[corner].astype(np.float32)
    return out


def _cached_decimation(mesh: dict[str, np.ndarray], max_faces: int) -> dict[str, np.ndarray] | None:
    h = hashlib.sha256(f"v1/{max_faces}".encode())
    for name in sorted(mesh):
        h.update(name.encode())
        h.update(np.ascontiguousarray(mesh[name]).tobytes())
    path = CACHE_DIR / f"{h.hexdigest()}.npz"
    if path.is_file():
        with np.load(path) as f:
            return dict(f) if f.files else None
    result = decimate_mesh(mesh, max_faces)
    try:
        CACHE_DIR.mkdir(parents=True, exist_ok=True)
        write_with(path, lambda tmp: np.savez(tmp, **(result or {})))
    except OSError:  # a read-only home: decimate again next time
        pass
    return result


def render_model(model, max_faces: int | None):
    """``model`` itself (``max_faces`` None) or a copy whose visual meshes have at most
    ``max_faces`` faces; see the module docstring."""
    if max_faces is None:
        return model
    import mujoco

    visual_only = np.ones(model.nmesh, dtype=bool)  # meshes no collision geom uses
    for g in range(model.ngeom):
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH and (model.geom_contype[g] or model.geom_conaffinity[g]):
            visual_only[model.geom_dataid[g]] = False
    out = copy.copy(model)
    for mid in range(model.nmesh):
        if not visual_only[mid] or model.mesh_facenum[mid] <= max_faces:
            continue
        small = _cached_decimation(_mesh_arrays(model, mid), max_faces)
        if small is None:
            continue
        nv, nf = len(small["vert"]), len(small["face"])
        va, fa = int(out.mesh_vertadr[mid]), int(out.mesh_faceadr[mid])
        na, ta = int(out.mesh_normaladr[mid]), int(out.mesh_texcoordadr[mid])
        out.mesh_vert[va:va + nv] = small["vert"]
        out.mesh_face[fa:fa + nf] = small["face"]
        out.mesh_normal[na:na + nv] = small["normal"]
        out.mesh_facenormal[fa:fa + nf] = small["face"]
        if "texcoord" in small:
            out.mesh_texcoord[ta:ta + nv] = small["texcoord"]
            out.mesh_facetexcoord[fa:fa + nf] = small["face"]
            out.mesh_texcoordnum[mid] = nv
        out.mesh_vertnum[mid], out.mesh_normalnum[mid], out.mesh_facenum[mid] = nv, nv, nf
    return out


HIDDEN_GROUP = 5  # a geom group no LIBERO geom uses; the scene option hides it


class ViewCull:
    """Per-camera hiding of the geoms of ``drawn`` (the render model) outside the camera's view.

    :meth:`hide_outside` moves them to :data:`HIDDEN_GROUP` of ``drawn`` (the physics model is
    another object and never changes) before ``update_scene``; ``scene_option`` must hide that group.
    A geom is outside when its bounding sphere misses the cone around the square image's corners.
    """

    def __init__(self, drawn, enabled: bool = True):
        import mujoco


        if enabled and np.any(drawn.geom_group == HIDDEN_GROUP):
            raise GeocondError(f"the scene uses geom group {HIDDEN_GROUP}, which view culling hides; "
                               "set sim.view_cull: false")
        self.enabled = enabled
        self.groups = drawn.geom_group.copy()
        radius = drawn.geom_rbound.astype(np.float64).copy()
        for g in np.flatnonzero(drawn.geom_type == mujoco.mjtGeom.mjGEOM_MESH):
            mid = drawn.geom_dataid[g]
            va, nv = int(drawn.mesh_vertadr[mid]), int(drawn.mesh_vertnum[mid])
            # decimated vertices may sit a little outside the original mesh's sphere
            radius[g] = max(radius[g], float(np.linalg.norm(drawn.mesh_vert[va:va + nv], axis=1).max()))
        self.radius = radius * 1.01 + 1e-3
        self.unbounded = drawn.geom_rbound <= 0  # planes: never hidden

    def hide_outside(self, drawn, data, camera: int) -> int:
        """Hide the geoms outside ``camera``'s view in ``drawn``; returns how many were hidden."""
        if not self.enabled or drawn.cam_orthographic[camera] or np.any(drawn.cam_sensorsize[camera]):
            drawn.geom_group[:] = self.groups  # only a perspective camera set by fovy has this cone
            return 0
        half = np.arctan(np.sqrt(2.0) * np.tan(np.deg2rad(drawn.cam_fovy[camera]) / 2)) + np.deg2rad(0.5)
        forward = -data.cam_xmat[camera].reshape(3, 3)[:, 2]  # MuJoCo cameras look along -z
        v = data.geom_xpos - data.cam_xpos[camera]
        along = v @ forward
        perp = np.sqrt(np.maximum(np.einsum("ij,ij->i", v, v) - along * along, 0.0))
        # signed distance of the centre to the cone's surface (an underestimate behind the apex)
        outside = (perp * np.cos(half) - along * np.sin(half) > self.radius) & ~self.unbounded
        drawn.geom_group[:] = np.where(outside, HIDDEN_GROUP, self.groups)
        return int(outside.sum())
