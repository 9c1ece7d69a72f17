"""A pure-JAX ray-cast renderer of MJX scenes: RGB (Lambert shading), depth and geom ids.

One ray per pixel. For a camera with intrinsics K and world -> camera pose T_cw = [[R, t], [0, 1]]
(OpenCV axes: x right, y down, z forward), pixel (u, v) = (column, row), centres at integers, casts

    o = -Rᵀ t  (the camera centre),      d(u, v) = Rᵀ K⁻¹ [u, v, 1]ᵀ.

The camera-frame z of d is exactly 1, so the hit o + s d has optical-axis depth z = s: the ray
parameter *is* the depth, and ``tfdp_jax.trace.project`` of the hit point gives back (u, v).
The image is then

    rgb      = albedo(geom) * (ambient + diffuse * max(0, n . l)),   l = -light_dir / |light_dir|,
    depth    = s                  (max_depth where nothing is hit at s < max_depth),
    geom_id  = the nearest hit geom (-1 where nothing is hit),

with n the geom's outward surface normal at the hit, turned to face the camera (two-sided
lighting: a camera inside a geom sees lit walls). Normals are analytic, from the hit point in the
geom's frame: exact, cheap, and free of the silhouette artefacts of depth finite differences.

Why not ``vmap(mjx.ray)`` over pixels: it intersects each ray with every geom through gathers and
a concatenated argmin that XLA cannot fuse, and it gives no normals; it was slower than this renderer
while doing less (``benchmarks/render_bench.py`` measures both; ``benchmarks/RESULTS.md``). Here each geom is intersected with all pixels at once by closed-form, purely elementwise
arithmetic that also yields the Lambert term (the light is turned into the geom's frame, so
normals never leave it), and a running nearest hit is carried over the geoms by one ``lax.scan``
per geom type. Each scan step fuses into one loop over pixels, with no per-pixel gathers; the scan's carry also stops XLA from fusing the whole chain of geoms into every consumer
and recomputing it, which made a Python-unrolled loop several times slower.

The semantics follow ``mjx.ray`` (planes are hit from their front side only and clipped to their
size when it is positive; a ray starting inside a solid hits its wall from inside), and cylinders
are drawn too. Meshes and height fields are not supported: hide them with ``geomgroup`` or
``bodyexclude``.

The albedo follows MuJoCo's rule: the material's rgba when the geom has a material and its own
rgba is MuJoCo's default (0.5, 0.5, 0.5, 1), else the geom's rgba (textures are ignored); a geom
whose resulting alpha is 0 is invisible. Colours and sizes are read from the model's arrays, so
a model vmapped over randomised ``geom_rgba`` / ``mat_rgba`` renders each env in its own colours.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from tfdp_jax.trace import Camera

_DEFAULT_GEOM_RGBA = (0.5, 0.5, 0.5, 1.0)
"""MuJoCo's default geom rgba; a geom with a material and this rgba takes the material's."""

_TINY = 1e-12
"""Smallest |component| a divisor may have; keeps axis-parallel rays free of 0/0."""


@dataclasses.dataclass(frozen=True)
class RenderOptions:
    """Static rendering settings (hashable: pass as a static argument or close over them).

    Attributes:
      light_dir: world direction the directional light travels (towards the scene).
      ambient: ambient term of the shading, in [0, 1].
      diffuse: Lambert term of the shading, in [0, 1].
      background: rgb in [0, 1] where no geom is hit.
      max_depth: the rays' length (metres); depth where nothing is hit within it.
      geomgroup: one 0/1 per geom group (``mujoco.mjNGROUP`` of them), as ``mjx.ray``'s mask:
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


# --- Ray-primitive intersections in the geom's frame ------------------------------------------
# Each takes the geom's size (3,), the local origin o = (ox, oy, oz) (scalars) and the local
# directions d = (dx, dy, dz) (arrays over pixels), and returns the smallest ray parameter s >= 0
# of a hit, +inf for none. Everything is elementwise so that XLA fuses it.


def _safe(d):
    """d with |d| >= _TINY, sign kept (0 counts as positive)."""
    return jnp.where(d >= 0, jnp.maximum(d, _TINY), jnp.minimum(d, -_TINY))


