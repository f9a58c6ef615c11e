"""``python -m formation_mc MISSION ...`` (what ``gcs simulate`` starts)."""

import sys

from formation_mc.cli import main

sys.exit(main())
