"""A pure-JAX ray-cast renderer on ``mujoco.mjx.ray``: RGB (Lambert shading), depth and geom ids.

One ray per pixel. For a camera with intrinsics K and world -> camera pose T_cw = [[R, t], [0, 1]]
(OpenCV axes: x right, y down, z forward), pixel (u, v) = (column, row), centres at integers, casts

    o = -Rᵀ t  (the camera centre),      d(u, v) = Rᵀ K⁻¹ [u, v, 1]ᵀ.

The camera-frame z of d is exactly 1, so the hit o + s d has optical-axis depth z = s: the ray
parameter that ``mjx.ray`` returns *is* the depth, and ``tfdp_jax.trace.project`` of the hit point
gives back (u, v). The image is then

    rgb      = albedo(geom) * (ambient + diffuse * max(0, n . l)),   l = -light_dir / |light_dir|,
    depth    = s                  (max_depth where nothing is hit within max_depth),
    geom_id  = the hit geom       (-1 where nothing is hit),

with n the geom's outward surface normal at the hit, turned to face the camera (two-sided
lighting, so a camera inside a geom still sees lit walls). ``mjx.ray`` returns no normal; we
compute it analytically from the hit point in the geom's frame (exact, one gather per pixel, and
free of the silhouette artefacts of depth finite differences). Meshes have no analytic normal
here: they are lit as if they faced the camera (n = -d / |d|).

What ``mjx.ray`` sees is what this renderer draws: planes, spheres, capsules, ellipsoids, boxes
and meshes; cylinders and height fields are invisible, as are geoms whose colour has alpha 0.
The albedo follows MuJoCo's rule: the material's rgba when the geom has a material and its own
rgba is MuJoCo's default (0.5, 0.5, 0.5, 1), else the geom's rgba (textures are ignored). The
colours are read from the model's arrays, so a model vmapped over randomised ``geom_rgba`` /
``mat_rgba`` renders each env in its own colours.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from tfdp_jax.trace import Camera

_DEFAULT_GEOM_RGBA = (0.5, 0.5, 0.5, 1.0)
"""MuJoCo's default geom rgba; a geom with a material and this rgba takes the material's."""


@dataclasses.dataclass(frozen=True)
class RenderOptions:
    """Static rendering settings (hashable: pass as a static argument or close over them).

    Attributes:
      light_dir: world direction the directional light travels (towards the scene).
      ambient: ambient term of the shading, in [0, 1].
      diffuse: Lambert term of the shading, in [0, 1].
      background: rgb in [0, 1] where no geom is hit.
      max_depth: the rays' length (metres); depth where nothing is hit within it.
      geomgroup: ``mjx.ray``'s group mask: one 0/1 per geom group (``mujoco.mjNGROUP`` of them);
        geoms of a group marked 0 are hidden. Empty: every group is drawn.
      bodyexclude: ids of bodies whose geoms are hidden (e.g. the hand, for the wrist camera).
    """

    light_dir: tuple[float, float, float] = (0.3, 0.2, -1.0)
    ambient: float = 0.35
    diffuse: float = 0.65
    background: tuple[float, float, float] = (0.62, 0.72, 0.82)
    max_depth: float = 10.0
    geomgroup: tuple[int, ...] = ()
    bodyexclude: tuple[int, ...] = ()

    def __post_init__(self):
        if len(self.light_dir) != 3 or not np.linalg.norm(self.light_dir) > 0:
            raise ValueError(f"light_dir must be a non-zero 3-vector, got {self.light_dir}")
        if len(self.background) != 3:
            raise ValueError(f"background must be an rgb 3-tuple, got {self.background}")
        if not self.max_depth > 0:
            raise ValueError(f"max_depth must be positive, got {self.max_depth}")
        if self.geomgroup and len(self.geomgroup) != mujoco.mjNGROUP:
            raise ValueError(f"geomgroup must be empty or have {mujoco.mjNGROUP} entries, "
                             f"got {len(self.geomgroup)}")


def camera_rays(camera: Camera) -> tuple[jnp.ndarray, jnp.ndarray]:
    """The camera centre and one ray direction per pixel, scaled to unit optical-axis depth.

    With K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]] (any pinhole calibration in OpenCV form):
    y = (v - cy) / fy, x = (u - cx - s y) / fx, and d = Rᵀ [x, y, 1] in the world frame.

    Returns:
      origin: float32[3]; directions: float32[height, width, 3].
    """
    K = camera.K
    R, t = camera.T_cw[:3, :3], camera.T_cw[:3, 3]
    v, u = np.meshgrid(np.arange(camera.height, dtype=np.float32),
                       np.arange(camera.width, dtype=np.float32), indexing="ij")
    y = (v - K[1, 2]) / K[1, 1]
    x = (u - K[0, 2] - K[0, 1] * y) / K[0, 0]
    d_cam = jnp.stack([x, y, jnp.ones_like(x)], axis=-1)
    # Rᵀ d and -Rᵀ t as exact float32 sums (a GPU matmul may round to TF32).
    directions = jnp.sum(R.T * d_cam[..., None, :], axis=-1)
    origin = -jnp.sum(R.T * t, axis=-1)
    return origin, directions


def geom_albedo(model: mjx.Model) -> jnp.ndarray:
    """Each geom's rgb by MuJoCo's rule (material rgba unless the geom's rgba is non-default).

    Returns:
      float32[ngeom, 3].
    """
    has_material = model.geom_matid >= 0
    is_default = jnp.all(model.geom_rgba == jnp.asarray(_DEFAULT_GEOM_RGBA), axis=-1)
    material_rgba = model.mat_rgba[jnp.maximum(model.geom_matid, 0)]
    rgba = jnp.where((has_material & is_default)[:, None], material_rgba, model.geom_rgba)
    return rgba[:, :3]


def _local_normal(geom_type: jnp.ndarray, size: jnp.ndarray, p: jnp.ndarray) -> jnp.ndarray:
    """Outward normal (unnormalised) of a primitive at the local surface point ``p`` (3,).

    plane: e_z; sphere: p; capsule (radius r, half-length h along z): p - (0, 0, clip(p_z, -h, h));
    ellipsoid (semi-axes a): p / a²; box (half-sizes a): sign(p_i) e_i on the face
    i = argmax |p_i| / a_i. Other types return zero (the caller substitutes its fallback).
    """
    size = jnp.where(size > 0, size, 1.0)  # unused sizes of other types are 0: keep rows finite
    plane = jnp.array([0.0, 0.0, 1.0])
    capsule = p - jnp.array([0.0, 0.0, 1.0]) * jnp.clip(p[2], -size[1], size[1])
    ellipsoid = p / jnp.square(size)
    face = jnp.argmax(jnp.abs(p) / size)
    box = jnp.where(jnp.arange(3) == face, jnp.sign(p[face]), 0.0)
    normals = jnp.stack([plane, p, capsule, ellipsoid, box, jnp.zeros(3)])
    index = jnp.select(
        [geom_type == mjx.GeomType.PLANE, geom_type == mjx.GeomType.SPHERE,
         geom_type == mjx.GeomType.CAPSULE, geom_type == mjx.GeomType.ELLIPSOID,
         geom_type == mjx.GeomType.BOX], jnp.arange(5), 5)
    return normals[index]


def surface_normal(model: mjx.Model, data: mjx.Data, geom_id: jnp.ndarray, point: jnp.ndarray,
                   direction: jnp.ndarray) -> jnp.ndarray:
    """World-frame unit normal at the hit ``point`` (3,) on geom ``geom_id``, facing the ray.

    The point is mapped to the geom frame, p = Xᵀ (point - x), the primitive's analytic normal
    is taken there and rotated back, n = X n_local; n is flipped when n . direction > 0. Meshes
    (no analytic normal) and misses get n = -direction / |direction|.
    """
    safe_id = jnp.maximum(geom_id, 0)
    xmat, xpos = data.geom_xmat[safe_id], data.geom_xpos[safe_id]
    p_local = jnp.sum(xmat * (point - xpos)[:, None], axis=0)
    geom_type = jnp.asarray(model.geom_type)[safe_id]
    n_local = _local_normal(geom_type, model.geom_size[safe_id], p_local)
    n = jnp.sum(xmat * n_local, axis=-1)
    facing = -direction
    n = jnp.where((geom_id >= 0) & (jnp.sum(n * n) > 0), n, facing)
    n = jnp.where(jnp.dot(n, direction) > 0, -n, n)
    return n / jnp.linalg.norm(n)


def _check_inputs(model: mjx.Model, data: mjx.Data, camera: Camera) -> None:
    if model.mat_rgba.shape[0] == 0:
        raise ValueError("model must have at least one material (mjx.ray indexes mat_rgba)")
    if tuple(jnp.shape(camera.K)) != (3, 3):
        raise ValueError(f"camera.K must have shape (3, 3), got {tuple(jnp.shape(camera.K))}")
    if tuple(jnp.shape(camera.T_cw)) != (4, 4):
        raise ValueError(f"camera.T_cw must have shape (4, 4), got {tuple(jnp.shape(camera.T_cw))}")
    if tuple(data.geom_xpos.shape) != (model.ngeom, 3):
        raise ValueError(f"data.geom_xpos must have shape ({model.ngeom}, 3) for this model, got "
                         f"{tuple(data.geom_xpos.shape)} (vmap render over a batch of data)")


def render(model: mjx.Model, data: mjx.Data, camera: Camera,
           options: RenderOptions = RenderOptions()
           ) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """Renders one camera view of one MJX state (vmap over data and/or cameras for batches).

    ``data`` needs up-to-date ``geom_xpos`` / ``geom_xmat`` (after ``mjx.forward`` or a step).
    Jittable with ``options`` static; the image size comes from the camera's static fields.

    Returns:
      rgb: uint8[H, W, 3]; depth: float32[H, W], optical-axis depth (camera-frame z) of the hit,
      ``options.max_depth`` where nothing is hit; geom_id: int32[H, W], -1 where nothing is hit.
    """
    _check_inputs(model, data, camera)
    origin, directions = camera_rays(camera)
    flat = directions.reshape(-1, 3)
    with jax.default_matmul_precision("float32"):
        cast = jax.vmap(lambda vec: mjx.ray(model, data, origin, vec, options.geomgroup, True,
                                            options.bodyexclude))
        dist, geom_id = cast(flat)
    hit = (geom_id >= 0) & (dist <= options.max_depth)
    depth = jnp.where(hit, dist, options.max_depth).astype(jnp.float32)
    geom_id = jnp.where(hit, geom_id, -1).astype(jnp.int32)

    points = origin + depth[:, None] * flat
    normals = jax.vmap(surface_normal, in_axes=(None, None, 0, 0, 0))(
        model, data, geom_id, points, flat)
    to_light = -np.asarray(options.light_dir, np.float32) / np.linalg.norm(options.light_dir)
    lambert = jnp.maximum(jnp.sum(normals * to_light, axis=-1), 0.0)
    shade = options.ambient + options.diffuse * lambert
    colour = geom_albedo(model)[jnp.maximum(geom_id, 0)] * shade[:, None]
    colour = jnp.where(hit[:, None], colour, jnp.asarray(options.background, jnp.float32))
    rgb = jnp.round(jnp.clip(colour, 0.0, 1.0) * 255.0).astype(jnp.uint8)

    shape = (camera.height, camera.width)
    return rgb.reshape(*shape, 3), depth.reshape(shape), geom_id.reshape(shape)
