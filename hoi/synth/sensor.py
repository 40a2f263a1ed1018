"""Depth-sensor models of real RGB-D cameras: Kinect v1 (structured light), RealSense D435 (active stereo).

A clean rendered depth image goes through, in order:

1. **occlusion shadows** (computed by the renderer, :mod:`hoi.synth.world`): a point the emitter
   (Kinect's projector) or the second imager (RealSense's right camera) cannot see, ``baseline_m``
   along the camera's ``+x``, has no depth; this is the band of missing depth beside every
   foreground edge of real triangulating sensors;
2. **lateral noise**: each pixel reads the scene at a position displaced by ``N(0, sigma_L^2)``
   pixels (nearest neighbour), which makes silhouette edges ragged (Nguyen et al. 2012 measured
   ``sigma_L`` about 0.8 px for the Kinect at 640x480; scaled to the output width);
3. **edge effects** at depth discontinuities (a 4-neighbour differs by more than 3 % of the
   depth): dropout with probability ``edge_dropout`` and, for stereo sensors, "flying pixels"
   with probability ``flying_pixel`` (a depth interpolated between the two sides);
4. **axial noise** ``N(0, sigma_z(z)^2)``: Kinect ``sigma_z = 0.0012 + 0.0019 (z - 0.4)^2`` m
   (Nguyen, Izadi and Lovell, "Modeling Kinect sensor noise for improved 3D reconstruction and
   tracking", 3DIMPVT 2012); RealSense ``sigma_z = z^2 s / (f b)`` with sub-pixel RMS ``s``
   0.08 px (Grunnet-Jepsen et al., "Best-known methods for tuning Intel RealSense D400 depth
   cameras", Intel white paper 2018, depth RMS error formula);
5. **disparity quantisation**: depth is measured as disparity ``d = f b / z`` in steps of
   ``disparity_step_px`` (Kinect 1/8 px, D400 1/32 px), so the depth step grows as
   ``z^2 * step / (f b)`` (Khoshelham and Elberink, "Accuracy and resolution of Kinect depth
   data for indoor mapping applications", Sensors 12(2), 2012: 2.9 mm at 1 m, 7 cm at 5 m for
   the Kinect); then rounding to the output unit (1 mm);
6. **holes**: random seeds (``hole_rate`` of the pixels) grown into blobs of radius
   ``hole_radius_px``, and the working range (no depth nearer than ``min_range_m`` or farther
   than ``max_range_m``).

``f`` is the sensor's native focal length in pixels (:attr:`SensorProfile.focal_px`), not the
rendered image's: the depth steps are properties of the sensor, whatever the output resolution.

Conventions: depth float32 metres along the optical axis, NaN = no measurement.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import binary_dilation

from hoi.synth.types import SynthInputError

__all__ = ["SENSOR_PROFILES", "SensorProfile", "apply_sensor", "axial_sigma_m", "depth_step_m", "edge_mask"]


@dataclass(frozen=True)
class SensorProfile:
    """One depth sensor's error model (see the module docstring for the sources).

    Parameters
    ----------
    name : str
    kind : {"structured_light", "stereo"}
        Selects the axial-noise formula.
    baseline_m : float
        Camera-to-emitter (structured light) or imager-to-imager (stereo) distance along ``+x``.
    focal_px : float
        Native focal length (pixels) of the depth imager.
    native_width_px : int
        Native image width, for scaling the lateral noise to the output width.
    disparity_step_px : float
        Disparity quantisation step (pixels).
    subpixel_rms_px : float
        Stereo matching RMS (pixels; ``kind == "stereo"``).
    lateral_sigma_px : float
        Lateral noise at the native width (pixels).
    edge_dropout, flying_pixel : float
        Probabilities per discontinuity pixel.
    hole_rate : float
        Fraction of pixels seeding a hole.
    hole_radius_px : int
        Hole growth (pixels, dilation iterations).
    min_range_m, max_range_m : float
    depth_unit_m : float
        Output quantisation (m).
    """

    name: str
    kind: str
    baseline_m: float
    focal_px: float
    native_width_px: int
    disparity_step_px: float
    subpixel_rms_px: float
    lateral_sigma_px: float
    edge_dropout: float
    flying_pixel: float
    hole_rate: float
    hole_radius_px: int
    min_range_m: float
    max_range_m: float
    depth_unit_m: float = 0.001

    def __post_init__(self) -> None:
        if self.kind not in ("structured_light", "stereo"):
            raise SynthInputError(f"SensorProfile.kind: expected 'structured_light' or 'stereo', got {self.kind!r}")
        for k in ("baseline_m", "focal_px", "disparity_step_px", "max_range_m"):
            if not getattr(self, k) > 0:
                raise SynthInputError(f"SensorProfile.{k}: expected > 0, got {getattr(self, k)}")
        for k in ("edge_dropout", "flying_pixel", "hole_rate"):
            if not 0 <= getattr(self, k) < 1:
                raise SynthInputError(f"SensorProfile.{k}: expected in [0, 1), got {getattr(self, k)}")


#: Kinect v1 (PrimeSense structured light, 640x480, f 580 px, 7.5 cm baseline) and RealSense D435
#: (active stereo at 848x480, f about 426 px, 5 cm baseline).
SENSOR_PROFILES: dict[str, SensorProfile] = {
    "kinect": SensorProfile("kinect", "structured_light", baseline_m=0.075, focal_px=580.0,
                            native_width_px=640, disparity_step_px=1 / 8, subpixel_rms_px=0.0,
                            lateral_sigma_px=0.8, edge_dropout=0.45, flying_pixel=0.0, hole_rate=0.0008,
                            hole_radius_px=1, min_range_m=0.45, max_range_m=4.0),
    "realsense": SensorProfile("realsense", "stereo", baseline_m=0.050, focal_px=426.0,
                               native_width_px=848, disparity_step_px=1 / 32, subpixel_rms_px=0.08,
                               lateral_sigma_px=0.6, edge_dropout=0.2, flying_pixel=0.3, hole_rate=0.0015,
                               hole_radius_px=2, min_range_m=0.28, max_range_m=6.0),
}


def axial_sigma_m(z_m: np.ndarray, profile: SensorProfile) -> np.ndarray:
    """Axial noise standard deviation at depth ``z_m`` (m)."""
    z = np.asarray(z_m, np.float64)
    if profile.kind == "structured_light":
        return 0.0012 + 0.0019 * (z - 0.4) ** 2
    return z**2 * profile.subpixel_rms_px / (profile.focal_px * profile.baseline_m)


def depth_step_m(z_m: np.ndarray, profile: SensorProfile) -> np.ndarray:
    """Depth quantisation step at ``z_m`` from the disparity step: ``z^2 step / (f b)`` (first order)."""
    z = np.asarray(z_m, np.float64)
    return z**2 * profile.disparity_step_px / (profile.focal_px * profile.baseline_m)


def edge_mask(depth_m: np.ndarray, rel: float = 0.03) -> np.ndarray:
    """Valid pixels with a 4-neighbour deeper or shallower by more than ``rel`` of the depth, or invalid."""
    z = np.asarray(depth_m, np.float64)
    valid = np.isfinite(z)
    zz = np.where(valid, z, 0.0)
    pad = np.pad(np.where(valid, z, np.inf), 1, mode="edge")
    edge = np.zeros(z.shape, bool)
    for dv, du in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        nb = pad[1 + dv:1 + dv + z.shape[0], 1 + du:1 + du + z.shape[1]]
        with np.errstate(invalid="ignore"):
            edge |= ~(np.abs(nb - zz) <= rel * zz)
    return edge & valid


def apply_sensor(depth_m: np.ndarray, rng: np.random.Generator, profile: SensorProfile,
                 shadow: np.ndarray | None = None) -> np.ndarray:
    """Turn a clean depth image into what ``profile``'s sensor would measure.

    Parameters
    ----------
    depth_m : ndarray, shape (H, W)
        Clean depth (m), NaN where nothing was hit.
    rng : numpy.random.Generator
    profile : SensorProfile
    shadow : ndarray of bool, shape (H, W), optional
        Pixels the emitter / second imager cannot see (from the renderer); they get no depth.

    Returns
    -------
    ndarray, float32, shape (H, W): measured depth (m), NaN = no measurement.
    """
    z0 = np.asarray(depth_m, np.float64)
    if z0.ndim != 2:
        raise SynthInputError(f"apply_sensor: expected a (H, W) depth image, got {z0.shape}")
    H, W = z0.shape
    if shadow is not None:
        if np.shape(shadow) != (H, W):
            raise SynthInputError(f"apply_sensor: shadow must be {(H, W)}, got {np.shape(shadow)}")
        z0 = np.where(shadow, np.nan, z0)
    # lateral noise: read the scene at displaced pixels
    sl = profile.lateral_sigma_px * W / profile.native_width_px
    if sl > 0:
        dv = np.rint(rng.normal(0, sl, (H, W))).astype(np.int64)
        du = np.rint(rng.normal(0, sl, (H, W))).astype(np.int64)
        vv, uu = np.mgrid[0:H, 0:W]
        z = z0[np.clip(vv + dv, 0, H - 1), np.clip(uu + du, 0, W - 1)]
    else:
        z = z0.copy()
    edge = edge_mask(z)
    lost = edge & (rng.random((H, W)) < profile.edge_dropout)
    if profile.flying_pixel > 0:
        # a flying pixel mixes its depth with the farthest 4-neighbour's
        pad = np.pad(np.nan_to_num(z, nan=0.0), 1, mode="edge")
        far = np.max(np.stack([pad[1 + a:1 + a + H, 1 + b:1 + b + W]
                               for a, b in ((0, 1), (0, -1), (1, 0), (-1, 0))]), axis=0)
        fly = edge & ~lost & (rng.random((H, W)) < profile.flying_pixel) & (far > 0)
        mix = rng.uniform(0.2, 0.8, (H, W))
        z = np.where(fly, (1 - mix) * z + mix * far, z)
    valid = np.isfinite(z)
    zz = np.where(valid, z, 1.0)
    zz = zz + rng.standard_normal((H, W)) * axial_sigma_m(zz, profile)
    fb = profile.focal_px * profile.baseline_m
    disp = fb / np.maximum(zz, 1e-3)
    disp = np.round(disp / profile.disparity_step_px) * profile.disparity_step_px
    with np.errstate(divide="ignore"):
        zq = np.where(disp > 0, fb / disp, np.inf)
    zq = np.round(zq / profile.depth_unit_m) * profile.depth_unit_m
    if profile.hole_rate > 0:
        seeds = rng.random((H, W)) < profile.hole_rate
        lost |= binary_dilation(seeds, iterations=int(profile.hole_radius_px)) if seeds.any() else seeds
    ok = valid & ~lost & (zq >= profile.min_range_m) & (zq <= profile.max_range_m)
    return np.where(ok, zq, np.nan).astype(np.float32)
