"""The soil's inputs, shared by the soil protocols (pull-out, repose, ...): one set of fields, one set of flags."""

from __future__ import annotations

import dataclasses

from .errors import require_finite_positive, require_int_range, require_range
from .fields import MM, MPA, param

FILM_SUBSTEPS_MAX = 64  # the most film sub-steps per step of the soil (Solver(film_substeps=...))
# the film-soil pair and the film's sub-steps: inputs of a film (mulchwarp.config.FILM_ONLY_FIELDS)
SOIL_FILM_FIELDS = frozenset({"film_friction", "film_rolling_friction", "film_restitution", "film_cohesion_J_m3", "film_substeps"})


@dataclasses.dataclass(frozen=True)
class SoilFields:
    """Soil particles, their contact pairs and the film-soil pair (SI); mixed into a protocol's config."""

    soil_cohesion_J_m3: float = param(0.0, "--soil-cohesion", 1.0, "particle-particle linear cohesion energy density [J/m^3] (default 0)",
                                      kind="nonnegative", group="soil")  # fmt: skip
    particle_radius_m: float = param(1.5e-3, "--particle-radius-mm", MM, "mean soil particle radius [mm] (default 1.5)", kind="positive",
                                     group="soil")  # fmt: skip
    radius_spread: float = param(0.1, "--radius-spread", 1.0, "particle radii uniform in r (1 +- spread) (default 0.1)", kind="nonnegative",
                                 group="soil")  # fmt: skip
    soil_density_kg_m3: float = param(2650.0, "--soil-density", 1.0, "particle density [kg/m^3] (default 2650)", kind="positive", group="soil")
    soil_youngs_modulus_Pa: float = param(1e7, "--soil-youngs-mpa", MPA, "particle Young's modulus [MPa] (default 10)", kind="positive",
                                          group="soil")  # fmt: skip
    soil_friction: float = param(0.5, "--soil-friction", 1.0, "particle-particle and particle-wall friction (default 0.5)", kind="nonnegative",
                                 group="soil")  # fmt: skip
    soil_rolling_friction: float = param(0.1, "--soil-rolling", 1.0, "rolling resistance mu_r (default 0.1)", kind="nonnegative", group="soil")
    soil_restitution: float = param(0.5, "--soil-restitution", 1.0, "restitution of particle contacts (default 0.5)", kind="positive",
                                    group="soil")  # fmt: skip
    soil_tool_stiffness: float = param(1.0, "--soil-tool-stiffness", 1.0, "soil-tool and soil-wall contact stiffness as a multiple of the soil's "
                                       "Hertz stiffness, 1-1000 (default 1; a stiffer tool keeps fast-pushed grains out of it)", kind="positive",
                                       group="soil")  # fmt: skip
    tool_friction: float | None = param(None, "--tool-friction", 1.0, "soil-tool and soil-wall friction (default: the soil's --soil-friction)",
                                        kind="nonnegative", group="soil")  # fmt: skip
    tool_rolling_friction: float | None = param(None, "--tool-rolling", 1.0, "soil-tool and soil-wall rolling resistance mu_r (default: the "
                                                "soil's --soil-rolling)", kind="nonnegative", group="soil")  # fmt: skip
    tool_restitution: float | None = param(None, "--tool-restitution", 1.0, "restitution of soil-tool and soil-wall contacts (default: the "
                                           "soil's --soil-restitution)", kind="positive", group="soil")  # fmt: skip
    film_friction: float = param(0.4, "--film-friction", 1.0, "film-soil friction mu (default 0.4)", kind="nonnegative", group="soil")
    film_rolling_friction: float | None = param(None, "--film-rolling", 1.0, "film-soil rolling resistance mu_r (default: the soil's "
                                                "--soil-rolling)", kind="nonnegative", group="soil")  # fmt: skip
    film_restitution: float = param(0.3, "--film-restitution", 1.0, "restitution of film-soil contacts (default 0.3)", kind="positive",
                                    group="soil")  # fmt: skip
    film_cohesion_J_m3: float = param(0.0, "--film-adhesion", 1.0, "film-soil adhesion, linear cohesion energy density [J/m^3] (default 0)",
                                      kind="nonnegative", group="soil")  # fmt: skip

    film_substeps: int = param(1, "--film-substeps", None, "sub-steps of the film per step of the soil (1-64; default 1): the film's "
                               "contacts with the grains resolved in n x more steps, the grains held still over them",
                               kind="int", group="soil")  # fmt: skip

    usd_soil_every: int = param(1, "--usd-soil-every", None, "write every n-th soil particle to the USD and VTK (default 1: all)", kind="int",
                                group="numerics")  # fmt: skip

    def __post_init__(self):
        super().__post_init__()
        if not isinstance(self.usd_soil_every, int) or isinstance(self.usd_soil_every, bool) or self.usd_soil_every < 1:
            from .errors import InputError

            raise InputError(f"usd_soil_every must be an integer >= 1, got {self.usd_soil_every!r}")
        require_int_range("film_substeps", self.film_substeps, 1, FILM_SUBSTEPS_MAX)
        for name in ("particle_radius_m", "soil_density_kg_m3", "soil_youngs_modulus_Pa"):
            require_finite_positive(name, getattr(self, name))
        require_range("radius_spread", self.radius_spread, 0.0, 0.5, hi_open=True)
        for name in ("soil_restitution", "film_restitution", "tool_restitution"):
            if getattr(self, name) is not None:
                require_range(name, getattr(self, name), 0.0, 1.0, lo_open=True)
        require_range("soil_tool_stiffness", self.soil_tool_stiffness, 1.0, 1000.0)
        for name in ("soil_friction", "soil_rolling_friction", "film_friction", "film_rolling_friction", "tool_friction", "tool_rolling_friction"):
            if getattr(self, name) is not None:
                require_range(name, getattr(self, name), 0.0, 100.0)
        for name in ("film_cohesion_J_m3", "soil_cohesion_J_m3"):
            require_range(name, getattr(self, name), 0.0, 1e12, "J/m^3")

    def body_pair(self):
        """The soil-body (tools, walls) ContactPair: the soil-soil pair, ``soil_tool_stiffness`` times stiffer, with the
        tool's own friction, rolling resistance and restitution where they are given."""
        soil = self.soil_parts()[1]
        return dataclasses.replace(soil, stiffness_scale=self.soil_tool_stiffness,
                                   friction=_given(self.tool_friction, soil.friction),
                                   rolling_friction=_given(self.tool_rolling_friction, soil.rolling_friction),
                                   restitution=_given(self.tool_restitution, soil.restitution))  # fmt: skip

    def soil_parts(self):
        """(SoilMaterial, soil-soil ContactPair, soil-film ContactPair) of these inputs (the soil-body pair: :meth:`body_pair`)."""
        from .soil import ContactPair, SoilMaterial

        material = SoilMaterial(self.soil_density_kg_m3, self.soil_youngs_modulus_Pa, 0.3)
        pair = ContactPair(self.soil_restitution, self.soil_friction, self.soil_rolling_friction, self.soil_cohesion_J_m3)
        film_pair = ContactPair(restitution=self.film_restitution, friction=self.film_friction,
                                rolling_friction=_given(self.film_rolling_friction, self.soil_rolling_friction),
                                cohesion_J_m3=self.film_cohesion_J_m3)  # fmt: skip
        return material, pair, film_pair

    @property
    def r_max_m(self) -> float:
        return self.particle_radius_m * (1.0 + self.radius_spread)


def _given(value, default):
    """``value``, or ``default`` where it is None (a pair's parameter that follows the soil's unless it is set)."""
    return default if value is None else value
