"""Residual-film recovery: a tine drawn through a soil bin lifts the film lying on it, or tears it.

The bin (``--bin-length-mm`` 120 x ``--bin-width-mm`` 50, planes) holds ``--soil-depth-mm`` (15) of poured soil; a film
(``--film-length-mm`` 50 x ``--film-width-mm`` 30 of the paper's PE) lies on it with its two long edges buried under
``--edge-cover-mm`` (5) of soil rained over bands ``--edge-band-mm`` (5) wide, as mulch film is
laid with its edges in furrows; ``--holes``/``--cuts`` age it (random holes and slits in its
exposed part), ``--weibull-modulus`` scatters its bond strengths.

The tool (``--tine``):
- ``spring`` (default): a bent round spring tooth of ``--tine-diameter-mm`` (6) bar, a vertical
  shank and a 12 mm tip bent forward and 5 mm down;
- ``rotary``: a rotor of 3 straight teeth of the same bar, tips at ``--rotor-radius-mm`` (25),
  turning as a baler pickup (the lowest tooth moves forward, the front ones rise) with the tips
  at ``--rotor-speed-ratio`` (3) x the forward speed (negative: rolling the other way);
- a mesh file (STL, OBJ, ...; units ``--tine-mesh-unit-m``, default mm), moved like the spring tine.
Its lowest point works at ``--depth-mm`` (5) below the soil surface (negative: above it). A
tine is lowered 8 mm into its working depth 10 mm before the film, drawn forward (+x) at
``--speed-km-h`` (5; recovery machines work at 3-7) to 10 mm past the film, then lifted 30 mm,
all at that speed; the rotor's first tooth enters the soil 10 mm before the film. Gravity is
on. The burial is prepared once with the film's mass scaled x100 (to settle fast) and
cached; the run itself has the real masses (``--mass-scale``, default 1) and still air on the film
(``--air-drag`` C_d 1.2: a lifted 10 um film feels more air than weight).

curve.csv: the tool's draft and vertical force (film and soil on all of its parts), the
film mass fraction lifted above the surface by ``--lift-mm`` (10), broken bonds, fragments
(connected pieces of intact bonds with 3 or more nodes). summary.json: the fraction lifted,
the fraction left on or in the soil, fragment count and size distribution, peak and mean
draft, soil moved (particles displaced more than a diameter), largest penetrations.

``--preview``: an 80 x 24 mm bin, 12 mm deep, a 20 x 12 mm film (what the tests run).
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path
from typing import ClassVar

import numpy as np

from ..bodies import Motion, mesh_shape
from ..forces import AirDrag
from ..config import FilmRunConfig
from ..errors import InputError, require_finite_positive, require_int_range, require_range
from ..fields import MM, param
from ..film import Film, aged_film, rectangle_film
from ..outputs import _pyplot, contact_warning, mark_warning, pick_frames, plot_morphology, save_figure
from ..protocol import ProtocolSetup, ProtocolSpec, common_summary, compare_reference, intact_components
from ..soilconfig import FILM_SUBSTEPS_MAX, SoilFields
from . import Protocol, register

KM_H = 1.0 / 3.6
log = logging.getLogger(__name__)
TIP_FORWARD_M, TIP_DROP_M = 12e-3, 5e-3
RISE_M = 0.03
DROP_M = 8e-3  # the tine is lowered this far into its working depth before it moves forward
LEAD_M = 10e-3  # the tine starts this far before the film and ends this far past it
FLUNG_SPEED_RATIO = 5.0  # a film whose rms speed passes this many times the tool's fastest point is flagged
START_WINDOW_M = 0.012  # the grains 18 mm behind to 6 mm ahead of the tine's point decide its start height
ROTOR_TEETH, ROTOR_TOOTH_M, ROTOR_START_RAD = 3, 0.015, np.radians(60.0)  # the rotary picker's teeth: count, length, first one's angle
PREVIEW = dict(bin_length_m=0.08, bin_width_m=0.024, soil_depth_m=0.012, film_length_m=0.02, film_width_m=0.012, edge_band_m=0.003,
               edge_cover_m=0.004)  # fmt: skip


@dataclasses.dataclass(frozen=True)
class PickupConfig(SoilFields, FilmRunConfig):
    """Tine-pickup scene inputs (SI)."""

    unused: ClassVar[dict] = {name: "the tool is driven along its path at its set speed, not paced: the soil's resistance depends "
                                    "on the speed" for name in ("pace_max", "approach_pace")}

    bin_length_m: float = param(0.12, "--bin-length-mm", MM, "bin length along the tine's travel [mm] (default 120)", kind="positive", group="protocol")
    bin_width_m: float = param(0.05, "--bin-width-mm", MM, "bin width [mm] (default 50)", kind="positive", group="protocol")
    soil_depth_m: float = param(0.015, "--soil-depth-mm", MM, "soil depth under the film [mm] (default 15)", kind="positive", group="protocol")
    film_length_m: float = param(0.05, "--film-length-mm", MM, "film length along the travel [mm] (default 50)", kind="positive", group="protocol")
    film_width_m: float = param(0.03, "--film-width-mm", MM, "film width [mm] (default 30)", kind="positive", group="protocol")
    edge_band_m: float = param(0.005, "--edge-band-mm", MM, "width of the buried band along each long edge [mm] (default 5)", kind="positive",
                               group="protocol")  # fmt: skip
    edge_cover_m: float = param(0.005, "--edge-cover-mm", MM, "soil over the buried edges [mm] (default 5)", kind="positive", group="protocol")
    tine: str = param("spring", "--tine", None, "the tool: spring (a bent round spring tooth, default), rotary (a rotor with 3 straight teeth) or "
                      "a mesh file trimesh reads (STL, OBJ, ...)", kind="str", group="protocol")  # fmt: skip
    tine_mesh_unit_m: float = param(1e-3, "--tine-mesh-unit-m", 1.0, "length of one unit of a --tine mesh file [m] (default 0.001: millimetres)",
                                    kind="positive", group="protocol")  # fmt: skip
    tine_diameter_m: float = param(0.006, "--tine-diameter-mm", MM, "diameter of the tine's (and the rotor teeth's) bar [mm] (default 6)",
                                   kind="positive", group="protocol")  # fmt: skip
    rotor_radius_m: float = param(0.025, "--rotor-radius-mm", MM, "rotary: radius of the teeth's tips [mm] (default 25)", kind="positive",
                                  group="protocol")  # fmt: skip
    rotor_speed_ratio: float = param(3.0, "--rotor-speed-ratio", 1.0, "rotary: tip speed / forward speed (default 3); > 0 turns as a baler "
                                     "pickup (the lowest tooth moves forward, front teeth rise), < 0 rolls (it moves back)", kind="any",
                                     group="protocol")  # fmt: skip
    working_depth_m: float = param(0.005, "--depth-mm", 1e-3, "depth of the tool's lowest point below the soil surface [mm] (default 5; negative: "
                                   "above)", kind="any", group="protocol")  # fmt: skip
    speed_m_s: float = param(5.0 * KM_H, "--speed-km-h", KM_H, "forward speed [km/h] (default 5; recovery machines work at 3-7)", kind="positive",
                             group="protocol")  # fmt: skip
    air_drag_coefficient: float = param(1.2, "--air-drag", 1.0, "drag coefficient C_d of the film's facets in still air (default 1.2, a flat "
                                        "plate; 0: off)", kind="nonnegative", group="film")  # fmt: skip
    holes: int = param(0, "--holes", None, "aged film: round holes at random places in its exposed part (default 0)", kind="int", group="film")
    hole_diameter_m: float = param(0.003, "--hole-diameter-mm", MM, "diameter of the holes [mm] (default 3)", kind="positive", group="film")
    cuts: int = param(0, "--cuts", None, "aged film: straight slits along x or y at random places in its exposed part (default 0)", kind="int",
                      group="film")  # fmt: skip
    cut_length_m: float = param(0.005, "--cut-length-mm", MM, "length of the slits [mm] (default 5, rounded to whole cells)", kind="positive",
                                group="film")  # fmt: skip
    hold_time_s: float = param(0.0, "--hold-ms", 1e-3, "after the lift the tool holds still this long, so film thrown into the air comes "
                               "down (default 0; 150 ms lands a piece thrown 4 cm up)", kind="nonnegative", group="protocol")  # fmt: skip
    lift_height_m: float = param(0.01, "--lift-mm", MM, "film counts as lifted this far above the soil surface [mm] (default 10)",
                                 kind="positive", group="protocol")  # fmt: skip
    preview: bool = param(False, "--preview", None, "a tiny bin (80 x 24 x 12 mm, 20 x 12 mm film) that runs in about a minute", kind="bool",
                          group="protocol")  # fmt: skip
    soil_tool_stiffness: float = param(10.0, "--soil-tool-stiffness", 1.0, "soil-tool and soil-wall contact stiffness as a multiple of the "
                                       "soil's Hertz stiffness, 1-1000 (default 10 here: grains pushed at 5 km/h stay out of the tine)",
                                       kind="positive", group="soil")  # fmt: skip
    film_substeps: int = param(4, "--film-substeps", None, "sub-steps of the film per step of the soil, 1-64 (default 4 here: a "
                               "film node's contact with the grains it lies among resolved as a quarter of the step would; 1 kicks "
                               "the film at 2 mm, docs/pickup.md)", kind="int", group="soil")  # fmt: skip
    speedup: float = param(1.0, "--speedup", 1.0, "speed-up of the tine (default 1)", kind="positive", group="numerics")
    gravity_m_s2: float = param(9.81, "--gravity", 1.0, "gravity along -z [m/s^2] (default 9.81)", kind="positive", group="film")
    damping: float = param(0.0, "--damping", 1.0, "Cundall damping of the film's nodes (default 0)", kind="nonnegative", group="numerics")
    frames: int = param(200, "--frames", None, "output rows in curve.csv (default 200)", kind="int", group="numerics")
    burial_settle_s: float = param(0.3, "--burial-settle-ms", 1e-3, "preparation: the soil over the film's edges settles until at rest or "
                                   "for this long, 10-10000 [ms simulated] (default 300; docs/pickup.md: longer changes the answer no "
                                   "more than another seed)", kind="positive", group="protocol")  # fmt: skip
    relax_steps: int = param(20_000, "--relax-steps", None, "preparation: then the film relaxes at its own mass until still or for this "
                             "many steps, 0-1000000 (default 20000)", kind="int", group="protocol")  # fmt: skip
    bond_strength_Pa: float = param(9.9e6, "--bond-strength-mpa", 1e6, "per-bond strength [MPa] (default 9.9, as the tensile test)",
                                    kind="positive")  # fmt: skip

    def __post_init__(self):
        super().__post_init__()
        for name in ("bin_length_m", "bin_width_m", "soil_depth_m", "film_length_m", "film_width_m", "edge_band_m", "edge_cover_m",
                     "tine_diameter_m", "speed_m_s", "lift_height_m", "hole_diameter_m", "cut_length_m"):  # fmt: skip
            require_finite_positive(name, getattr(self, name))
        for name in ("holes", "cuts"):
            n = getattr(self, name)
            if not isinstance(n, int) or isinstance(n, bool) or not 0 <= n <= 1000:
                raise InputError(f"{name} must be a whole number in [0, 1000], got {n!r}")
        for name in ("tine_mesh_unit_m", "rotor_radius_m"):
            require_finite_positive(name, getattr(self, name))
        require_range("burial_settle_s", self.burial_settle_s, 0.01, 10.0, "s")
        require_int_range("relax_steps", self.relax_steps, 0, 1_000_000)
        if not (isinstance(self.rotor_speed_ratio, (int, float)) and 0.05 <= abs(self.rotor_speed_ratio) <= 20.0):
            raise InputError(f"rotor_speed_ratio must be in [-20, -0.05] or [0.05, 20], got {self.rotor_speed_ratio!r}")
        if not isinstance(self.tine, str) or not self.tine:
            raise InputError(f"tine must be spring, rotary or a mesh file, got {self.tine!r}")
        if self.tine not in ("spring", "rotary") and not Path(self.tine).is_file():
            raise InputError(f"tine {self.tine!r}: not spring or rotary, and no such mesh file")
        if self.tine == "rotary" and self.rotor_radius_m < ROTOR_TOOTH_M + 0.5 * self.tine_diameter_m:
            raise InputError(f"rotor_radius_m ({self.rotor_radius_m * 1e3:g} mm) must be at least the tooth length {ROTOR_TOOTH_M * 1e3:g} mm "
                             "plus the bar's radius")  # fmt: skip
        g = self.geometry()
        room = 2.0 * (LEAD_M + TIP_FORWARD_M + self.tine_diameter_m)  # the tine's knee trails its point; it starts and ends inside
        if self.tine == "spring" and g["film_length_m"] + room > g["bin_length_m"]:
            raise InputError(f"bin_length_m ({g['bin_length_m']:g} m) must be at least the film's length plus {room:g} m for the tine")
        if g["film_width_m"] + 2 * g["edge_band_m"] >= g["bin_width_m"]:
            raise InputError("the film and its buried bands must be narrower than the bin")
        if g["soil_depth_m"] < 2 * self.r_max_m:
            raise InputError(f"soil_depth_m must be at least one particle diameter ({2 * self.r_max_m:g} m)")
        deepest = g["soil_depth_m"] - 2.0 * self.r_max_m
        if self.working_depth_m > deepest:
            raise InputError(f"working_depth_m ({self.working_depth_m * 1e3:g} mm) must leave a particle diameter of soil under the tool: "
                             f"at most soil depth - {2e3 * self.r_max_m:g} mm = {deepest * 1e3:.3g} mm here (a tine on the floor grinds "
                             f"grains into itself)")  # fmt: skip

    def geometry(self) -> dict:
        g = {k: getattr(self, k) for k in ("bin_length_m", "bin_width_m", "soil_depth_m", "film_length_m", "film_width_m", "edge_band_m",
                                           "edge_cover_m")}  # fmt: skip
        if self.preview:
            g.update(PREVIEW)
        return g


def segment_capsule(p0, p1, radius_m: float):
    """A capsule mesh (trimesh) of radius radius_m around the segment p0-p1."""
    import trimesh

    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    axis = p1 - p0
    length = float(np.linalg.norm(axis))
    m = trimesh.creation.capsule(height=length, radius=radius_m, count=[16, 16])
    m.apply_translation((0.0, 0.0, 0.5 * length))  # from z = 0 to z = length
    z = np.array([0.0, 0.0, 1.0])
    d = axis / length
    v = np.cross(z, d)
    s, c = np.linalg.norm(v), float(np.dot(z, d))
    if s > 1e-12:
        k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]]) / s
        rot = np.eye(3) + s * k + (1 - c) * (k @ k)
    else:
        rot = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    tf = np.eye(4)
    tf[:3, :3] = rot
    tf[:3, 3] = p0
    m.apply_transform(tf)
    return m


BED_FIELDS = {"bin_length_m", "bin_width_m", "soil_depth_m", "preview", "seed", "device", "particle_radius_m", "radius_spread",
              "soil_density_kg_m3", "soil_youngs_modulus_Pa", "soil_friction", "soil_rolling_friction", "soil_restitution",
              "soil_cohesion_J_m3", "soil_tool_stiffness", "tool_friction", "tool_rolling_friction", "tool_restitution"}  # fmt: skip


def _bed_key(cfg: PickupConfig) -> str:
    """The poured bin's cache key: its own inputs and the code (a new film, tool or burial pours no new bin)."""
    from ..soilbed import scene_key

    return scene_key(cfg, {f.name for f in dataclasses.fields(cfg)} - BED_FIELDS)


