import sys

from services.paths.service import main

sys.exit(main())