def _first_root(a, b, c):
    """Smallest s >= 0 with a s² + 2 b s + c = 0 (a > 0), +inf if none."""
    disc = b * b - a * c
    root = jnp.sqrt(jnp.maximum(disc, 0.0))
    a = jnp.maximum(a, _TINY)
    near, far = (-b - root) / a, (-b + root) / a
    s = jnp.where(near >= 0, near, far)
    return jnp.where((disc >= 0) & (s >= 0), s, jnp.inf)


def _hit_plane(size, o, d):
    """z = 0 from its front (d_z < 0), within |x| <= size_0, |y| <= size_1 where those are > 0."""
    dz = d[2]
    s = -o[2] / jnp.minimum(dz, -_TINY)
    x, y = o[0] + s * d[0], o[1] + s * d[1]
    inside = ((size[0] <= 0) | (jnp.abs(x) <= size[0])) & ((size[1] <= 0) | (jnp.abs(y) <= size[1]))
    return jnp.where((dz < 0) & (s >= 0) & inside, s, jnp.inf)


def _hit_sphere(size, o, d):
    """|o + s d|² = r²."""
    a = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
    b = o[0] * d[0] + o[1] * d[1] + o[2] * d[2]
    return _first_root(a, b, o[0] ** 2 + o[1] ** 2 + o[2] ** 2 - size[0] ** 2)


def _hit_ellipsoid(size, o, d):
    """Σ_i ((o_i + s d_i) / a_i)² = 1: a unit sphere after scaling each axis by 1 / a_i."""
    scaled_o = tuple(o[i] / size[i] for i in range(3))
    scaled_d = tuple(d[i] / size[i] for i in range(3))
    return _hit_sphere(jnp.ones(3), scaled_o, scaled_d)


def _hit_side(radius, half_length, o, d):
    """The round side x² + y² = r² of an axis-z tube, for |z| <= h."""
    a = d[0] * d[0] + d[1] * d[1]
    b = o[0] * d[0] + o[1] * d[1]
    s = _first_root(a, b, o[0] ** 2 + o[1] ** 2 - radius ** 2)
    return jnp.where((a > _TINY) & (jnp.abs(o[2] + s * d[2]) <= half_length), s, jnp.inf)


def _hit_capsule(size, o, d):
    """A tube of radius r = size_0, half-length h = size_1 along z, capped by spheres at z = +-h."""
    radius, half_length = size[0], size[1]
    s = _hit_side(radius, half_length, o, d)
    for centre in (half_length, -half_length):
        s = jnp.minimum(s, _hit_sphere(size, (o[0], o[1], o[2] - centre), d))
    return s


def _hit_cylinder(size, o, d):
    """A tube of radius r = size_0, half-length h = size_1 along z, closed by discs at z = +-h."""
    radius, half_length = size[0], size[1]
    s = _hit_side(radius, half_length, o, d)
    dz = _safe(d[2])
    for cap in (half_length, -half_length):
        s_cap = (cap - o[2]) / dz
        x, y = o[0] + s_cap * d[0], o[1] + s_cap * d[1]
        on_disc = (s_cap >= 0) & (x * x + y * y <= radius ** 2)
        s = jnp.minimum(s, jnp.where(on_disc, s_cap, jnp.inf))
    return s


def _hit_box(size, o, d):
    """|x_i| <= a_i: the slab method, s_near = max_i min(s_i-, s_i+), s_far = min_i max(...)."""
    near, far = -jnp.inf, jnp.inf
    for i in range(3):
        inverse = 1.0 / _safe(d[i])
        s_minus, s_plus = (-size[i] - o[i]) * inverse, (size[i] - o[i]) * inverse
        near = jnp.maximum(near, jnp.minimum(s_minus, s_plus))
        far = jnp.minimum(far, jnp.maximum(s_minus, s_plus))
    s = jnp.where(near >= 0, near, far)
    return jnp.where((near <= far) & (far >= 0), s, jnp.inf)


# --- Outward normals (unnormalised) at a local surface point p = (px, py, pz) -----------------


def _normal_plane(size, p):
    """e_z."""
    return 0.0, 0.0, 1.0