def _prep_key(cfg: PickupConfig) -> str:
    from ..soilbed import scene_key

    skip = {"working_depth_m", "speed_m_s", "tine_diameter_m", "rotor_radius_m", "rotor_speed_ratio", "tine_mesh_unit_m", "lift_height_m", "hold_time_s", "frames", "usd_every", "usd_soil_every", "usd_display_width_m",
            "speedup", "dt_s", "damping", "pace_max", "approach_pace", "threads", "film_substeps"}  # fmt: skip
    return scene_key(cfg, skip)


def _scene(cfg: PickupConfig, base, mass_scale: float):
    """(film, builder without the tine, surface height) of the laid film with buried edges on the base bed."""
    from ..soil import Soil
    from ..soilbed import BedSpec, box_walls, cover_cloud, lay_film

    g = cfg.geometry()
    length, width = g["bin_length_m"], g["bin_width_m"]
    x0 = 0.5 * (length - g["film_length_m"])
    y0 = 0.5 * (width - g["film_width_m"])
    pos, radii = base.positions_m, base.radii_m
    film = lay_film(aged_sheet(cfg), pos, radii, origin_xy_m=(x0, y0), margin_m=cfg.r_max_m)
    z_film = float(film.node_pos_m[0, 2])
    material, pair, film_pair = cfg.soil_parts()
    covers, cover_r = [pos], [radii]
    band = g["edge_band_m"] + 2.0 * cfg.r_max_m  # the furrow: a little wider than the band of film it buries
    spec = BedSpec(g["film_length_m"], band, g["edge_cover_m"], cfg.particle_radius_m, cfg.radius_spread, material, pair, pair)
    for k, yb in enumerate((y0 - 2.0 * cfg.r_max_m, y0 + g["film_width_m"] - g["edge_band_m"])):
        c, cr = cover_cloud(spec, (x0 - 2 * cfg.r_max_m, yb), (g["film_length_m"] + 4 * cfg.r_max_m, band), g["edge_cover_m"], z_film + 0.3e-3,
                            seed=cfg.seed + 1 + k)  # fmt: skip
        covers.append(c)
        cover_r.append(cr)
    soil = Soil(np.concatenate(covers), np.concatenate(cover_r), material, soil_soil=pair, soil_body=cfg.body_pair(), soil_film=film_pair)
    builder = cfg.model_builder(film, g["film_width_m"], mass_scale=mass_scale)  # MD (the td_* ratios' reference) along the travel, x
    builder.add_soil(soil)
    box_walls(builder, length, width, friction=cfg.soil_friction)
    return film, builder, z_film


