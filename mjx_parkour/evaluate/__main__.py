"""``python -m mjx_parkour.evaluate``: see ``mjx_parkour.evaluate.evaluate`` (``--help``)."""

import sys

from mjx_parkour.evaluate import evaluate

if __name__ == "__main__":
    sys.exit(evaluate.main())