def _normal_sphere(size, p):
    """p."""
    return p


def _normal_ellipsoid(size, p):
    """p_i / a_i² (the gradient of Σ (p_i / a_i)²)."""
    return tuple(p[i] / size[i] ** 2 for i in range(3))


def _normal_capsule(size, p):
    """p minus its nearest point (0, 0, clip(p_z, -h, h)) on the axis segment."""
    return p[0], p[1], p[2] - jnp.clip(p[2], -size[1], size[1])


def _normal_cylinder(size, p):
    """sign(p_z) e_z on a cap, (p_x, p_y, 0) on the side: whichever of |p_z| / h and
    sqrt(p_x² + p_y²) / r is larger."""
    on_cap = jnp.abs(p[2]) / size[1] > jnp.sqrt(p[0] ** 2 + p[1] ** 2) / size[0]
    return (jnp.where(on_cap, 0.0, p[0]), jnp.where(on_cap, 0.0, p[1]),
            jnp.where(on_cap, jnp.sign(p[2]), 0.0))


def _normal_box(size, p):
    """sign(p_i) e_i on the face i = argmax_i |p_i| / a_i."""
    ratio = [jnp.abs(p[i]) / size[i] for i in range(3)]
    on_x = (ratio[0] >= ratio[1]) & (ratio[0] >= ratio[2])
    on_y = ~on_x & (ratio[1] >= ratio[2])
    on_z = ~on_x & ~on_y
    return tuple(jnp.where(on, jnp.sign(p[i]), 0.0) for i, on in enumerate((on_x, on_y, on_z)))


_NORMAL = {
    mjx.GeomType.PLANE: _normal_plane,
    mjx.GeomType.SPHERE: _normal_sphere,
    mjx.GeomType.CAPSULE: _normal_capsule,
    mjx.GeomType.ELLIPSOID: _normal_ellipsoid,
    mjx.GeomType.CYLINDER: _normal_cylinder,
    mjx.GeomType.BOX: _normal_box,
}

_HIT = {
    mjx.GeomType.PLANE: _hit_plane,
    mjx.GeomType.SPHERE: _hit_sphere,
    mjx.GeomType.CAPSULE: _hit_capsule,
    mjx.GeomType.ELLIPSOID: _hit_ellipsoid,
    mjx.GeomType.CYLINDER: _hit_cylinder,
    mjx.GeomType.BOX: _hit_box,
}


def visible_geoms(model: mjx.Model, options: RenderOptions) -> np.ndarray:
    """Ids of the geoms ``options`` lets the camera see (static: from the model's int arrays).

    Raises:
      ValueError: a visible geom is a mesh or height field (not supported).
    """
    keep = np.ones(model.ngeom, bool)
    if options.geomgroup:
        groups = np.clip(np.asarray(model.geom_group), 0, mujoco.mjNGROUP - 1)
        keep &= np.asarray(options.geomgroup, bool)[groups]
    keep &= ~np.isin(np.asarray(model.geom_bodyid), options.bodyexclude)
    ids = np.flatnonzero(keep)
    unsupported = [int(i) for i in ids if int(model.geom_type[i]) not in _HIT]
    if unsupported:
        raise ValueError(f"geoms {unsupported} are meshes or height fields, which the renderer "
                         "does not draw; hide them with options.geomgroup or bodyexclude")
    return ids


