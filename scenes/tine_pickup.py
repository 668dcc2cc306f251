"""Residual-film recovery: a tine drawn through a soil bin picks up (or tears) a PE mulch film with buried edges.

A 50 x 30 mm film of the paper's PE lies on 15 mm of poured soil in a 120 x 50 mm bin, its two
long edges buried under 5 mm of soil (as mulch film is laid); a bent round spring tooth
(6 mm bar) is lowered until its lowest point is 5 mm below the surface ahead of the film,
drawn through at 5 km/h and lifted; still air acts on the film. Writes a run folder with
curve.csv (draft and vertical force, film lifted, fragments), summary.json (fraction lifted,
pieces, draft, penetrations), curve.png, side.png, top.png, the USD with soil, film and tine
(and animation.gif with --animate). The tool can be a rotor (--tine rotary) or any mesh file
(--tine my_tooth.stl, in mm); the film can be aged (--holes, --cuts, --weibull-modulus).

    python scenes/tine_pickup.py --preview --animate      # a tiny bin, about a minute on 2 CPU cores
    python scenes/tine_pickup.py                          # the default bin (first run pours and buries; cached)
    python scenes/tine_pickup.py --depth-mm 9 --speed-km-h 3
    python scenes/tine_pickup.py --tine rotary
"""

import argparse
import sys

from mulchwarp.cli import protocol_main
from mulchwarp.cliargs import add_film_arguments
from mulchwarp.protocols.pickup import PickupConfig
from mulchwarp.protocols.pickup import build as build_setup


def build(config: PickupConfig | None = None):
    """The pickup Model for ``config`` (pours and buries on the first call; cached)."""
    return build_setup(config or PickupConfig()).model


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    add_film_arguments(parser, PickupConfig)
    return protocol_main("pickup", parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
