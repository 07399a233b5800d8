"""`python -m bench.loadgen`: one load against a fresh `drift serve`."""

import sys

from bench.loadgen.load import main

sys.exit(main())
