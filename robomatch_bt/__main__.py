import sys

from robomatch_bt.cli import main

sys.exit(main())
