"""``python -m agf_net``: the ``agf-net`` command line."""
import sys

from agf_net.cli import console

sys.exit(console())
