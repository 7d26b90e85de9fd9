"""``python -m mjx_parkour.train``: see ``mjx_parkour.train.train`` (``--help``: every key)."""

from mjx_parkour.config import cli
from mjx_parkour.train import train

if __name__ == "__main__":
    cli.exit_process(train.main())
