"""``python -m mjx_parkour.distill``: see ``mjx_parkour.distill.distill`` (``--help``)."""

import sys

from mjx_parkour.distill import distill

if __name__ == "__main__":
    sys.exit(distill.main())