def aged_sheet(cfg: PickupConfig) -> Film:
    """The film at the origin (x along the travel), with ``cfg.holes`` holes and ``cfg.cuts`` slits in its exposed part (between the buried bands)."""
    g = cfg.geometry()
    sheet = rectangle_film(g["film_width_m"], g["film_length_m"], cfg.spacing_m, cfg.topology)
    if not (cfg.holes or cfg.cuts):
        return sheet
    exposed = ((0.0, g["edge_band_m"]), (g["film_length_m"], g["film_width_m"] - g["edge_band_m"]))
    return aged_film(sheet, cfg.holes, cfg.hole_diameter_m, cfg.cuts, cfg.cut_length_m, seed=cfg.seed + 7, region_m=exposed)


def _spring_tine(cfg: PickupConfig) -> list:
    """The bent round spring tooth, its lowest point at the origin: [(name, trimesh)] of its two capsules (shank, tip)."""
    r = 0.5 * cfg.tine_diameter_m
    point = np.array([0.0, 0.0, r])  # the axis end of the tip; the bar's lowest point is a radius under it
    knee = point - np.array([TIP_FORWARD_M, 0.0, -TIP_DROP_M])
    top = knee + np.array([0.0, 0.0, 0.04])
    return [("tine_shank", segment_capsule(knee, top, r)), ("tine_tip", segment_capsule(knee, point, r))]


