import sys

from tpc_hw.cli import main

sys.exit(main())
