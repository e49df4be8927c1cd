"""`python -m vtp.cli`: the `vtp` command."""

import sys

from vtp.cli import main

sys.exit(main())