def _rotor_teeth(cfg: PickupConfig) -> list:
    """The rotary picker: ROTOR_TEETH straight radial teeth of the tine bar, tips at ``rotor_radius_m``, about the origin (the rotor axis,
    along y); one body per tooth (each tooth's own bounding box culls the contacts)."""
    r = 0.5 * cfg.tine_diameter_m
    parts = []
    for k in range(ROTOR_TEETH):
        phi = ROTOR_START_RAD + 2.0 * np.pi * k / ROTOR_TEETH  # from straight down, towards +x
        d = np.array([np.sin(phi), 0.0, -np.cos(phi)])
        parts.append((f"rotor_tooth_{k + 1}", segment_capsule(d * (cfg.rotor_radius_m - ROTOR_TOOTH_M), d * (cfg.rotor_radius_m - r), r)))
    return parts


def _user_tine(cfg: PickupConfig) -> list:
    """A tine from a mesh file (``cfg.tine``) in units of ``cfg.tine_mesh_unit_m``, its lowest point at the origin."""
    import trimesh

    shape = mesh_shape(cfg.tine)  # checks the file and reads it
    m = shape.mesh.copy()
    m.apply_scale(cfg.tine_mesh_unit_m)
    v = np.asarray(m.vertices)
    low = v[np.argmin(v[:, 2])]
    m.apply_translation(-low)
    if float(np.ptp(v[:, 2])) * cfg.tine_mesh_unit_m <= 0.0 or not isinstance(m, trimesh.Trimesh):
        raise InputError(f"tine mesh {cfg.tine!r} is flat (no height); a tine needs a volume or a surface with depth")
    return [("tine", m)]


def tool_parts(cfg: PickupConfig) -> list:
    """The tool's parts [(name, trimesh)] in its own frame: the lowest point (spring, mesh) or the rotor axis (rotary) at the origin."""
    if cfg.tine == "spring":
        return _spring_tine(cfg)
    if cfg.tine == "rotary":
        return _rotor_teeth(cfg)
    return _user_tine(cfg)


def _place(parts: list, offset) -> list:
    """(name, Shape) of each part moved by ``offset`` [m]."""
    out = []
    for name, m in parts:
        m = m.copy()
        m.apply_translation(np.asarray(offset, dtype=float))
        out.append((name, mesh_shape(m)))
    return out


def tool_path(cfg: PickupConfig, g: dict, z_surface: float, clear_z: float = -np.inf):
    """(parts placed at t = 0, Motion, times (enter, pass, lift) [s], travel [m]) of the tool over the bin.

    A spring or mesh tine starts with its lowest point DROP_M above its working depth, or at
    ``clear_z`` (above the grains under it) if that is higher, and is lowered to the working depth LEAD_M before the film, drawn
    forward to LEAD_M past it and lifted RISE_M, all at the forward speed. The rotor's axis (y)
    is at the height where the teeth's tips reach the working depth; it turns at
    ``rotor_speed_ratio`` x speed / radius, as a baler pickup (ratio > 0: the lowest tooth moves
    forward, the front teeth rise out of the soil carrying what they hooked) or rolling
    (ratio < 0: the lowest tooth moves back). It moves forward from where its first tooth enters
    the soil LEAD_M before the film until the chord its teeth sweep reaches LEAD_M past it; then
    it is lifted RISE_M, turning on.
    """
    parts = tool_parts(cfg)
    y_mid = 0.5 * g["bin_width_m"]
    x0 = 0.5 * (g["bin_length_m"] - g["film_length_m"])
    speed = cfg.speed_m_s * cfg.speedup
    travel = g["film_length_m"] + 2 * LEAD_M
    if cfg.tine != "rotary":
        drop = max(DROP_M, clear_z - (z_surface - cfg.working_depth_m))
        start = np.array([x0 - LEAD_M, y_mid, z_surface - cfg.working_depth_m + drop])
        t0 = drop / speed
        t1 = t0 + travel / speed
        t2 = t1 + RISE_M / speed
        down = start - [0.0, 0.0, drop]
        keys = ((0.0, tuple(start.tolist()), (0, 0, 0)), (t0, tuple(down.tolist()), (0, 0, 0)),
                (t1, tuple((down + [travel, 0, 0]).tolist()), (0, 0, 0)), (t2, tuple((down + [travel, 0, RISE_M]).tolist()), (0, 0, 0)))  # fmt: skip
        return _place(parts, start), Motion(pivot_m=tuple(start.tolist()), keyframes=keys), (t0, t1, t2), travel
    # the rotor: its tips reach the working depth at the bottom; a tooth enters where the tip circle cuts the surface
    radius = cfg.rotor_radius_m
    drop = min(max(cfg.working_depth_m, 0.0), radius)
    half_chord = float(np.sqrt(max(radius**2 - (radius - drop) ** 2, 0.0)))
    # the teeth sweep the chord [axis - half_chord, axis + half_chord]: from LEAD_M before the film to LEAD_M past it
    sweep = max(travel - 2.0 * half_chord, 0.0)
    center = np.array([x0 - LEAD_M + half_chord, y_mid, z_surface - cfg.working_depth_m + radius])
    omega = -cfg.rotor_speed_ratio * speed / radius  # about +y a positive turn rolls forward
    t1 = max(sweep, 1e-3) / speed
    t2 = t1 + RISE_M / speed
    keys = [(0.0, tuple(center.tolist()), (0.0, 0.0, 0.0))]
    pieces = max(1, int(np.ceil(abs(omega) * t1 / (np.pi / 3))))  # keys at most 60 degrees apart: each segment's turn is unambiguous
    for k in range(1, pieces + 1):
        t = t1 * k / pieces
        keys.append((t, tuple((center + [max(sweep, 1e-3) * k / pieces, 0, 0]).tolist()), (0.0, omega * t, 0.0)))
    lift_pieces = max(1, int(np.ceil(abs(omega) * (t2 - t1) / (np.pi / 3))))
    for k in range(1, lift_pieces + 1):
        t = t1 + (t2 - t1) * k / lift_pieces
        keys.append((t, tuple((center + [max(sweep, 1e-3), 0, speed * (t - t1)]).tolist()), (0.0, omega * t, 0.0)))
    placed = _place(parts, center)
    lowest = min(float(np.asarray(sh.mesh.vertices)[:, 2].min()) for _, sh in placed)
    if lowest < clear_z:
        raise InputError(f"rotary: at working_depth_m {cfg.working_depth_m * 1e3:g} mm a tooth starts in the soil ({(clear_z - lowest) * 1e3:.1f} mm "
                         f"below the grains' tops); use a smaller depth or a larger rotor_radius_m (now {radius * 1e3:g} mm)")  # fmt: skip
    return placed, Motion(pivot_m=tuple(center.tolist()), keyframes=tuple(keys)), (0.0, t1, t2), max(sweep, 1e-3)


