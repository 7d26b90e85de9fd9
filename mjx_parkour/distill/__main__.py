"""``python -m mjx_parkour.distill``: see ``mjx_parkour.distill.distill`` (``--help``)."""

from mjx_parkour.config import cli
from mjx_parkour.distill import distill

if __name__ == "__main__":
    cli.exit_process(distill.main())
