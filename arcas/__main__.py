import sys

from arcas.cli import main

sys.exit(main())