def tool_indices(model, names) -> np.ndarray:
    """Body indices of the tool's parts ``names``."""
    return np.array([model.bodies.names.index(n) for n in names], dtype=np.int32)


def held_by_tool(comp: np.ndarray, node_contact_body: np.ndarray, tool_index: np.ndarray) -> np.ndarray:
    """Per node: on a piece (``comp``: intact-bond components) that touches the tool (a node of it in contact with one of its bodies)."""
    return np.isin(comp, np.unique(comp[np.isin(node_contact_body, tool_index)]))


def _check_room(cfg: PickupConfig, g: dict, placed: list, motion: Motion, z_surface: float) -> None:
    """InputError unless every part of the tool that reaches into the soil stays inside the bin over its path."""
    pivot0 = np.asarray(motion.pivot_m)
    verts = np.concatenate([np.asarray(shape.mesh.vertices) for _, shape in placed])
    keys = motion.keyframes
    for (ta, _, _), (tb, _, _) in zip(keys[:-1], keys[1:]):
        for t in np.linspace(ta, tb, 5):
            pivot, rot = motion.pose_at(t)
            x = pivot + (verts - pivot0) @ rot.T
            low = x[x[:, 2] < z_surface + 2.0 * cfg.r_max_m]
            if low.size and (low[:, 0].min() < 0.0 or low[:, 0].max() > g["bin_length_m"] or low[:, 1].min() < 0.0
                             or low[:, 1].max() > g["bin_width_m"]):  # fmt: skip
                raise InputError(f"the tool leaves the bin in the soil (x {low[:, 0].min() * 1e3:.1f} to {low[:, 0].max() * 1e3:.1f} mm, y "
                                 f"{low[:, 1].min() * 1e3:.1f} to {low[:, 1].max() * 1e3:.1f} mm; bin {g['bin_length_m'] * 1e3:g} x "
                                 f"{g['bin_width_m'] * 1e3:g} mm): make bin_length_m / bin_width_m larger or the film or tool smaller")  # fmt: skip


def _relax_film(model, solver, state, control, steps: int = 20_000, log=print) -> int:
    """Damped steps (Cundall 0.7 on film and soil) in chunks of 1000 until the film's kinetic energy is tiny, at most
    ``steps`` (0: none); the film in one step per step of the soil whatever the run's ``film_substeps`` (the kept state
    does not depend on it; :func:`mulchwarp.soilbed.preparing`). Its progress goes through ``log``
    (:class:`mulchwarp.soilbed.PrepProgress`). Returns the steps taken."""
    from ..soilbed import PrepProgress, preparing

    what = "pickup: relaxing the film at its own mass"
    if steps <= 0:
        log(f"{what}: skipped (relax_steps 0)")
        return 0
    log(f"{what} (at most {steps:,} steps)")
    dt = 0.9 * model.stable_time_step()
    scale = model.total_mass_kg * 1e-6  # kinetic energy of the film moving at 1 mm/s
    progress = PrepProgress(what, log, settled_ratio=0.5)
    taken = 0
    t0 = state.time_s
    with preparing(solver, 0.7, 0.3):
        while taken < steps:
            n = min(1000, steps - taken)
            solver.advance(state, control, dt, n)
            taken += n
            ratio = solver.measure(state, control).kinetic_energy_J / scale
            progress(what, state.time_s - t0, steps * dt, ratio)
            if ratio < 0.5:
                break
    progress.done(f"{(state.time_s - t0) * 1e3:.1f} ms simulated, " + ("at rest" if ratio < 0.5 else "still moving: the step cap came first"))
    return taken


