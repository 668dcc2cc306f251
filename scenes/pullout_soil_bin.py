"""Virtual pull-out of a PE mulch film strip buried in soil (geosynthetic pull-out box, ASTM D6706-style).

A 20 x 40 mm strip of the paper's film lies on 10 mm of poured soil (spheres, r = 1.5 mm,
Hertz-Mindlin, mu 0.5, rolling resistance 0.1) under 10 mm more, in a bin with a slot in
its front wall; its free end is pulled out horizontally at 50 mm/s. Writes a run folder
with curve.csv (pull force, soil and wall forces on the strip, per-wall soil forces,
overlaps), summary.json (peak force against 2 mu sigma_v A, whether the strip slid out or
tore), curve.png, top.png and the USD time samples with the soil as points. The buried
state is cached (MULCHWARP_CACHE_DIR, default ~/.cache/mulchwarp): the first run pours
and settles the bin (about a minute on 2 CPU cores), later runs start pulling at once.

    python scenes/pullout_soil_bin.py                      # defaults, ~2 min on 2 CPU cores the first time
    python scenes/pullout_soil_bin.py --depth-mm 20        # deeper
    python scenes/pullout_soil_bin.py --buried-mm 80 --max-displacement-mm 40   # longer: stretching takes over
"""

import argparse
import sys

from mulchwarp.cli import protocol_main
from mulchwarp.cliargs import add_film_arguments
from mulchwarp.protocols.pullout import PulloutConfig
from mulchwarp.protocols.pullout import build as build_setup


def build(config: PulloutConfig | None = None):
    """The pull-out Model for ``config`` (pours and buries on the first call; cached)."""
    return build_setup(config or PulloutConfig()).model


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    add_film_arguments(parser, PulloutConfig)
    return protocol_main("pullout", parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
