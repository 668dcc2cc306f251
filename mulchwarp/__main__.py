"""``python -m mulchwarp`` is the ``mulchwarp`` command."""

import sys

from .cli import main

sys.exit(main())