def build(config: PickupConfig | None = None, log=print, base_bed=None, prepare: bool = True) -> ProtocolSetup:
    """The pickup's model, solver and spec: the bin poured (or ``base_bed``, a run folder's own
    :data:`mulchwarp.runfolder.SOIL_BASE_NAME`), the film laid and its edges buried, then relaxed (both kept in the cache).
    ``prepare=False``: the model as built, without the burial's state (what a run folder's pictures need)."""
    cfg = config or PickupConfig()
    from ..scenecache import cache_dir
    from ..soilbed import BedSpec, load_bed, load_prepared, pour_bed_saying, settle_and_keep
    from ..solver import Solver

    g = cfg.geometry()
    _check_room(cfg, g, *tool_path(cfg, g, g["soil_depth_m"])[:2], g["soil_depth_m"])  # before any kernel runs (the surface: about there)
    material, pair, _ = cfg.soil_parts()
    key = _prep_key(cfg)
    bed_path = cache_dir() / f"pickup_base_{_bed_key(cfg)}.npz"
    if base_bed is not None:
        base = load_bed(base_bed)
    elif bed_path.exists():
        base = load_bed(bed_path)
    else:
        log(f"pickup: pouring the bin ({g['bin_length_m'] * 1e3:.0f} x {g['bin_width_m'] * 1e3:.0f} x {g['soil_depth_m'] * 1e3:.0f} mm)")
        base = pour_bed_saying(BedSpec(g["bin_length_m"], g["bin_width_m"], g["soil_depth_m"], cfg.particle_radius_m, cfg.radius_spread,
                                       material, pair, cfg.body_pair(), seed=cfg.seed, settle_time_s=0.6),
                               "pickup: pouring the bin", log, device=cfg.device, threads=cfg.threads)  # fmt: skip
        bed_path.parent.mkdir(parents=True, exist_ok=True)
        base.save(bed_path)
    film, builder, z_film = _scene(cfg, base, cfg.mass_scale)
    z_surface = float(base.stats["surface_height_m"])
    # the tool starts clear of every grain (a tool that starts in the soil kicks grains off at t = 0): its lowest point 1 mm
    # above the highest grain under where it goes down (START_WINDOW_M around it; the burial's cover begins past it)
    x_start = 0.5 * (g["bin_length_m"] - g["film_length_m"]) - LEAD_M
    near = np.abs(base.positions_m[:, 0] - (x_start - 0.006)) < START_WINDOW_M
    clear_z = float((base.positions_m[near, 2] + base.radii_m[near]).max()) + 1e-3 if near.any() else z_surface
    placed, motion, (t0, t1, t2), travel = tool_path(cfg, g, z_surface, clear_z)
    speed = cfg.speed_m_s * cfg.speedup
    for name, shape in placed:
        builder.add_body(name, shape, motion, friction=cfg.film_friction)
    model = builder.finalize(cfg.device)
    solver = Solver(model, damping=cfg.damping, gravity_m_s2=(0.0, 0.0, -cfg.gravity_m_s2), self_contact=cfg.self_contact,
                    threads=cfg.threads, film_substeps=cfg.film_substeps)
    if cfg.air_drag_coefficient > 0.0:  # a lifted 10 um film feels more air than weight (see mulchwarp.forces.AirDrag)
        solver.add_force_term(AirDrag(model, cfg.air_drag_coefficient))
    # the burial: settled once on a twin model whose film is 100 x heavier (a 10x longer step), kept on disk
    path = cache_dir() / f"pickup_{key}.npz"
    kept = load_prepared(path, model) if prepare else (model.state(), model.control(), {})
    if kept is None:
        _, twin_builder, _ = _scene(cfg, base, 100.0)
        # the tool stands 0.2 m above the bin while the edges settle (the same bodies, so the state fits the run's model)
        up = np.array([0.0, 0.0, 0.2])
        for name, shape in _place(tool_parts(cfg), np.asarray(motion.pivot_m) + up):
            twin_builder.add_body(name, shape, Motion(pivot_m=tuple((np.asarray(motion.pivot_m) + up).tolist())))
        twin = twin_builder.finalize(cfg.device)
        # gravity on the film too: it drapes into the hollows of the surface while the edges settle (it falls as fast
        # whatever its mass; its weight, 0.9 Pa at x100, is nothing to the soil)
        twin_solver = Solver(twin, gravity_m_s2=(0.0, 0.0, -cfg.gravity_m_s2), threads=cfg.threads)
        spec = BedSpec(g["bin_length_m"], g["bin_width_m"], g["soil_depth_m"], cfg.particle_radius_m, cfg.radius_spread, material, pair, cfg.body_pair(),
                       settle_time_s=cfg.burial_settle_s)  # fmt: skip
        twin_path = cache_dir() / f"pickup_twin_{key}.npz"
        settle_and_keep(twin_path, twin, twin_solver, spec, "pickup: laying the film and burying its edges", log)
        state, control, info = load_prepared(twin_path, model)
        twin_path.unlink(missing_ok=True)  # it has served: the run's own prepared scene is kept below
        # the film, 100 x lighter now, relaxes in this model (damped) before the clock starts
        _relax_film(model, solver, state, control, cfg.relax_steps, log=log)
        from ..checkpoint import save_checkpoint
        from ..soilbed import reset_clock

        reset_clock(state)
        save_checkpoint(path, state, control, metadata=info)
        kept = load_prepared(path, model)
    state, control, info = kept
    # the twin's tine stood aside: put this tine's pose back to its start (the prepared soil and film stay)
    for name in ("body_pivot", "body_pivot_prev"):
        getattr(state, name).assign(model.bodies.pivot0_np)
    eye = np.tile(np.eye(3), (model.bodies.count, 1, 1))
    state.body_rotation.assign(eye)
    state.body_rotation_prev.assign(eye)
    tool_names = [name for name, _ in placed]
    dt = cfg.dt_s if cfg.dt_s is not None else cfg.dt_safety * solver.stable_dt_s
    if cfg.dt_s is None:
        # a fast tool (a rotor's tips) moves at most half a film node's radius per step: a node it meets is pushed out gently,
        # not kicked out from deep inside (which flings it off at hundreds of m/s)
        dt = min(dt, 0.5 * model.node_radius_m / max(control.max_drive_speed_m_s, 1e-12))
    model.check_time_step(dt)
    film_mass = model.node_mass_np
    lifted = z_surface + cfg.lift_height_m

    def lifted_fraction(ctx) -> float:
        return float(film_mass[ctx.node_pos_m[:, 2] > lifted].sum() / film_mass.sum())

    tool_index = tool_indices(model, tool_names)
    pieces_of = {}  # the row's intact-bond components, found once for both columns that need them

    def components(ctx) -> np.ndarray:
        if pieces_of.get("step") != ctx.step:
            pieces_of.update(step=ctx.step, comp=intact_components(model, ctx.bond_intact))
        return pieces_of["comp"]

    def on_tool(ctx) -> float:
        held = held_by_tool(components(ctx), ctx.state.node_contact_body.numpy(), tool_index)
        return float(film_mass[held].sum() / film_mass.sum())

    def fragments(ctx) -> float:
        return float(np.count_nonzero(np.bincount(components(ctx), minlength=1) >= 3))

    def tine_force(axis: int, sign: float):
        def f(ctx) -> float:
            m = ctx.measurement
            total = 0.0
            for b in tool_names:
                total += m.body_force_N[b][axis] + (m.soil["body_force_N"][b][axis] if m.soil is not None else 0.0)
            return sign * total  # draft: the resistance against the forward (+x) motion, positive

        return f

    spec = ProtocolSpec(
        name="pickup",
        model=model,
        solver=solver,
        control=control,
        pull_clamp=None,
        anchor_clamp=None,
        clamp_velocity_m_s={},
        gauge_length_m=travel,  # "elongation" = time x speed / travel (1 at the end of the pass)
        dt_s=dt,
        max_elongation=(t2 + cfg.hold_time_s) * speed / travel,  # "elongation": time x speed / travel
        end_message=f"the tool's pass over {travel * 1e3:.0f} mm and its lift are done"
        + (f", and the {cfg.hold_time_s * 1e3:g} ms hold after them" if cfg.hold_time_s > 0 else ""),
        frame_count=cfg.frames,
        usd_every=cfg.usd_every,
        tail_elongation=0.0,
        tail_wave_transits=0.0,
        dense_until_elongation=0.0,
        columns={"tine_draft_N": tine_force(0, -1.0), "tine_vertical_N": tine_force(2, 1.0), "film_lifted_fraction": lifted_fraction, "film_on_tool_fraction": on_tool,
                 "fragments": fragments, "tine_x_m": lambda ctx: float(ctx.state.body_pivot.numpy()[-1, 0]),
                 "tine_z_m": lambda ctx: float(ctx.state.body_pivot.numpy()[-1, 2])},  # fmt: skip
        load_body=tool_names[-1],
        body_velocity_m_s={n: (speed, 0.0, 0.0) for n in tool_names},
        initial_state=state,
        usd_soil_every=cfg.usd_soil_every,
    )
    setup = ProtocolSetup(cfg, film, model, solver, control, spec)
    setup.base_bed = base  # the run folder keeps it: its pictures are drawn again without pouring (protocols.replot)
    setup.scene = dict(info, tool_bodies=tool_names, hold_time_s=cfg.hold_time_s, surface_height_m=z_surface, film_height_m=z_film, travel_m=travel, enter_time_s=t0, pass_time_s=t1, lift_time_s=t2)
    return setup


