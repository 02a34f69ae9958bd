import sys

from services.hazards.service import main

sys.exit(main())