def geom_colours(model: mjx.Model) -> jnp.ndarray:
    """Each geom's rgba by MuJoCo's rule (material rgba unless the geom's rgba is non-default).

    Returns:
      float32[ngeom, 4].
    """
    if model.mat_rgba.shape[0] == 0:
        return model.geom_rgba
    has_material = model.geom_matid >= 0
    is_default = jnp.all(model.geom_rgba == jnp.asarray(_DEFAULT_GEOM_RGBA), axis=-1)
    material_rgba = model.mat_rgba[jnp.maximum(model.geom_matid, 0)]
    return jnp.where((has_material & is_default)[:, None], material_rgba, model.geom_rgba)


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cast_rays(model: mjx.Model, data: mjx.Data, origin: jnp.ndarray, directions: jnp.ndarray,
              geoms: np.ndarray, to_light: np.ndarray, max_depth: float
              ) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """Nearest hit of rays o + s d, 0 <= s < max_depth, among ``geoms`` (static geom ids).

    Each geom i with pose (X_i, x_i) sees the ray in its frame, o_i = X_iᵀ (o - x_i),
    d_i = X_iᵀ d, and the light direction l_i = X_iᵀ l; it is intersected in closed form, and at
    the local hit p = o_i + s d_i its normal n (turned so that n . d_i <= 0) gives the Lambert
    term max(0, n . l_i) / |n|. A running minimum over geoms keeps the nearest hit. Geoms of
    alpha 0 are skipped.

    Args:
      origin: float32[3], shared by all rays; directions: float32[P, 3]; to_light: (3,) unit
        vector towards the light (world); max_depth: the rays' length.

    Returns:
      s: float32[P] ray parameter of the hit (max_depth if none); geom_id: int32[P] (-1 if none);
      lambert: float32[P] the Lambert term of the hit (0 if none).
    """
    alpha = geom_colours(model)[:, 3]
    d_world = (directions[:, 0], directions[:, 1], directions[:, 2])
    hits = (jnp.full(directions.shape[:1], max_depth, jnp.float32),
            jnp.full(directions.shape[:1], -1, jnp.int32),
            jnp.zeros(directions.shape[:1], jnp.float32))

    def nearer(geom_type, hits, geom):
        nearest, nearest_id, nearest_lambert = hits
        X, x, size, visible, geom_id = geom
        o = tuple(jnp.sum(X[:, k] * (origin - x)) for k in range(3))
        d = tuple(_dot((X[0, k], X[1, k], X[2, k]), d_world) for k in range(3))
        light = tuple(_dot((X[0, k], X[1, k], X[2, k]), to_light) for k in range(3))
        s = _HIT[geom_type](size, o, d)
        closer = (s < nearest) & visible
        s_hit = jnp.where(closer, s, 0.0)  # keeps misses (s = inf) out of the arithmetic
        n = _NORMAL[geom_type](jnp.where(size > 0, size, 1.0),
                               tuple(o[k] + s_hit * d[k] for k in range(3)))
        facing = jnp.where(_dot(n, d) > 0, -1.0, 1.0)
        length = jnp.sqrt(jnp.maximum(_dot(n, n), _TINY))
        lambert = jnp.maximum(facing * _dot(n, light) / length, 0.0)
        return (jnp.where(closer, s, nearest), jnp.where(closer, geom_id, nearest_id),
                jnp.where(closer, lambert, nearest_lambert)), None

    # One scan per geom type: the carry is materialised between geoms, which keeps XLA from
    # fusing (and so recomputing) the whole chain of earlier geoms into every consumer.
    types = np.asarray(model.geom_type)[geoms]
    for geom_type in np.unique(types):
        ids = geoms[types == geom_type]
        per_geom = (data.geom_xmat[ids], data.geom_xpos[ids], model.geom_size[ids],
                    alpha[ids] > 0, jnp.asarray(ids, jnp.int32))
        hits, _ = jax.lax.scan(functools.partial(nearer, int(geom_type)), hits, per_geom)
    return hits


def _check_inputs(model: mjx.Model, data: mjx.Data, camera: Camera) -> None:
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
    geoms = visible_geoms(model, options)
    to_light = -np.asarray(options.light_dir, np.float32) / np.linalg.norm(options.light_dir)
    origin, directions = camera_rays(camera)
    depth, geom_id, lambert = cast_rays(model, data, origin, directions.reshape(-1, 3), geoms,
                                        to_light, options.max_depth)
    shade = options.ambient + options.diffuse * lambert
    colour = geom_colours(model)[jnp.maximum(geom_id, 0), :3] * shade[:, None]
    colour = jnp.where((geom_id >= 0)[:, None], colour,
                       jnp.asarray(options.background, jnp.float32))
    rgb = jnp.round(jnp.clip(colour, 0.0, 1.0) * 255.0).astype(jnp.uint8)

    shape = (camera.height, camera.width)
    return rgb.reshape(*shape, 3), depth.reshape(shape), geom_id.reshape(shape)