def summarize(setup, result, resolved: dict, reference, out: Path) -> dict:
    cfg, model = setup.config, setup.model
    scene = getattr(setup, "scene", {})
    t = result.column("time_s")
    draft = result.column("tine_draft_N")
    lifted = result.column("film_lifted_fraction")
    state = result.final_state
    mass = model.node_mass_np
    surface = float(scene.get("surface_height_m", 0.0))
    if state is not None:
        intact, pos = state.bond_intact(), state.node_pos.numpy()
    elif result.frames:
        intact, pos = result.frames[-1].bond_intact, result.frames[-1].node_pos_m
    else:  # a replot of a --no-usd run: the last row of curve.csv only
        intact, pos = None, None
    if intact is not None:
        comp = intact_components(model, intact)
        sizes = np.bincount(comp, weights=mass)
        pieces = sizes[np.bincount(comp) >= 3]
        high = pos[:, 2] > surface + cfg.lift_height_m
        # the main piece: the one that carries the most lifted mass (nothing lifted: the largest); the rest is torn off
        lifted_by = np.bincount(comp, weights=mass * high, minlength=sizes.size)
        main = int(np.argmax(lifted_by)) if lifted_by.max() > 0 else int(np.argmax(sizes))
        torn_left = float(mass[(comp != main) & ~high].sum() / mass.sum())
        thrown = None
        if state is not None and model.bodies is not None:
            held = held_by_tool(comp, state.node_contact_body.numpy(), tool_indices(model, scene.get("tool_bodies", [])))
            thrown = float(mass[high & ~held].sum() / mass.sum())
    else:
        torn_left = thrown = None
        sizes = np.array([mass.sum()])
        pieces = np.array([])
        last = float(lifted[-1]) if lifted.size else 0.0
        high = np.zeros(len(mass), bool)
        high[: int(round(last * len(mass)))] = True  # only the fraction is known
    moved = None
    if state is not None and model.soil is not None:
        d = np.linalg.norm(state.soil_pos.numpy() - model.soil.soil.positions_m, axis=1)
        moved = int(np.count_nonzero(d > 2.0 * cfg.particle_radius_m))
    in_pass = (t >= float(scene.get("enter_time_s", 0.0))) & (t <= float(scene.get("pass_time_s", np.inf)))
    f = result.column("force_N")
    speed = film_speed_check(result.column("kinetic_energy_J"), float(mass.sum()), float(setup.control.max_drive_speed_m_s),
                             dt_s=resolved.get("dt_s"), film_substeps=cfg.film_substeps)
    summary = {
        **common_summary(result, model, float(np.abs(f).max()) if f.size else 0.0, resolved, out, warn=False),
        "lifted_fraction": float(mass[high].sum() / mass.sum()),
        "left_in_soil_fraction": float(mass[~high].sum() / mass.sum()),
        "torn_off_left_fraction": torn_left,  # film mass torn off the main piece and left on or in the soil
        # the pieces touching the tool at the end (what it holds); lifted but not on the tool: thrown clear, maybe still in the air
        "on_tool_fraction": float(result.column("film_on_tool_fraction")[-1]) if "film_on_tool_fraction" in result.columns and f.size else None,
        "lifted_not_on_tool_fraction": thrown,
        "lift_height_m": cfg.lift_height_m,
        "fragments": int(pieces.size) if intact is not None else int(result.column("fragments")[-1]),
        "fragment_mass_fractions": sorted((pieces / mass.sum()).round(6).tolist(), reverse=True),
        "film_mass_kg": float(mass.sum()),
        "fragment_mass_sum_kg": float(sizes.sum()),
        "broken_bonds": int((~intact).sum()) if intact is not None else int(result.column("broken_bonds")[-1]),
        "peak_draft_N": float(draft.max()) if draft.size else 0.0,
        "mean_draft_N": float(draft[in_pass].mean()) if in_pass.any() else 0.0,
        "peak_lifted_fraction": float(lifted.max()) if lifted.size else 0.0,
        "soil_particles_moved": moved,
        "soil_particles": int(model.soil.count),
        "max_penetration_m": float(result.column("max_penetration_m").max()) if f.size else 0.0,
        "max_soil_body_overlap_ratio": float(result.column("soil_body_overlap_ratio").max()) if f.size else 0.0,
        "max_soil_film_overlap_ratio": float(result.column("soil_film_overlap_ratio").max()) if f.size else 0.0,
        "film_speed_check": speed,
        "scene": {k: v for k, v in scene.items() if k != "core_box_m"},
        "working_depth_m": cfg.working_depth_m,
        "speed_m_s": cfg.speed_m_s * cfg.speedup,
        "speed_km_h": cfg.speed_m_s * cfg.speedup * 3.6,
        "tool": cfg.tine,
        "tool_bodies": list(scene.get("tool_bodies", [])),
        "film_area_m2": float(setup.film.facet_area_m2.sum()),
        "aged": {"holes": cfg.holes, "hole_diameter_m": cfg.hole_diameter_m, "cuts": cfg.cuts, "cut_length_m": cfg.cut_length_m,
                 "weibull_modulus": cfg.weibull_modulus,
                 "area_removed_fraction": max(0.0, 1.0 - float(setup.film.facet_area_m2.sum()) / (cfg.geometry()["film_length_m"] * cfg.geometry()["film_width_m"]))},
    }  # fmt: skip
    if reference is not None:  # a measured draft against the tool's travel (a soil-bin test's curve): peak and rms difference
        summary["reference"] = compare_reference(reference, result.column("displacement_m"), draft, float(scene.get("travel_m", 1.0)),
                                                 breaks=False)  # fmt: skip
    return summary


def film_speed_check(kinetic_energy_J: np.ndarray, film_mass_kg: float, tool_speed_m_s: float,
                     ratio_limit: float = FLUNG_SPEED_RATIO, dt_s: float | None = None, film_substeps: int = 1) -> dict:
    """The film's rms speed at its most energetic row, sqrt(2 KE / m), against the tool's fastest point.

    A tool drags, lifts and flicks the film at about its own speed; a film moving many times faster was thrown by
    something else: a tear's elastic recoil, or a node kicked by the soil-film contact (docs/pickup.md, "The film in
    sub-steps"). Past ``ratio_limit`` the check logs a warning; with the run's step ``dt_s`` [s] (and its ``film_substeps``)
    it names the finer steps to rerun with: 4 x the film's sub-steps, or a quarter of the step (the kicks shrink
    with the film's step: either mended the documented cases, the sub-steps at a third of the cost). Returns
    ``{"peak_rms_speed_m_s", "tool_speed_m_s", "ratio", "ratio_limit", "held", "warning"}``.
    """
    ke = float(np.max(kinetic_energy_J)) if np.size(kinetic_energy_J) else 0.0
    rms = float(np.sqrt(2.0 * max(ke, 0.0) / film_mass_kg)) if film_mass_kg > 0.0 else 0.0
    ratio = rms / tool_speed_m_s if tool_speed_m_s > 0.0 else 0.0
    warning = None
    if ratio > ratio_limit:
        warning = (f"the film moved at {rms:.3g} m/s rms at its fastest, {ratio:.3g} x the tool's fastest point (more than "
                   f"{ratio_limit:g} x): a tear's recoil, or film nodes kicked by the soil-film contact where grains pinch a "
                   f"creased film (a known numerical fault, docs/pickup.md); read the lifted and torn numbers with care"
                   + (f", or rerun with the film's contacts resolved in 4 x more steps: --film-substeps "
                      f"{min(4 * film_substeps, FILM_SUBSTEPS_MAX)}, or a quarter of this run's step (--dt-s {0.25 * dt_s:.4g})" if dt_s else ""))
        log.warning("%s", warning)
    return {"peak_rms_speed_m_s": rms, "tool_speed_m_s": tool_speed_m_s, "ratio": ratio, "ratio_limit": ratio_limit,
            "held": warning is None, "warning": warning}


