"""Scene profiles as data: the numbers that make a colon look like a colon and a nasal cavity
like a nasal cavity (shape, mucosa colours, how the endoscope moves, how bright the light is).

Anatomical scales are textbook orders of magnitude: colon lumen radius 1.5-3 cm with haustral
folds every 1-3 cm; nasal passages a few millimetres to about a centimetre wide. Colours are
sRGB picks from typical endoscopic appearance (orange-pink colon, paler pink nasal mucosa).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class SceneProfile:
    """Parameters of one scene type. Lengths in metres, speeds in m/s, angles in degrees."""

    name: str
    # Lumen shape: mean radius range, centreline bending, mesh resolution.
    radius_range: tuple[float, float]
    bend_length: float
    curvature: float
    max_curvature: float
    ring_spacing: float
    segments: int
    start_margin: float
    view_margin: float
    # Mucosa texture.
    texel: float
    mucosa_light_srgb: tuple[float, float, float]
    mucosa_dark_srgb: tuple[float, float, float]
    colour_scale: float
    vessel_density_per_cm2: float
    vessel_width_texels: tuple[float, float]
    vessel_length: float
    vessel_contrast: float
    bump_height: float
    # Endoscope motion.
    max_speed: float
    wobble_fraction: float
    wobble_deg: float
    turn_deg: tuple[float, float]
    roll_rate_deg: float
    # Light: distance at which a wall facing the camera is exposed to mid-grey.
    reference_distance: float


COLON = SceneProfile(
    name="colon",
    radius_range=(0.018, 0.026),
    bend_length=0.06,
    curvature=14.0,
    max_curvature=25.0,
    ring_spacing=0.0004,
    segments=160,
    start_margin=0.04,
    view_margin=0.25,
    texel=0.0002,
    mucosa_light_srgb=(0.93, 0.62, 0.50),
    mucosa_dark_srgb=(0.78, 0.36, 0.28),
    colour_scale=0.012,
    vessel_density_per_cm2=0.9,
    vessel_width_texels=(1.0, 3.0),
    vessel_length=0.010,
    vessel_contrast=1.0,
    bump_height=0.00004,
    max_speed=0.035,
    wobble_fraction=0.3,
    wobble_deg=5.0,
    turn_deg=(15.0, 35.0),
    roll_rate_deg=20.0,
    reference_distance=0.028,
)

NASAL = SceneProfile(
    name="nasal",
    radius_range=(0.006, 0.009),
    bend_length=0.03,
    curvature=25.0,
    max_curvature=55.0,
    ring_spacing=0.0003,
    segments=128,
    start_margin=0.02,
    view_margin=0.12,
    texel=0.0001,
    mucosa_light_srgb=(0.93, 0.56, 0.53),
    mucosa_dark_srgb=(0.76, 0.30, 0.32),
    colour_scale=0.005,
    vessel_density_per_cm2=3.0,
    vessel_width_texels=(1.0, 1.5),
    vessel_length=0.004,
    vessel_contrast=0.9,
    bump_height=0.000012,
    max_speed=0.015,
    wobble_fraction=0.25,
    wobble_deg=4.0,
    turn_deg=(10.0, 30.0),
    roll_rate_deg=15.0,
    reference_distance=0.016,
)

PROFILES: dict[str, SceneProfile] = {p.name: p for p in (COLON, NASAL)}
