"""`python -m service.cli`: the `drift` command."""

import sys

from service.cli.main import main

sys.exit(main())