def write_pictures(setup, result, summary: dict, out: Path, reference=None) -> None:
    plt = _pyplot()
    t = result.column("time_s")
    if not t.size:
        return
    fig, (a, b) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    a.plot(t * 1e3, result.column("tine_draft_N"), label="draft (film + soil)")
    a.plot(t * 1e3, result.column("tine_vertical_N"), label="vertical")
    if reference is not None:  # the measured draft against the travel, drawn at the time the tool had travelled as far
        speed = setup.config.speed_m_s * setup.config.speedup  # (curve.csv's displacement_m is the time x this speed)
        a.plot(reference.displacement_m / speed * 1e3, reference.force_N, "k--", lw=1, label=f"measured draft ({Path(reference.path).name})")
    a.set_ylabel("tine force [N]")
    a.legend(fontsize=8)
    b.plot(t * 1e3, result.column("film_lifted_fraction"), color="tab:green", label="film mass lifted")
    if "film_on_tool_fraction" in result.columns:
        b.plot(t * 1e3, result.column("film_on_tool_fraction"), color="tab:purple", ls="--", label="film on the tool")
    b.plot(t * 1e3, result.column("fragments") / max(1.0, result.column("fragments").max()), color="tab:red", alpha=0.6,
           label=f"fragments (/ {int(result.column('fragments').max())})")  # fmt: skip
    b.set_xlabel("time [ms]")
    b.set_ylabel("fraction")
    b.legend(fontsize=8)
    cfg = setup.config
    tool = {"spring": "spring tine", "rotary": "rotary picker"}.get(cfg.tine, Path(cfg.tine).name)
    fig.suptitle(f"pickup: {cfg.tine_diameter_m * 1e3:g} mm {tool} at {cfg.working_depth_m * 1e3:g} mm, {cfg.speed_m_s * 3.6:g} km/h: "
                 f"{100 * summary['lifted_fraction']:.0f}% lifted, {_counted(summary['fragments'], 'piece')}", fontsize=9)  # fmt: skip
    mark_warning(fig, contact_warning(summary))
    save_figure(fig, out / "curve.png")
    plt.close(fig)
    if result.frames:
        last = result.frames[-1].elongation
        frames = pick_frames(result.frames, [0.0, 0.5, 1.0, last], ["start", "half-way", "end of pass", "lifted"])
        load = setup.model.bond_load_per_strain_np
        plot_morphology(out / "side.png", setup.film, frames, "tine pickup (side, x-z: film on the soil, the tool grey)", view=(0, 2),
                        bond_load_per_strain=load, model=setup.model)  # fmt: skip
        plot_morphology(out / "top.png", setup.film, frames, "tine pickup (top, x-y: the tool grey)", view=(0, 1), bond_load_per_strain=load,
                        model=setup.model, soil=False)  # fmt: skip


def _counted(n: int, noun: str) -> str:
    """'1 piece', '3 pieces', '0 broken bonds'."""
    return f"{n} {noun}" + ("" if n == 1 else "s")


def format_summary(summary: dict) -> str:
    return "\n".join([
        f"status: {summary['status']} ({summary['message']})",
        f"film lifted {100 * summary['lifted_fraction']:.1f}% (above the surface + {summary['lift_height_m'] * 1e3:g} mm), "
        f"left on/in the soil {100 * summary['left_in_soil_fraction']:.1f}%"
        + (f" ({100 * summary['torn_off_left_fraction']:.1f}% torn off)" if summary.get("torn_off_left_fraction") is not None else "")
        + f"; {_counted(summary['fragments'], 'piece')}, {_counted(summary['broken_bonds'], 'broken bond')}",
        (f"on the tool at the end {100 * summary['on_tool_fraction']:.1f}%" if summary.get("on_tool_fraction") is not None else "on the tool: ?")
        + (f"; lifted but not on the tool (thrown, maybe still in the air) {100 * summary['lifted_not_on_tool_fraction']:.1f}%"
           if summary.get("lifted_not_on_tool_fraction") is not None else ""),
        f"draft peak {summary['peak_draft_N']:.3g} N, mean {summary['mean_draft_N']:.3g} N; soil moved: {summary['soil_particles_moved']} of "
        f"{summary['soil_particles']} particles",
        f"largest penetration: film into the tool {summary['max_penetration_m'] * 1e6:.2g} um, soil into the tool and walls "
        f"{100 * summary['max_soil_body_overlap_ratio']:.2g}% r, soil into film {100 * summary['max_soil_film_overlap_ratio']:.2g}% r",
        *([(f"film speed: {summary['film_speed_check']['peak_rms_speed_m_s']:.3g} m/s rms at its fastest, "
            f"{summary['film_speed_check']['ratio']:.3g} x the tool's fastest point")] if summary.get("film_speed_check") else []),
        f"{summary['steps']} steps in {summary['wall_time_s']:.1f} s = {summary['steps_per_second']:.4g} steps/s on {summary['device']}",
    ])  # fmt: skip


PROTOCOL = register(
    Protocol(
        name="pickup",
        title="residual-film recovery: a spring tine drawn through soil under a film with buried edges",
        help="a tine drawn through a soil bin picks up (or tears) the film lying on it",
        config_cls=PickupConfig,
        build=build,
        summarize=summarize,
        write_pictures=write_pictures,
        format_summary=format_summary,
        headline=("lifted_fraction", "fragments", "broken_bonds", "mean_draft_N", "peak_draft_N", "soil_particles_moved"),
        animation_view="side",
        reference_help="measured draft against the tool's travel (displacement_m or displacement_mm, force_N) to overlay on "
        "curve.png and compare (peak, rms difference)",
    )
)
run = PROTOCOL.run
