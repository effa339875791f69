"""The report command (``byot_ray.reporting.report``): the per-game table of one or several
MLflow runs in the layout of the paper's Tables VI/VII, and the figures::

    python -m byot_ray.report --run-id ID [--run-id ID2 ...] [--experiment NAME]
                              [--tracking-uri URI] --out DIR
"""

import sys

from byot_ray.reporting.report import main

if __name__ == "__main__":
    sys.exit(main())
