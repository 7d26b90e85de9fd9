"""``python -m mjx_parkour.train``: see ``mjx_parkour.train.train`` (``--help``: every key)."""

import sys

from mjx_parkour.train import train

if __name__ == "__main__":
    sys.exit(train.main())
