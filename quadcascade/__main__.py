"""``python -m quadcascade`` = the ``quadcascade`` command."""

import sys

from quadcascade.cli import main

sys.exit(main())
